#include "hku_frames.h"

#include <algorithm>

#include "crmap/sensors/hku.h"

namespace crmap {
namespace bench {

std::vector<WorldScan> load_hku_scans(const std::string& hku_dir, int max_frames) {
    const auto seq = sensors::HkuSequence::open(hku_dir);
    std::size_t n = seq.size();
    if (max_frames > 0) n = std::min(n, std::size_t(max_frames));
    std::vector<WorldScan> scans(n);
    for (std::size_t i = 0; i < n; ++i) {
        scans[i].points_world = seq.points_world(i).xyz;
        scans[i].origin_world = seq[i].origin_world;
    }
    return scans;
}

sensors::LidarModel hku_lidar_model(double max_range_m, double sigma_m) {
    sensors::LidarModel lidar = sensors::HkuSequence::lidar_model();
    lidar.max_range_m = max_range_m;
    lidar.sigma_m = sigma_m;
    return lidar;
}

}  // namespace bench
}  // namespace crmap
