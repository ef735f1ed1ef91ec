// Top-down slices of a map as images: mean occupancy beside standard deviation (the demo's figure).
#pragma once

#include <array>
#include <string>
#include <vector>

#include "crmap/map.h"
#include "crmap/sensors/image.h"

namespace crmap {
namespace sensors {

/// What to draw: the slice's height, the figure's title and the sensor path laid over the panels.
struct SliceOptions {
    double z_m = 0.0;                           ///< height of the slice; the voxel layer containing it is drawn
    std::string title;                          ///< figure title (annotated figure only); empty: none
    std::vector<Vec3> sensor_path_world; ///< sensor positions in order, projected on the slice plane (x, y)
    int max_width_px = 1600;                    ///< a voxel gets as many whole pixels as keep the figure within this
    int max_panel_height_px = 900;              ///< ... and each panel within this height
};

/// A rectangle of the image in pixels, x to the right and y down from the top-left corner.
struct PixelRect {
    int x = 0, y = 0, width = 0, height = 0;
};

/// Where things are in the rendered image, so that readers of the picture (and tests) can map a world
/// point to its pixel: world x in [x_min_m, x_max_m] runs left to right over each panel's width and
/// world y in [y_min_m, y_max_m] bottom to top over its height.
struct SliceLayout {
    bool annotated = false;       ///< axes, tick labels, colour bars, scale bar, titles and path drawn (OpenCV build)
    int width_px = 0, height_px = 0;
    int pixels_per_voxel = 0;
    int voxels_x = 0, voxels_y = 0;  ///< voxels across and up the slice; 0 when no voxel is stored at that height
    double z_m = 0.0;             ///< centre height of the voxel layer drawn
    double x_min_m = 0.0, x_max_m = 0.0, y_min_m = 0.0, y_max_m = 0.0;  ///< outer voxel faces of the slice
    PixelRect mean_panel, std_panel;
    /// Horizontal colour bars (annotated figure only, else empty): the mean's from 0 (left, white) to 1
    /// (right, black), the std's from 0 (left, viridis dark) to std_bar_max (right, viridis yellow).
    PixelRect mean_colorbar, std_colorbar;
    double std_bar_max = 0.0;     ///< the prior's σ, the std colour bar's right end
    std::array<std::uint8_t, 3> path_rgb{{0, 0, 0}};  ///< colour of the sensor path line
    std::size_t path_points = 0;  ///< sensor positions drawn (0 in the plain picture)
};

struct SliceImage {
    RgbImage image;
    SliceLayout layout;
};

/// Whether render_slice draws the annotated figure (this build has OpenCV's imgproc) or only the two
/// plain panels.
bool slice_figure_annotated();

/// The horizontal slice of voxels containing height options.z_m, over the x–y extent of the stored
/// voxels at that height: on the left the mean occupancy (white = free, black = occupied, the prior's
/// grey where nothing was seen), on the right the std σ of each voxel's occupancy histogram as the
/// map reports it (raw, not rescaled to a Bernoulli σ) on a viridis scale from 0 (dark) to the prior's
/// σ (yellow). Each voxel is drawn as pixels_per_voxel × pixels_per_voxel pixels, with x to the right
/// and y up. With OpenCV the figure also has a title, panel titles, axes in metres with tick labels, a
/// colour bar under each panel, a scale bar, the sensor path and a caption; without it, only the two
/// panels side by side. A layer with no stored voxel gives a small blank image (voxels_x == 0).
SliceImage render_slice(const Map& map, const SliceOptions& options);

}  // namespace sensors
}  // namespace crmap
