// The HKU keyframes as the harness measures them: world-frame points and the LiDAR origin of each, read
// once before any timing starts.
#pragma once

#include <string>
#include <vector>

#include "crmap/geometry.h"
#include "crmap/sensors/lidar.h"

namespace crmap {
namespace bench {

/// One keyframe ready to integrate: world-frame points (packed xyz) and the sensor origin.
struct WorldScan {
    std::vector<float> points_world;
    Vec3 origin_world;
};

/// The first `max_frames` (0: all) keyframes of the HKU sequence in `hku_dir`, in the world frame
/// (HkuSequence::points_world). Throws what HkuSequence::open and the PCD reader throw.
std::vector<WorldScan> load_hku_scans(const std::string& hku_dir, int max_frames);

/// The data set's LiDAR model (HkuSequence::lidar_model) with the range and noise a run asks for.
sensors::LidarModel hku_lidar_model(double max_range_m, double sigma_m);

}  // namespace bench
}  // namespace crmap
