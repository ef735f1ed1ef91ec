// Evaluation scenarios (crm.md §6): analytic scenes with exact truth, simulated sensors with a known
// noise, one CRM map and two log-odds maps (OctoMap's default model and the CRM papers' ramp model)
// fed the same rays, every metric after every scan; and held-out ray consistency on real data. Typed
// results, with their JSON and markdown beside them. `crmap eval` and `crmap.evaluation` run these.
#pragma once

#include <cstdint>
#include <nlohmann/json_fwd.hpp>
#include <optional>
#include <string>
#include <utility>
#include <vector>

#include "crmap/eval/metrics.h"
#include "crmap/integrator.h"
#include "crmap/map.h"

namespace crmap {
namespace eval {

/// The CRM side of an evaluation: the library's map and integrator defaults (the cpu backend), which a
/// caller may change to compare settings. Each scenario and data set sets the voxel size itself.
struct CrmSettings {
    MapOptions map;
    IntegratorOptions integrator;
    CrmSettings() { integrator.backend = Backend::Cpu; }
    /// The defaults with a backend by name (backend_from_string), a prior mean (0: the mean free path's)
    /// and frame evidence: what the CLI's evaluation commands let a user change.
    static CrmSettings with(const std::string& backend, double prior_mean, std::uint32_t frame_evidence_rays) {
        CrmSettings s;
        s.map.prior_mean = prior_mean;
        s.integrator.backend = backend_from_string(backend);
        s.integrator.frame_evidence_rays = frame_evidence_rays;
        return s;
    }
    /// The map options for voxel size `voxel_size_m`.
    MapOptions map_at(double voxel_size_m) const {
        MapOptions o = map;
        o.voxel_size_m = voxel_size_m;
        return o;
    }
};

struct ScenarioOptions {
    /// default: a LiDAR and a stereo camera in Scene::furnished_room(); lidar: the LiDAR alone;
    /// stereo: the camera alone (scenario_description() says more).
    std::string name = "default";
    double voxel_size_m = 0.1;
    /// Sensor noise in voxel sizes: the LiDAR's range σ, and the stereo camera's depth σ at 3 m
    /// (σ_d = σ f b / 3²). Both maps' sensor models know it.
    double sigma_voxels = 1.0;
    int rounds = 3;               ///< passes along Scene::evaluation_path() (8 poses each), ≥ 1
    std::uint64_t seed = 1;       ///< sensor noise
    double slice_z_m = 1.0;       ///< height of the top-down slice in the result
    CrmSettings crm;              ///< the CRM map's options (voxel_size_m above wins) and integrator
    /// Throws ConfigError naming the first invalid field.
    void validate() const;
};

/// The scenario names run_scenario accepts.
std::vector<std::string> scenario_names();
/// A sentence on what a scenario does. Throws ConfigError for an unknown name.
std::string scenario_description(const std::string& name);

/// The maps a scenario compares, in this order everywhere: CRM, OctoMap with its default sensor model
/// ("logodds") and the ramp log-odds map ("logodds_ramp"); the keys name them in the JSON.
inline constexpr int kScenarioMaps = 3;
inline constexpr const char* kScenarioMapKeys[kScenarioMaps] = {"crm", "logodds", "logodds_ramp"};

/// One compared map's figures in a scenario. Metrics are over the voxels all three maps updated
/// (ScenarioResult::voxels_compared) unless said otherwise; truth is exact.
struct ScenarioMapResult {
    ErrorStats stats;                    ///< after the last scan
    ErrorStats observable;               ///< over ScenarioResult::observable_voxels only
    Confusion confusion;                 ///< planner states against truth
    std::vector<std::size_t> histogram;  ///< counts of |e| − 2σ in the bins of ScenarioResult::histogram_edges
    double seconds = 0.0;                ///< wall time spent feeding this map (a timing, not a result)
    std::vector<ErrorStats> series;      ///< after every scan, over the voxels compared at that scan
    /// |e| and σ in the slice's voxels (ScenarioSlice order), NaN where the map never updated the voxel.
    std::vector<double> slice_abs_error, slice_std;
};

/// The top-down voxel layer through ScenarioOptions::slice_z_m: voxel (x, y) is entry
/// (y − y0)/s · width + (x − x0)/s, rows from low y to high y.
struct ScenarioSlice {
    double z_m = 0.0, x0_m = 0.0, y0_m = 0.0, voxel_size_m = 0.0;
    int width = 0, height = 0;
    std::vector<double> truth;  ///< 1 occupied, 0 free
};

/// What run_scenario measured.
struct ScenarioResult {
    std::string scenario;            ///< ScenarioOptions::name
    double voxel_size_m = 0.0;
    double sigma_voxels = 0.0;
    double sigma_m = 0.0;            ///< sigma_voxels · voxel_size_m
    double stereo_sigma_disparity_px = 0.0;
    int rounds = 0;
    std::size_t scans = 0;
    std::uint64_t seed = 0;
    double prior_mean_crm = 0.0;     ///< the CRM map's effective prior mean
    std::uint32_t frame_evidence_rays = 0;
    Backend backend = Backend::Cpu;  ///< the backend the CRM integrator ran
    std::size_t voxels_compared = 0;     ///< voxels all three maps updated
    std::size_t observable_voxels = 0;   ///< of those, free ones and occupied ones with a free face neighbour
    ScenarioMapResult maps[kScenarioMaps];  ///< in kScenarioMapKeys order
    /// CRM with σ scaled by crm_std_scale = 0.5/σ_prior (crm.md §5): final, over the observable voxels,
    /// and after every scan.
    double crm_std_scale = 1.0;
    ErrorStats crm_scaled_stats, crm_scaled_observable;
    std::vector<ErrorStats> crm_scaled_series;
    std::vector<std::size_t> series_scans, series_voxels_compared;  ///< per scan: scans so far, voxels compared
    std::vector<double> histogram_edges;  ///< bin edges of |e| − 2σ over [−1, 1]
    ScenarioSlice slice;
};

/// Runs one scenario: a CRM map and two log-odds maps ("logodds" is OctoMap with its default sensor
/// model) fed the same rays, every metric after every scan. Metrics are over the voxels all three maps
/// updated; truth is exact: a voxel is occupied if any of 5³ points spread through it lies inside a
/// solid. Throws ConfigError on bad options, BackendError without OctoMap.
ScenarioResult run_scenario(const ScenarioOptions& options);

/// The result as the JSON object `crmap eval` writes and crmap.evaluation.run returns: the final
/// metrics at the top level (mae_crm, mae_logodds, mae_logodds_ramp, pearson_*, ic1_*, ic2_*, per voxel
/// too), `series`, `confusion`, `histogram`, `observable` and `slice` (null where never updated).
nlohmann::json to_json(const ScenarioResult& result);

/// The summary `crmap eval` prints: the final metrics, confusion rates and timings of each map, CRM with
/// scaled σ, and the metrics over the observable voxels, as markdown tables.
std::string summary_markdown(const ScenarioResult& result);

/// A scenario run at several noise levels.
struct SweepOptions {
    ScenarioOptions scenario;                               ///< sigma_voxels is replaced by each level
    std::vector<double> sigmas_voxels{0.25, 0.5, 1.0, 2.0, 3.0};  ///< noise levels, in voxel sizes
};

/// One noise level of a sweep: the final metrics of each map.
struct SweepRow {
    double sigma_voxels = 0.0;
    std::size_t voxels_compared = 0;
    ErrorStats maps[kScenarioMaps];  ///< in kScenarioMapKeys order
    double ic1_crm_scaled_std = 0.0;
};

struct SweepResult {
    std::string scenario;
    std::vector<SweepRow> rows;
};

/// The scenario at each noise level of options.sigmas_voxels. Throws ConfigError if there is none, and
/// what run_scenario throws.
SweepResult run_sweep(const SweepOptions& options);

/// The sweep as a markdown table: σ, and MAE, Ic(γ = 1) (CRM raw and scaled) and Pearson for each map.
std::string markdown_table(const SweepResult& result);

/// The sweep as JSON: `scenario`, `rows` (σ, and MAE, Ic(γ = 1), Ic per voxel, Pearson for each map)
/// and the `markdown` table.
nlohmann::json to_json(const SweepResult& result);

/// Which real data sets run_real_data maps, and with what.
struct RealDataOptions {
    std::string data_dir;  ///< the folder holding the data sets (../shared/data/README.md); required
    std::vector<std::string> sets{"tum", "middlebury", "hku"};  ///< any of these, in this order of output
    CrmSettings crm;
    /// Throws ConfigError for an empty data_dir or a set that is none of those above (run_real_data checks
    /// this before it maps anything).
    void validate() const;
};

/// Held-out ray consistency (crm.md §6) of one set of rays: the share of rays consistent with each map,
/// all fed the same mapped rays, weighted by rays where several sets are pooled.
struct HeldOutConsistency {
    std::size_t held_out_rays = 0;
    double crm = 0.0;                ///< CRM with its own state thresholds
    double crm_logodds_rule = 0.0;   ///< CRM deciding as a log-odds map does (logodds_like_thresholds)
    double logodds = 0.0;            ///< OctoMap, default sensor model
    double logodds_ramp = 0.0;       ///< the ramp log-odds map
    /// CRM under each decision rule of the rule study (docs/evaluation.md).
    std::vector<std::pair<StateThresholds, double>> crm_by_rule;
    /// How the held-out rays fail, for CRM (its own thresholds), OctoMap and the ramp map.
    RayFailures failures_crm, failures_logodds, failures_logodds_ramp;
};

/// TUM fr2/pioneer: all frames but the last mapped at voxel_size_m, every 4th pixel of the last held out.
struct TumHeldOut {
    std::size_t frames_mapped = 0;
    double voxel_size_m = 0.0;
    HeldOutConsistency consistency;
};

/// Middlebury: per scene (Adirondack, Motorcycle, Piano), and all scenes' held-out rays pooled.
struct MiddleburyHeldOut {
    double voxel_size_m = 0.0;
    std::vector<std::pair<std::string, HeldOutConsistency>> scenes;
    HeldOutConsistency all;
};

/// HKU: keyframes 0 .. keyframes_mapped − 1 mapped, the next keyframes_held_out held out.
struct HkuHeldOut {
    std::size_t keyframes_mapped = 0, keyframes_held_out = 0;
    double voxel_size_m = 0.0;
    HeldOutConsistency consistency;
};

/// The data sets run_real_data mapped (the others are empty).
struct RealDataResult {
    std::optional<TumHeldOut> tum;
    std::optional<MiddleburyHeldOut> middlebury;
    std::optional<HkuHeldOut> hku;
};

/// Ray consistency of held-out real data (crm.md §6) for CRM, OctoMap (default model) and the ramp
/// log-odds map, all fed the same rays, for each data set in `options.sets`:
///   tum         9 TUM fr2/pioneer depth frames mapped at 0.05 m (Kinect as a stereo model), the 10th
///               held out (every 4th pixel);
///   middlebury  each Middlebury pair matched with SGBM, the pixels with x + y even mapped at 0.02 m,
///               the odd ones held out (every 4th);
///   hku         HKU keyframes 0–59 mapped at 0.2 m, keyframes 60–69 held out.
/// Throws ConfigError for an unknown set or no data_dir, IoError / FormatError for missing or bad data,
/// BackendError without OctoMap (or, for middlebury, without OpenCV).
RealDataResult run_real_data(const RealDataOptions& options);

/// The JSON of one held-out set (held_out_rays, ray_consistency_crm, ..._crm_by_rule) with `extra` merged in.
nlohmann::json to_json(const HeldOutConsistency& consistency, nlohmann::json extra);
/// The tum entry: the held-out set with frames_mapped and voxel_size_m.
nlohmann::json to_json(const TumHeldOut& tum);
/// The middlebury entry: one held-out set per scene and `all`, each with voxel_size_m.
nlohmann::json to_json(const MiddleburyHeldOut& middlebury);
/// The hku entry: the held-out set with keyframes_mapped, keyframes_held_out and voxel_size_m.
nlohmann::json to_json(const HkuHeldOut& hku);
/// One entry per data set run: `tum`, `middlebury` (per scene and `all`), `hku`; null if none ran.
nlohmann::json to_json(const RealDataResult& result);

/// The table `crmap eval real` prints: held-out rays and ray consistency of each map, per data set.
std::string markdown_table(const RealDataResult& result);

}  // namespace eval
}  // namespace crmap
