// The demo: the real HKU LiDAR keyframes (or, without them, the analytic room scanned from a loop of
// poses) mapped with the library's defaults, saved as a .vdb map with a PNG slice through the sensor's
// median height. `crmap demo` prints its progress and summary.
#pragma once

#include <cstddef>
#include <cstdint>
#include <functional>
#include <string>

#include <nlohmann/json_fwd.hpp>

#include "crmap/integrator.h"
#include "crmap/map.h"
#include "crmap/sensors/hku.h"
#include "crmap/sensors/slice_image.h"

namespace crmap {
namespace bench {

struct DemoOptions {
    std::string hku_dir;  ///< the lidar3d_hku1 folder; when it is not a folder (or synthetic) the room is mapped
    std::string out_dir = "build/demo";
    double voxel_size_m = 0.2;
    int levels = MapOptions{}.levels;
    double prior_mean = MapOptions{}.prior_mean;  ///< 0: the mean free path's prior (docs/prior.md)
    double sigma_m = sensors::HkuSequence::lidar_model().sigma_m;
    double max_range_m = sensors::HkuSequence::lidar_model().max_range_m;
    double spurious_rate = sensors::HkuSequence::lidar_model().spurious_rate;
    int max_keyframes = 0;   ///< 0: all
    std::string backend = "cpu";
    bool synthetic = false;  ///< map the built-in synthetic room even if the keyframes are there
    /// Called before mapping with the line that says what is mapped, then after every tenth of the
    /// frames (and the last) with frames done, frames in all and the stats so far; may be empty.
    std::function<void(const std::string&)> announce;
    std::function<void(std::size_t done, std::size_t frames, const IntegrationStats& so_far, std::size_t voxels)> progress;
};

struct DemoResult {
    bool real = false;           ///< the HKU keyframes (else the synthetic room)
    std::string data;            ///< the folder mapped, or "synthetic"
    std::size_t frames = 0;
    IntegrationStats total;
    double read_s = 0.0, map_s = 0.0, save_s = 0.0, total_s = 0.0;
    std::size_t voxels = 0;
    std::uint64_t memory_bytes = 0, map_file_bytes = 0;
    double effective_prior_mean = 0.0;
    std::string map_file, slice_png;
    double slice_z_m = 0.0;      ///< the sensor's median height
    sensors::SliceLayout slice;  ///< where things are in the picture
};

/// Maps, saves the map (out_dir/hku_map.vdb or synthetic_map.vdb) and draws its slice (…_slice.png). Makes
/// out_dir and its parents first where they are missing: ConfigError if out_dir is empty, IoError if it
/// cannot be made, before anything is mapped. Throws what the readers, the integrator and the writers throw.
DemoResult run_demo(const DemoOptions& options);

/// The summary the demo writes beside its map (summary.json): every figure of the result and the
/// picture's layout (x_range_m, y_range_m and the panels' rectangles map world points to pixels).
nlohmann::json to_json(const DemoResult& result, const DemoOptions& options);

}  // namespace bench
}  // namespace crmap
