// Evaluation scenarios (crm.md §6): analytic scenes with exact truth, simulated sensors with a known
// noise, one CRM map and two log-odds maps (OctoMap's default model and the CRM papers' ramp model)
// fed the same rays, every metric after every scan. `crmap eval` and `crmap.evaluation` run these.
#pragma once

#include <cstdint>
#include <string>
#include <vector>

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

/// Runs one scenario and returns its result as a JSON object (text): the final metrics at the top
/// level (mae_crm, mae_logodds, mae_logodds_ramp, pearson_*, ic1_*, ic2_*, per voxel too), `series`
/// (every metric after every scan), `confusion` (states against truth), `histogram` (|e| − 2σ) and
/// `slice` (|e| and σ of every map in the voxel layer at slice_z_m). "logodds" is OctoMap with its
/// default sensor model. Metrics are over the voxels all three maps updated; truth is exact: a voxel
/// is occupied if any of 5³ points spread through it lies inside a solid. Throws ConfigError on bad
/// options, BackendError without OctoMap.
std::string run_scenario(const ScenarioOptions& options);

/// The default scenario at each noise level σ ∈ sigmas_voxels (in voxel sizes), as a JSON object with
/// `rows` (σ, and MAE, Ic(γ = 1), Pearson for each map) and a `markdown` table.
std::string run_sweep(const ScenarioOptions& base, const std::vector<double>& sigmas_voxels);

/// Ray consistency of held-out real data (crm.md §6) for CRM, OctoMap (default model) and the ramp
/// log-odds map, all fed the same rays, as a JSON object with one entry per data set in `sets`:
///   tum         9 TUM fr2/pioneer depth frames mapped at 0.05 m (Kinect as a stereo model), the 10th
///               held out (every 4th pixel);
///   middlebury  each Middlebury pair matched with SGBM, the pixels with x + y even mapped at 0.02 m,
///               the odd ones held out (every 4th);
///   hku         HKU keyframes 0–59 mapped at 0.2 m, keyframes 60–69 held out.
/// `data_dir` holds the data sets (../shared/data/README.md). Throws IoError / FormatError for
/// missing or bad data, BackendError without OctoMap (or, for middlebury, without OpenCV).
std::string run_real_data(const std::string& data_dir, const std::vector<std::string>& sets,
                          const CrmSettings& crm = CrmSettings{});

}  // namespace eval
}  // namespace crmap
