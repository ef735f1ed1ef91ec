// The throughput benchmark (`crmap bench`): every CRM backend, belief storage and lean-tier tolerance
// against OctoMap on the same HKU keyframes, with the speed of each stage, the memory of each map, the
// share of the machine's read-modify-write bandwidth the belief pass uses, and how far the lossy
// configurations drift from exact CRM in float32 storage.
#pragma once

#include <cstddef>
#include <cstdint>
#include <functional>
#include <nlohmann/json_fwd.hpp>
#include <optional>
#include <string>
#include <vector>

#include "crmap/integrator.h"
#include "crmap/map.h"
#include "crmap/sensors/hku.h"

namespace crmap {
namespace bench {

/// What the benchmark runs: every (voxel size, backend) pair, and for the CRM backends every (storage,
/// tolerance) configuration.
struct ThroughputOptions {
    /// The HKU sequence folder itself (lidar3d_hku1/), resolved by the caller.
    std::string hku_dir;
    std::vector<double> voxel_sizes_m{0.1, 0.2};
    /// sequential, cpu, opencl (crmap::backend_from_string) and octomap (the peer).
    std::vector<std::string> backends{"sequential", "cpu", "opencl", "octomap"};
    /// Belief storage of the CRM runs; a non-float32 run is compared with the float32 run of the same
    /// backend and voxel size (which then must be in the list too).
    std::vector<std::string> storages{"float32"};
    /// The lean tier's tolerances of the CRM runs (MapOptions::compact_tolerance; 0: exact CRM). Every
    /// run other than float32 at 0 is compared with that exact float32 run of the same backend.
    std::vector<double> compact_tolerances{0.0, MapOptions{}.compact_tolerance};
    int keyframes = 0;  ///< the first N keyframes; 0: all
    /// Runs of each (voxel size, backend, storage), in [1, 100]; storages run in a rotated order each
    /// time, and speeds are medians over the runs (ratios: the median of each run's ratio to its
    /// float32 run).
    int repeats = 1;
    double max_range_m = sensors::HkuSequence::lidar_model().max_range_m;
    double sigma_m = sensors::HkuSequence::lidar_model().sigma_m;
    double prior_mean = MapOptions{}.prior_mean;  ///< 0: the mean free path's prior
    std::size_t max_rays_per_batch = 0;           ///< IntegratorOptions::max_rays_per_batch (0: its default)
    bool interleave_batches = IntegratorOptions{}.interleave_batches;  ///< IntegratorOptions::interleave_batches
    /// Each run's speed over its first N keyframes is reported too, from the same runs' keyframe times:
    /// the robot exploring new space, where every keyframe creates most of the voxels it crosses. 0: not
    /// reported.
    std::size_t early_keyframes = 20;
    /// Receives the progress text as it happens (whole and partial lines, newlines included); none: quiet.
    std::function<void(const std::string&)> progress;
};

/// Wall time of a CRM run by pipeline stage (IntegrationStats), summed over the keyframes.
struct StageTimes {
    double traverse_s = 0.0, allocate_s = 0.0, bucket_s = 0.0, ray_pass_s = 0.0, belief_pass_s = 0.0;
};

/// A lossy CRM run against exact CRM in float32 storage fed the same rays, over every voxel the exact
/// map stores.
struct Agreement {
    std::size_t voxels = 0;  ///< voxels compared
    double max_abs_delta_mean = 0.0, max_abs_delta_std = 0.0;
    double p999_abs_delta_mean = 0.0, p999_abs_delta_std = 0.0;  ///< 99.9 % of the voxels are within these
    std::size_t voxels_delta_mean_over_2e3 = 0;                   ///< voxels whose mean moved by more than 2e-3
    std::size_t voxels_state_identical = 0;                       ///< voxels with the same free/occupied/unknown state
};

/// One configuration's figures: integration speeds are medians over the repeats; latencies, voxel
/// counts, memory, stage times and agreement are the first run's.
struct ThroughputRun {
    std::string backend;
    std::string storage = "float32";  ///< belief storage (float32 for OctoMap)
    double compact_tolerance = 0.0;   ///< MapOptions::compact_tolerance (0 for OctoMap)
    double voxel_size_m = 0.0;
    bool ok = false;   ///< false: not run (note says why) and every figure below is unset
    std::string note;  ///< why it did not run; the OpenCL device; the OctoMap version

    std::size_t rays = 0;
    std::vector<double> seconds_each_repeat;  ///< integration time of each repeat (s)
    double seconds = 0.0;                     ///< median of seconds_each_repeat
    double rays_per_s = 0.0;                  ///< rays / seconds
    std::optional<double> ratio_to_octomap;   ///< rays_per_s over OctoMap's at this voxel size, if it ran
    /// Median over repeats of this run's speed over the exact float32 run's of the same backend and voxel
    /// size, repeat by repeat; 0: no such run (or a different number of repeats).
    double ratio_to_exact_float32 = 0.0;
    std::size_t stored_voxels = 0;
    std::uint64_t map_bytes = 0;
    std::optional<double> memory_ratio_to_octomap;  ///< map_bytes over OctoMap's tree, if it ran
    /// The resident memory the run added at its peak: the map and everything the integration held on
    /// the way (batches, the backend's buffers), measured by resetting the kernel's peak before the run
    /// (Linux); unset where that is not possible.
    std::optional<std::uint64_t> peak_rss_added_bytes;
    std::optional<double> peak_rss_ratio_to_octomap;  ///< over OctoMap's run's, when both are known
    double frame_s_median = 0.0, frame_s_p95 = 0.0, frame_s_max = 0.0;  ///< keyframe latency (s)
    /// The first early_keyframes keyframes (fewer when the run has fewer; 0: not reported): their rays
    /// over their time, the median over the repeats, and its ratio to OctoMap's over the same keyframes.
    std::size_t early_keyframes = 0, early_rays = 0;
    double early_rays_per_s = 0.0;
    std::optional<double> early_ratio_to_octomap;

    // CRM runs only (backend other than octomap):
    std::size_t voxel_updates = 0, voxels_touched = 0, compact_voxels = 0;
    double belief_pass_voxels_per_s = 0.0;  ///< voxels_touched over the median belief-pass time
    /// Bytes the belief pass reads and writes per second over the machine's read-modify-write bandwidth.
    double belief_pass_bandwidth_fraction = 0.0;
    StageTimes stages;
    MemoryUsage memory;
    /// opencl: bytes moved host → device and device → host over the run (IntegrationStats); 0 on the
    /// host backends.
    std::uint64_t device_bytes_in = 0, device_bytes_out = 0;
    /// opencl: bytes of the OpenCL buffers the backend held of its own at the end of the run, beside
    /// map_bytes (Integrator::device_memory_bytes); 0 on the host backends.
    std::uint64_t device_memory_bytes = 0;
    /// Their sum per ray.
    double device_bytes_per_ray() const { return double(device_bytes_in + device_bytes_out) / double(rays > 0 ? rays : 1); }
    std::optional<Agreement> vs_exact_float32;  ///< runs other than exact float32 with that run to compare

    /// A CRM run (not the OctoMap peer).
    bool crm() const { return backend != "octomap"; }
};

struct ThroughputResult {
    std::string hku_dir;
    std::size_t keyframes = 0, points = 0;
    double max_range_m = 0.0;
    double prior_mean = 0.0;  ///< as given (0: from the mean free path of MapOptions)
    int threads = 0;          ///< TBB's concurrency
    double rmw_bandwidth_bytes_per_s = 0.0;
    int repeats = 1;
    std::vector<ThroughputRun> runs;  ///< by voxel size, backend, then configuration
    std::uint64_t process_peak_rss_bytes = 0;  ///< over the whole run, every map kept for comparison (0: unknown)
};

/// Runs the benchmark. Throws ConfigError for a storage, tolerance or repeat count out of range and what
/// load_hku_scans throws for the keyframes; a backend that cannot start (BackendError) gives a run with
/// ok = false instead.
ThroughputResult run_throughput(const ThroughputOptions& options);

/// The result as the JSON `crmap bench --json` writes.
nlohmann::json to_json(const ThroughputResult& result);

/// The markdown tables `crmap bench` prints and writes: speeds, memory, agreement, peak memory.
std::string markdown_table(const ThroughputResult& result);

}  // namespace bench
}  // namespace crmap
