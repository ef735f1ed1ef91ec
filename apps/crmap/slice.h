// Top-down slices of a map as images: mean occupancy beside standard deviation.
#pragma once

#include "crmap/map.h"
#include "png.h"

namespace crmap_cli {

/// The horizontal slice of voxels containing height z_m, over the x–y extent of the stored voxels at
/// that height: on the left the mean occupancy (white = free, black = occupied, the prior's grey where
/// nothing was seen), on the right the std σ on a viridis scale from 0 (dark) to the prior's σ
/// (yellow). Each voxel is drawn as `scale` × `scale` pixels, with x to the right and y up.
RgbImage render_slice(const crmap::Map& map, double z_m, int scale);

}  // namespace crmap_cli
