// The HKU keyframes as the harness measures them: world-frame points and the LiDAR origin of each, read
// once before any timing starts.
#pragma once

#include <string>
#include <vector>

#include "crmap/geometry.h"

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

}  // namespace bench
}  // namespace crmap
