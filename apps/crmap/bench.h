// `crmap bench` (throughput against OctoMap on the HKU keyframes) and `crmap divergence` (batched
// against sequential CRM on the same data).
#pragma once

#include <string>
#include <vector>

#include "crmap/map.h"
#include "crmap/sensors/hku.h"

namespace crmap_cli {

struct BenchOptions {
    std::string data_dir;  // holds lidar3d_hku1/; empty: $CRMAP_DATA, else ../shared/data
    std::vector<double> voxel_sizes_m{0.1, 0.2};
    std::vector<std::string> backends{"sequential", "cpu", "opencl", "octomap"};
    /// Belief storage of the CRM runs; a non-float32 run is compared with the float32 run of the same
    /// backend and voxel size (which then must be in the list too).
    std::vector<std::string> storages{"float32"};
    /// The lean tier's tolerances of the CRM runs (MapOptions::compact_tolerance; 0: exact CRM). Every
    /// run other than float32 at 0 is compared with that exact float32 run of the same backend.
    std::vector<double> compact_tolerances{0.0, crmap::MapOptions{}.compact_tolerance};
    int keyframes = 0;  // 0: all
    /// Runs of each (voxel size, backend, storage); storages run in a rotated order each time, and
    /// speeds are medians over the runs (ratios: the median of each run's ratio to its float32 run).
    int repeats = 1;
    double max_range_m = crmap::sensors::HkuSequence::lidar_model().max_range_m;
    double sigma_m = crmap::sensors::HkuSequence::lidar_model().sigma_m;
    double prior_mean = crmap::MapOptions{}.prior_mean;  // 0: the mean free path's prior
    std::size_t max_rays_per_batch = 0;
    std::string json_path;      // "" : none
    std::string markdown_path;  // "" : none
};

int run_bench(const BenchOptions& options);

struct DivergenceOptions {
    std::string data_dir;
    double voxel_size_m = 0.1;
    int keyframes = 60;
    std::vector<std::size_t> batches{1, 64, 1024, 0};  // 0: a whole keyframe
    double max_range_m = crmap::sensors::HkuSequence::lidar_model().max_range_m;
    double sigma_m = crmap::sensors::HkuSequence::lidar_model().sigma_m;
    double prior_mean = crmap::MapOptions{}.prior_mean;  // 0: the mean free path's prior
    std::string json_path;
};

int run_divergence(const DivergenceOptions& options);

}  // namespace crmap_cli
