// The sensor experiments on real and analytic data (`crmap experiment NAME`): stereo (Middlebury),
// tum (Kinect), fusion (analytic room), veiling (HKU LiDAR) and pose (CARMEN logs, pose uncertainty).
// Each takes ExperimentOptions and returns a typed result; to_json gives the JSON the tool writes and
// markdown the tables it prints.
#pragma once

#include <cstddef>
#include <nlohmann/json_fwd.hpp>
#include <string>
#include <vector>

#include "crmap/eval/metrics.h"
#include "crmap/eval/scenario.h"

namespace crmap {
namespace eval {

/// What every experiment takes. Each experiment sets its voxel size itself.
struct ExperimentOptions {
    /// The folder holding the data sets (../shared/data/README.md); all but fusion need it and throw
    /// ConfigError if it is empty.
    std::string data_dir;
    CrmSettings crm;  ///< the CRM maps' settings
};

/// The experiment names, in the order `crmap experiment` lists them.
std::vector<std::string> experiment_names();

// ---------------------------------------------------------------------------------------------------
// stereo: each Middlebury pair matched with SGBM at 2 cm; σ_d and the outlier rate ε from the matching
// errors against the true disparity; CRM and OctoMap maps from the same rays (every 2nd pixel) against
// the true surface, and against the share of true rays each voxel blocks (CRM's m).

/// Ic(γ = 1) over the truly occupied and the truly free voxels: where the unowned error lies.
struct Ic1Split {
    double truth_occupied = 0.0, truth_free = 0.0;
    std::size_t voxels_truth_occupied = 0;
};

struct StereoSceneResult {
    std::string name;                  ///< Adirondack, Motorcycle, Piano
    double sigma_disparity_px = 0.0;   ///< 1.4826 · MAD of matched − true disparity (non-occluded pixels)
    double outlier_rate = 0.0;         ///< share of errors beyond 4σ_d, clamped to [0.005, 0.5]
    std::size_t matched_pixels = 0;    ///< non-occluded pixels with a match and a true disparity
    std::size_t rays = 0;              ///< rays CRM integrated
    double voxel_size_m = 0.0;
    ErrorStats crm, octomap;           ///< against the true surface, over the voxels both updated
    Ic1Split crm_ic1_split, octomap_ic1_split;
    ErrorStats crm_vs_blocked_share, octomap_vs_blocked_share;  ///< over the compared voxels true rays reach
    /// CRM's σ scaled by crm_std_scale = 0.5/σ_prior (crm.md §5, the footing of a Bernoulli std): the same
    /// voxels and means, so the same MAE and Pearson, against either truth.
    double crm_std_scale = 1.0;
    ErrorStats crm_scaled, crm_scaled_vs_blocked_share;
};

struct StereoExperiment {
    std::vector<StereoSceneResult> scenes;
};

/// Throws IoError / FormatError for missing or bad data, BackendError without OctoMap or OpenCV.
StereoExperiment run_stereo_experiment(const ExperimentOptions& options);
/// One object per scene: the noise estimates, rays, each map's ErrorStats and Ic(γ = 1) split, and CRM's
/// with scaled σ.
nlohmann::json to_json(const StereoExperiment& result);
/// Two tables: against the true surface, and against the blocked share; CRM's Ic with raw and scaled σ.
std::string markdown(const StereoExperiment& result);

// ---------------------------------------------------------------------------------------------------
// tum: 9 TUM frames mapped, ray consistency of the 10th (run_real_data's tum set).

/// Throws as run_real_data does.
TumHeldOut run_tum_experiment(const ExperimentOptions& options);
/// One row: frames mapped, held-out rays, ray consistency of CRM, OctoMap and the ramp map. Its JSON is
/// to_json(const TumHeldOut&) of scenario.h.
std::string markdown(const TumHeldOut& result);

// ---------------------------------------------------------------------------------------------------
// fusion: the analytic room mapped by a precise short-range LiDAR (σ = 2 cm, 3 m), a far-reaching
// stereo camera (σ_d = 0.5 px, 8 m) and both, at 0.1 m.

struct FusionExperiment {
    /// Over the voxels all three maps observed (σ below 95 % of the prior's): LiDAR, camera, fused.
    ErrorStats lidar, camera, fused;
    /// Over every voxel all three maps updated (voxels_updated_by_all of them).
    ErrorStats lidar_all_updated, camera_all_updated, fused_all_updated;
    std::size_t voxels_updated_by_all = 0;
    /// Median σ of the fused map where only the camera saw, and where the LiDAR saw too.
    double median_std_camera_only = 0.0, median_std_with_lidar = 0.0;
    std::size_t voxels_camera_only = 0, voxels_with_lidar = 0;
};

/// Needs no data.
FusionExperiment run_fusion_experiment(const ExperimentOptions& options);
/// Each map's ErrorStats (observed by all, and all updated) and the fused map's median σ.
nlohmann::json to_json(const FusionExperiment& result);
/// The three maps' MAE, Pearson and Ic(γ = 1) per voxel, and the median σ sentence.
std::string markdown(const FusionExperiment& result);

// ---------------------------------------------------------------------------------------------------
// veiling: 60 HKU keyframes mapped with and without the veiling filter; the next 10 held out.

struct VeilingExperiment {
    std::size_t keyframes_mapped = 0, held_out_keyframes = 0;
    std::size_t points = 0, removed = 0;  ///< points of the mapped keyframes, and those the filter removed
    /// Mean over the held-out keyframes, without and with the filter: ray consistency, and the share of
    /// rays through a voxel the map calls occupied (phantom obstacles).
    double ray_consistency_without = 0.0, ray_consistency_with = 0.0;
    double contradicted_rays_without = 0.0, contradicted_rays_with = 0.0;
};

/// Throws IoError / FormatError for missing or bad data.
VeilingExperiment run_veiling_experiment(const ExperimentOptions& options);
/// Every field of the result.
nlohmann::json to_json(const VeilingExperiment& result);
/// One row: points removed, and the held-out figures without / with the filter.
std::string markdown(const VeilingExperiment& result);

// ---------------------------------------------------------------------------------------------------
// pose: the corrected CARMEN poses are the truth; every scan's pose gets independent Gaussian noise of a
// known covariance; maps from the noisy poses with and without that covariance are compared with the
// scans and with the map from the true poses. Then the cost against the pose samples M on the first HKU
// keyframes.

struct PoseMapResult {
    std::string name;  ///< which poses, and how the covariance was used
    double ray_consistency_true_poses = 0.0, ray_consistency_noisy_poses = 0.0;  ///< of every 5th scan
    ErrorStats vs_true_map;  ///< against the true-pose map's mean, over the voxels every map updated
    double integration_s = 0.0;  ///< wall time (a timing, not a result)
};

struct PoseLogResult {
    std::string log;  ///< Intel, fr079
    std::size_t scans = 0, every_nth_scan = 0;
    double voxel_size_m = 0.0, sigma_xy_m = 0.0, sigma_theta_rad = 0.0, max_range_m = 0.0;
    int samples_per_ray = 0, samples_per_ray_default_cap = 0;
    std::size_t voxels_compared = 0;
    std::vector<PoseMapResult> maps;
};

/// One M of the cost study (all rates are wall-clock timings).
struct PoseCostRow {
    int samples = 0;
    std::size_t rays = 0, measurements = 0;
    double wall_s = 0.0, keyframes_per_s = 0.0, real_time_factor = 0.0;
};

struct PoseExperiment {
    PoseLogResult intel, fr079;
    std::size_t cost_keyframes = 0;  ///< HKU keyframes the cost study integrates
    Backend cost_backend = Backend::Cpu;
    double hku_keyframe_rate_hz = 0.0;  ///< keyframes per second of the recorded sequence
    std::vector<PoseCostRow> cost;
};

/// Throws IoError / FormatError for missing or bad data.
PoseExperiment run_pose_experiment(const ExperimentOptions& options);
/// `intel` and `fr079` (settings and one entry per map), `cost` (one entry per M) and the HKU rate.
nlohmann::json to_json(const PoseExperiment& result);
/// A table per log, then the cost table.
std::string markdown(const PoseExperiment& result);

}  // namespace eval
}  // namespace crmap
