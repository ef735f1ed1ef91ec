// The divergence study (`crmap divergence`): how far CRM integrated in batches on the cpu backend drifts
// from sequential CRM (one ray at a time) fed the same HKU keyframes.
#pragma once

#include <cstddef>
#include <functional>
#include <nlohmann/json_fwd.hpp>
#include <string>
#include <vector>

#include "crmap/map.h"
#include "crmap/sensors/hku.h"

namespace crmap {
namespace bench {

struct DivergenceOptions {
    /// The HKU sequence folder itself (lidar3d_hku1/), resolved by the caller.
    std::string hku_dir;
    double voxel_size_m = 0.1;
    int keyframes = 60;  ///< the first N keyframes; 0: all
    std::vector<std::size_t> batches{1, 64, 1024, 2048, 0};  ///< rays per batch to compare; 0: a whole keyframe
    double max_range_m = sensors::HkuSequence::lidar_model().max_range_m;
    double sigma_m = sensors::HkuSequence::lidar_model().sigma_m;
    double prior_mean = MapOptions{}.prior_mean;  ///< 0: the mean free path's prior
    /// Receives the progress text as it happens (whole lines, newlines included); none: quiet.
    std::function<void(const std::string&)> progress;
};

/// One batch size against the sequential map, over every voxel the sequential map stores.
struct DivergenceBatch {
    std::size_t rays_per_batch = 0;  ///< 0: a whole keyframe
    /// IntegratorOptions::interleave_batches (false also where the order cannot matter: 1 ray or a
    /// whole keyframe per batch, measured once).
    bool interleaved = false;
    double max_abs_delta_mean = 0.0, mean_abs_delta_mean = 0.0, max_abs_delta_std = 0.0;
    std::size_t voxels_state_differs = 0;  ///< voxels whose free/occupied/unknown state differs
    double cpu_rays_per_s = 0.0;
    std::size_t voxels = 0;  ///< voxels the batched map stores
};

struct DivergenceResult {
    std::size_t keyframes = 0;
    double voxel_size_m = 0.0;
    std::size_t voxels = 0;  ///< voxels the sequential map stores (those compared)
    double sequential_rays_per_s = 0.0;
    std::vector<DivergenceBatch> batches;  ///< in the order of DivergenceOptions::batches
};

/// Runs the study. Throws what load_hku_scans, Map and Integrator throw.
DivergenceResult run_divergence(const DivergenceOptions& options);

/// "whole keyframe" for 0, else the number.
std::string batch_label(std::size_t rays_per_batch);

/// "interleaved" or "input" (IntegratorOptions::interleave_batches), "either" where the order cannot
/// matter (one ray or a whole keyframe per batch).
std::string batch_order(const DivergenceBatch& batch);

/// The result as the JSON `crmap divergence --json` writes.
nlohmann::json to_json(const DivergenceResult& result);

/// The table `crmap divergence` prints: one row per batch size.
std::string markdown_table(const DivergenceResult& result);

}  // namespace bench
}  // namespace crmap
