// Import and export of OctoMap binary trees (.bt), through OctoMap 1.9.7 itself. Available when crmap
// was built with OctoMap (Debian liboctomap-dev); otherwise the functions throw BackendError.
//
// Geometry: OctoMap's voxel k (0..65535 at tree depth 16) spans [(k − 32768)·res, (k − 32767)·res);
// crmap's voxel i is centred at i·res. Both are grids of the same resolution offset by half a voxel;
// key k and index i = k − 32768 are taken to be the same voxel (world positions agree to half a voxel).
#pragma once

#include <cstdint>
#include <string>

#include "crmap/map.h"

namespace crmap {
namespace sensors {

struct BtImportOptions {
    int levels = 50;
    /// A .bt leaf keeps only free or occupied (at OctoMap's clamping probabilities); each becomes a
    /// discretised Beta belief with that mean and this strength κ.
    double evidence_strength = 10.0;
    /// The most voxels the import may create. A pruned leaf at depth d expands to 8^(16 − d) voxels,
    /// so a file of a few dozen bytes can claim 2^48; past this cap the import throws CapacityError
    /// naming the file and the claimed count, before expanding anything. 0 removes the cap.
    std::uint64_t max_voxels = std::uint64_t(1) << 24;
};

/// Reads an OctoMap .bt file into a new map at its resolution: every leaf (pruned leaves expanded to
/// voxels) becomes a stored voxel. Throws IoError / FormatError, CapacityError past
/// options.max_voxels, returning nothing partial.
Map import_bt(const std::string& path, const BtImportOptions& options = BtImportOptions{});

/// What an export wrote.
struct BtExportStats {
    std::size_t occupied = 0, free = 0, unknown_skipped = 0, out_of_range = 0;
};

/// Writes the map's occupied and free voxels (Map::state with the map's thresholds; unknown ones are
/// left out) as an OctoMap .bt at the map's resolution, atomically. Voxels outside OctoMap's 16-bit key
/// range are counted and left out. Throws IoError.
BtExportStats export_bt(const Map& map, const std::string& path);

}  // namespace sensors
}  // namespace crmap
