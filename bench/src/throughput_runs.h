// One run of the throughput benchmark: a CRM configuration or OctoMap integrating every keyframe, and
// the comparison of a lossy CRM map with exact CRM.
#pragma once

#include <memory>
#include <string>
#include <vector>

#include "crmap/bench/throughput.h"
#include "crmap/map.h"
#include "hku_frames.h"

namespace crmap {
namespace bench {
namespace detail {

/// One CRM configuration of the benchmark: a belief storage and a lean-tier tolerance.
struct CrmConfig {
    std::string storage;
    double tolerance;
    bool exact_float32() const { return storage == "float32" && tolerance == 0.0; }
};

/// What one run measured, before the medians over repeats and the ratios between runs.
struct RawRun {
    std::string backend;
    std::string storage = "float32";
    double tolerance = 0.0;           ///< MapOptions::compact_tolerance
    std::shared_ptr<Map> map;         ///< CRM runs: kept for the comparison with exact float32
    double voxel_size_m = 0;
    bool ok = false;
    std::string note;
    std::size_t rays = 0, voxel_updates = 0, voxels = 0, voxels_touched = 0, compact_voxels = 0;
    double seconds = 0, belief_pass_s = 0;
    std::uint64_t map_bytes = 0;
    std::uint64_t peak_rss_added_bytes = 0;  ///< the resident memory the run added at its peak (0: unknown)
    std::uint64_t device_bytes_in = 0, device_bytes_out = 0;  ///< opencl: host ↔ device transfers
    std::uint64_t device_memory_bytes = 0;                    ///< opencl: its own buffers at the end
    MemoryUsage usage;  ///< CRM runs: map_bytes by part
    std::vector<double> frame_s;       ///< per keyframe: its integration time (s)
    std::vector<std::size_t> frame_rays;  ///< per keyframe: its rays
    StageTimes stages;
    /// Every repeat's integration and belief-pass time (the first run's are seconds, belief_pass_s), and
    /// the time of its first `early_keyframes` keyframes (early_seconds).
    std::vector<double> repeat_seconds, repeat_belief_pass_s, repeat_early_seconds;
};

/// Integrates every scan into a fresh CRM map of voxel size `voxel_size_m` with `backend`; a backend that
/// cannot start gives ok = false and its reason as the note.
RawRun run_crm(const std::string& backend, const CrmConfig& config, double voxel_size_m,
               const std::vector<WorldScan>& scans, const ThroughputOptions& options);

/// Inserts every scan into an OctoMap tree (insertPointCloud, its default sensor model); without
/// OctoMap in the build, ok = false and a note saying so.
RawRun run_octomap(double voxel_size_m, const std::vector<WorldScan>& scans, const ThroughputOptions& options);

/// The time and the rays of a run's first `keyframes` keyframes (all of them when it has fewer).
double early_seconds(const RawRun& run, std::size_t keyframes);
std::size_t early_rays(const RawRun& run, std::size_t keyframes);

/// `lossy` against `exact` over every voxel `exact` stores (both fed the same rays).
Agreement compare_maps(const Map& exact, const Map& lossy);

}  // namespace detail
}  // namespace bench
}  // namespace crmap
