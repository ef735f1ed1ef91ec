#include "crmap/eval/scenario.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <limits>
#include <memory>
#include <unordered_map>

#include "crmap/errors.h"
#include "crmap/eval/logodds.h"
#include "crmap/eval/metrics.h"
#include "crmap/integrator.h"
#include "crmap/map.h"
#include "crmap/sensors/camera.h"
#include "crmap/sensors/lidar.h"
#include "crmap/sensors/scene.h"

namespace crmap {
namespace eval {

namespace {

constexpr double kStereoReferenceDepthM = 3.0;  // the depth at which the camera's σ is sigma_voxels
constexpr int kTruthSamples = 5;                // per axis, within each voxel
constexpr int kHistogramBins = 40;              // of |e| − 2σ over [−1, 1]

// Exact binary truth per voxel, cached: occupied if any of 5³ points spread evenly through the voxel
// lies inside a solid (crm.md §6: "occupied if any reference surface point falls in it").
class Truth {
public:
    Truth(const sensors::Scene& scene, double s) : scene_(scene), s_(s) {}
    double operator()(const VoxelIndex& v) {
        const std::uint64_t key = (std::uint64_t(std::uint32_t(v.i) & 0x1FFFFF) << 42) |
                                  (std::uint64_t(std::uint32_t(v.j) & 0x1FFFFF) << 21) | (std::uint32_t(v.k) & 0x1FFFFF);
        auto it = cache_.find(key);
        if (it != cache_.end()) return it->second;
        bool occ = false;
        for (int a = 0; a < kTruthSamples && !occ; ++a)
            for (int b = 0; b < kTruthSamples && !occ; ++b)
                for (int c = 0; c < kTruthSamples && !occ; ++c) {
                    auto off = [&](int n) { return ((n + 0.5) / kTruthSamples - 0.5) * s_; };
                    occ = scene_.occupied({v.i * s_ + off(a), v.j * s_ + off(b), v.k * s_ + off(c)});
                }
        return cache_[key] = occ ? 1.0 : 0.0;
    }

private:
    const sensors::Scene& scene_;
    double s_;
    std::unordered_map<std::uint64_t, double> cache_;
};

// World points of the valid pixels of a depth image, for the log-odds maps (the rays CRM integrates).
std::vector<double> depth_points(const std::vector<float>& depth, const sensors::SimulatedDepthCamera& cam, const Pose& T) {
    std::vector<double> pts;
    for (int v = 0; v < cam.height; ++v)
        for (int u = 0; u < cam.width; ++u) {
            const double z = depth[std::size_t(v) * std::size_t(cam.width) + std::size_t(u)];
            if (!(z > 0.0)) continue;
            const Vec3 p = T.apply({(u - cam.cx) / cam.fx * z, (v - cam.cy) / cam.fy * z, z});
            pts.insert(pts.end(), {p.x, p.y, p.z});
        }
    return pts;
}

// The simulated sensors of the scenarios, with noise σ = sigma_m, and the models the maps are told.
struct Sensors {
    sensors::SimulatedLidar lidar_sim;
    sensors::LidarModel lidar;
    sensors::SimulatedDepthCamera cam_sim;
    sensors::StereoModel cam;
    sensors::PinholeIntrinsics K;

    explicit Sensors(double sigma) {
        lidar_sim.rays_azimuth = 360;
        lidar_sim.rays_elevation = 16;
        lidar_sim.elevation_min_rad = -0.6;
        lidar_sim.elevation_max_rad = 0.6;
        lidar_sim.range_sigma_m = sigma;
        lidar_sim.max_range_m = 15.0;
        lidar.sigma_m = sigma;
        lidar.sigma_per_m = 0.0;
        lidar.max_range_m = lidar_sim.max_range_m;
        cam_sim.sigma_disparity_px = sigma * cam_sim.fx * cam_sim.baseline_m / (kStereoReferenceDepthM * kStereoReferenceDepthM);
        cam = cam_sim.stereo_model();
        K = cam_sim.intrinsics();
    }
};

// The three compared maps and the CRM map seen with scaled σ. Log-odds maps start at p = 0.5, as
// OctoMap's do; the CRM prior is an option (README: "The prior matters").
struct ScenarioMaps {
    Map map;
    Integrator integ;
    std::unique_ptr<LogOddsMap> octo, ramp;
    std::unique_ptr<OccupancyView> crm, crm_scaled;
    const OccupancyView* views[kScenarioMaps];

    ScenarioMaps(double s, const CrmSettings& settings)
        : map(settings.map_at(s)),
          integ(map, settings.integrator),
          octo(make_octomap(s, LogOddsModel{}, "OctoMap")),
          ramp(make_octomap_ramp(s, RampModel{}, "log-odds ramp")),
          crm(view_of(map, "CRM")),
          crm_scaled(view_of(map, "CRM, scaled σ", bernoulli_std_scale(map))),
          views{crm.get(), octo.get(), ramp.get()} {}
};

// Feeds every scan of the evaluation path to all maps (timed per map) and records the metrics after
// each in `r`; returns the voxels all three maps updated by the end.
std::vector<VoxelIndex> feed_scans(const ScenarioOptions& opt, const sensors::Scene& scene, Sensors& sn, ScenarioMaps& m,
                                   Truth& truth, ScenarioResult& r) {
    const bool use_lidar = opt.name != "stereo", use_camera = opt.name != "lidar";
    const auto path = sensors::Scene::evaluation_path();
    auto truth_fn = [&](const VoxelIndex& v) { return truth(v); };
    auto timed = [&](int which, auto&& fn) {
        const auto t0 = std::chrono::steady_clock::now();
        fn();
        r.maps[which].seconds += std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    };
    std::vector<VoxelIndex> common;
    std::size_t scans = 0;
    for (int round = 0; round < opt.rounds; ++round)
        for (std::size_t k = 0; k < path.size(); ++k, ++scans) {
            const std::uint64_t seed = opt.seed * 1000003u + 1000u * std::uint64_t(round) + k;
            if (use_lidar) {
                const auto pts = sn.lidar_sim.scan(scene, path[k], seed);
                const PointSpan span(pts.data(), pts.size() / 3);
                timed(0, [&] { sensors::integrate_points(m.integ, span, path[k], sn.lidar); });
                timed(1, [&] { m.octo->insert_points(span, path[k], sn.lidar.max_range_m); });
                timed(2, [&] { m.ramp->insert_points(span, path[k], sn.lidar.max_range_m); });
            }
            if (use_camera)
                for (int view = 0; view < 4; ++view) {
                    const double a = 1.5707963267948966 * view + 0.3 * round;
                    const Pose T = sensors::look_at(path[k], {std::cos(a), std::sin(a), -0.15});
                    const auto depth = sn.cam_sim.render(scene, T, seed * 7 + std::uint64_t(view));
                    const auto pts = depth_points(depth, sn.cam_sim, T);
                    const PointSpan span(pts.data(), pts.size() / 3);
                    timed(0, [&] {
                        sensors::integrate_depth_image(m.integ, {depth.data(), sn.cam_sim.width, sn.cam_sim.height, 0}, sn.K, T,
                                                       sn.cam);
                    });
                    timed(1, [&] { m.octo->insert_points(span, T.t, -1.0); });
                    timed(2, [&] { m.ramp->insert_points(span, T.t, -1.0); });
                }
            common = common_known_voxels({m.views[0], m.views[1], m.views[2]});
            r.series_scans.push_back(scans + 1);
            r.series_voxels_compared.push_back(common.size());
            for (int i = 0; i < kScenarioMaps; ++i) r.maps[i].series.push_back(error_stats(*m.views[i], common, truth_fn));
            r.crm_scaled_series.push_back(error_stats(*m.crm_scaled, common, truth_fn));
        }
    r.scans = scans;
    return common;
}

// The final metrics, confusion and |e| − 2σ histogram of each map over `common`, and the same metrics
// over the observable voxels: free ones, and occupied ones with a free face neighbour (a surface a ray
// can reach). The inside of a solid is seen by no range sensor: CRM keeps its prior there, log-odds
// maps keep whatever noisy returns put there. Chosen by the truth alone, so fair to every map.
void final_metrics(const std::vector<VoxelIndex>& common, const ScenarioMaps& m, Truth& truth, ScenarioResult& r) {
    auto truth_fn = [&](const VoxelIndex& v) { return truth(v); };
    r.voxels_compared = common.size();
    for (int i = 0; i < kScenarioMaps; ++i) {
        ScenarioMapResult& out = r.maps[i];
        out.stats = error_stats(*m.views[i], common, truth_fn);
        out.confusion = confusion(*m.views[i], common, truth_fn);
        // |e| − 2σ: below 0 the map owned up to its error at two standard deviations.
        out.histogram.assign(kHistogramBins, 0);
        for (const VoxelIndex& v : common) {
            const VoxelReport rep = m.views[i]->at(v);
            const double x = std::fabs(truth(v) - rep.mean) - 2.0 * rep.std;
            const int bin = int(std::floor((x + 1.0) / 2.0 * kHistogramBins));
            ++out.histogram[std::size_t(std::clamp(bin, 0, kHistogramBins - 1))];
        }
    }
    // crm.md §5: CRM's σ scaled by 0.5/σ_prior beside the log-odds' Bernoulli std.
    r.crm_scaled_stats = error_stats(*m.crm_scaled, common, truth_fn);
    r.crm_std_scale = bernoulli_std_scale(m.map);
    for (int b = 0; b <= kHistogramBins; ++b) r.histogram_edges.push_back(-1.0 + 2.0 * b / kHistogramBins);

    std::vector<VoxelIndex> observable;
    for (const VoxelIndex& v : common) {
        bool seen = truth(v) < 0.5;
        const int d[6][3] = {{1, 0, 0}, {-1, 0, 0}, {0, 1, 0}, {0, -1, 0}, {0, 0, 1}, {0, 0, -1}};
        for (int n = 0; n < 6 && !seen; ++n) seen = truth({v.i + d[n][0], v.j + d[n][1], v.k + d[n][2]}) < 0.5;
        if (seen) observable.push_back(v);
    }
    r.observable_voxels = observable.size();
    for (int i = 0; i < kScenarioMaps; ++i) r.maps[i].observable = error_stats(*m.views[i], observable, truth_fn);
    r.crm_scaled_observable = error_stats(*m.crm_scaled, observable, truth_fn);
}

// The top-down slice through slice_z_m: |e| and σ of each map per voxel (NaN where the map never
// updated the voxel), rows from low y to high y, over the room and its walls.
void slice_layer(const ScenarioOptions& opt, const sensors::Scene& scene, const ScenarioMaps& m, Truth& truth,
                 ScenarioResult& r) {
    const double s = opt.voxel_size_m, w = scene.wall_thickness_m;
    const int i0 = int(std::floor((scene.interior.min.x - w) / s + 0.5)), i1 = int(std::floor((scene.interior.max.x + w) / s + 0.5));
    const int j0 = int(std::floor((scene.interior.min.y - w) / s + 0.5)), j1 = int(std::floor((scene.interior.max.y + w) / s + 0.5));
    const int kz = int(std::floor(opt.slice_z_m / s + 0.5));
    ScenarioSlice& sl = r.slice;
    sl.z_m = kz * s;
    sl.x0_m = i0 * s;
    sl.y0_m = j0 * s;
    sl.voxel_size_m = s;
    sl.width = i1 - i0 + 1;
    sl.height = j1 - j0 + 1;
    const double none = std::numeric_limits<double>::quiet_NaN();
    for (int j = j0; j <= j1; ++j)
        for (int i = i0; i <= i1; ++i) {
            const VoxelIndex v{i, j, kz};
            sl.truth.push_back(truth(v));
            for (int k = 0; k < kScenarioMaps; ++k) {
                const VoxelReport rep = m.views[k]->at(v);
                r.maps[k].slice_abs_error.push_back(rep.known ? std::fabs(truth(v) - rep.mean) : none);
                r.maps[k].slice_std.push_back(rep.known ? rep.std : none);
            }
        }
}

}  // namespace

void ScenarioOptions::validate() const {
    scenario_description(name);
    if (!(std::isfinite(voxel_size_m) && voxel_size_m >= 0.02 && voxel_size_m <= 1.0))
        throw ConfigError("ScenarioOptions.voxel_size_m must be in [0.02, 1] m");
    if (!(std::isfinite(sigma_voxels) && sigma_voxels > 0.0 && sigma_voxels <= 10.0))
        throw ConfigError("ScenarioOptions.sigma_voxels must be in (0, 10]");
    if (rounds < 1 || rounds > 100) throw ConfigError("ScenarioOptions.rounds must be in [1, 100]");
    if (!std::isfinite(slice_z_m)) throw ConfigError("ScenarioOptions.slice_z_m must be finite");
    crm.map_at(voxel_size_m).validate();
}

std::vector<std::string> scenario_names() { return {"default", "lidar", "stereo"}; }

std::string scenario_description(const std::string& name) {
    if (name == "default")
        return "a spinning LiDAR (360 x 16 beams, 15 m) and a stereo camera (160 x 120 px, 4 views per pose, 8 m) in the "
               "furnished room, 8 poses per round";
    if (name == "lidar") return "the default scenario's LiDAR alone";
    if (name == "stereo") return "the default scenario's stereo camera alone";
    throw ConfigError("scenario: unknown name '" + name + "' (known: default, lidar, stereo)");
}

ScenarioResult run_scenario(const ScenarioOptions& opt) {
    opt.validate();
    const double s = opt.voxel_size_m, sigma = opt.sigma_voxels * s;
    const auto scene = sensors::Scene::furnished_room();
    Sensors sn(sigma);
    ScenarioMaps maps(s, opt.crm);
    Truth truth(scene, s);
    ScenarioResult r;
    r.scenario = opt.name;
    r.voxel_size_m = s;
    r.sigma_voxels = opt.sigma_voxels;
    r.sigma_m = sigma;
    r.stereo_sigma_disparity_px = sn.cam_sim.sigma_disparity_px;
    r.rounds = opt.rounds;
    r.seed = opt.seed;
    r.prior_mean_crm = maps.map.options().effective_prior_mean();
    r.frame_evidence_rays = opt.crm.integrator.frame_evidence_rays;
    r.backend = maps.integ.backend();
    const std::vector<VoxelIndex> common = feed_scans(opt, scene, sn, maps, truth, r);
    final_metrics(common, maps, truth, r);
    slice_layer(opt, scene, maps, truth, r);
    return r;
}

SweepResult run_sweep(const SweepOptions& options) {
    if (options.sigmas_voxels.empty()) throw ConfigError("run_sweep: needs at least one σ");
    SweepResult out;
    out.scenario = options.scenario.name;
    for (double sv : options.sigmas_voxels) {
        ScenarioOptions o = options.scenario;
        o.sigma_voxels = sv;
        const ScenarioResult r = run_scenario(o);
        SweepRow row;
        row.sigma_voxels = sv;
        row.voxels_compared = r.voxels_compared;
        for (int i = 0; i < kScenarioMaps; ++i) row.maps[i] = r.maps[i].stats;
        row.ic1_crm_scaled_std = r.crm_scaled_stats.ic1;
        out.rows.push_back(row);
    }
    return out;
}

}  // namespace eval
}  // namespace crmap
