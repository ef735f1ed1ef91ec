#include "crmap/eval/scenario.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <memory>
#include <nlohmann/json.hpp>
#include <sstream>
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

using nlohmann::json;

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

json confusion_json(const Confusion& c) {
    return {{"counts_truth_free", {c.counts[0][0], c.counts[0][1], c.counts[0][2]}},
            {"counts_truth_occupied", {c.counts[1][0], c.counts[1][1], c.counts[1][2]}},
            {"state_order", {"unknown", "free", "occupied"}},
            {"ic1_by_state", {c.ic1_by_state[0], c.ic1_by_state[1], c.ic1_by_state[2]}},
            {"occupied_recall", c.occupied_recall()},
            {"occupied_precision", c.occupied_precision()},
            {"wrong_call_rate", c.wrong_call_rate()},
            {"unknown_rate", c.unknown_rate()}};
}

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

std::string run_scenario(const ScenarioOptions& opt) {
    opt.validate();
    const double s = opt.voxel_size_m, sigma = opt.sigma_voxels * s;
    const bool use_lidar = opt.name != "stereo", use_camera = opt.name != "lidar";
    const auto scene = sensors::Scene::furnished_room();
    const auto path = sensors::Scene::evaluation_path();

    sensors::SimulatedLidar lidar_sim;
    lidar_sim.rays_azimuth = 360;
    lidar_sim.rays_elevation = 16;
    lidar_sim.elevation_min_rad = -0.6;
    lidar_sim.elevation_max_rad = 0.6;
    lidar_sim.range_sigma_m = sigma;
    lidar_sim.max_range_m = 15.0;
    sensors::LidarModel lidar;
    lidar.sigma_m = sigma;
    lidar.sigma_per_m = 0.0;
    lidar.max_range_m = lidar_sim.max_range_m;
    sensors::SimulatedDepthCamera cam_sim;
    cam_sim.sigma_disparity_px = sigma * cam_sim.fx * cam_sim.baseline_m / (kStereoReferenceDepthM * kStereoReferenceDepthM);
    sensors::StereoModel cam;
    cam.focal_px = cam_sim.fx;
    cam.baseline_m = cam_sim.baseline_m;
    cam.sigma_disparity_px = cam_sim.sigma_disparity_px;
    cam.max_range_m = cam_sim.max_range_m;
    cam.min_range_m = 0.3;
    const sensors::PinholeIntrinsics K{cam_sim.fx, cam_sim.fy, cam_sim.cx, cam_sim.cy};

    // Log-odds maps start at p = 0.5, as OctoMap's do; the CRM prior is an option (README: "The prior matters").
    Map map(opt.crm.map_at(s));
    Integrator integ(map, opt.crm.integrator);
    auto octo = make_octomap(s, LogOddsModel{}, "OctoMap");
    auto ramp = make_octomap_ramp(s, RampModel{}, "log-odds ramp");
    const auto crm = view_of(map, "CRM");
    const auto crm_scaled = view_of(map, "CRM, scaled σ", bernoulli_std_scale(map));
    const OccupancyView* views[3] = {crm.get(), octo.get(), ramp.get()};
    const char* keys[3] = {"crm", "logodds", "logodds_ramp"};
    Truth truth(scene, s);
    auto truth_fn = [&](const VoxelIndex& v) { return truth(v); };

    double seconds[3] = {0.0, 0.0, 0.0};
    auto timed = [&](int which, auto&& fn) {
        const auto t0 = std::chrono::steady_clock::now();
        fn();
        seconds[which] += std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    };
    json series;
    std::vector<VoxelIndex> common;
    std::size_t scans = 0;
    for (int round = 0; round < opt.rounds; ++round)
        for (std::size_t k = 0; k < path.size(); ++k, ++scans) {
            const std::uint64_t seed = opt.seed * 1000003u + 1000u * std::uint64_t(round) + k;
            if (use_lidar) {
                const auto pts = lidar_sim.scan(scene, path[k], seed);
                const PointSpan span(pts.data(), pts.size() / 3);
                timed(0, [&] { sensors::integrate_points(integ, span, path[k], lidar); });
                timed(1, [&] { octo->insert_points(span, path[k], lidar.max_range_m); });
                timed(2, [&] { ramp->insert_points(span, path[k], lidar.max_range_m); });
            }
            if (use_camera)
                for (int view = 0; view < 4; ++view) {
                    const double a = 1.5707963267948966 * view + 0.3 * round;
                    const Pose T = sensors::look_at(path[k], {std::cos(a), std::sin(a), -0.15});
                    const auto depth = cam_sim.render(scene, T, seed * 7 + std::uint64_t(view));
                    const auto pts = depth_points(depth, cam_sim, T);
                    const PointSpan span(pts.data(), pts.size() / 3);
                    timed(0, [&] {
                        sensors::integrate_depth_image(integ, {depth.data(), cam_sim.width, cam_sim.height, 0}, K, T, cam);
                    });
                    timed(1, [&] { octo->insert_points(span, T.t, -1.0); });
                    timed(2, [&] { ramp->insert_points(span, T.t, -1.0); });
                }
            common = common_known_voxels({views[0], views[1], views[2]});
            series["scans"].push_back(scans + 1);
            series["voxels_compared"].push_back(common.size());
            for (int m = 0; m < 3; ++m) {
                const ErrorStats e = error_stats(*views[m], common, truth_fn);
                json& out = series[keys[m]];
                out["mae"].push_back(e.mae);
                out["pearson"].push_back(e.pearson_abs_error_std);
                out["ic1"].push_back(e.ic1);
                out["ic2"].push_back(e.ic2);
                out["ic1_per_voxel"].push_back(e.ic1_per_voxel);
            }
            series["crm"]["ic1_scaled_std"].push_back(error_stats(*crm_scaled, common, truth_fn).ic1);
        }

    json result = {{"scenario", opt.name},
                   {"description", scenario_description(opt.name)},
                   {"voxel_size_m", s},
                   {"sigma_voxels", opt.sigma_voxels},
                   {"sigma_m", sigma},
                   {"stereo_sigma_disparity_px", cam_sim.sigma_disparity_px},
                   {"rounds", opt.rounds},
                   {"scans", scans},
                   {"seed", opt.seed},
                   {"prior_mean_crm", map.options().effective_prior_mean()},
                   {"frame_evidence_rays", opt.crm.integrator.frame_evidence_rays},
                   {"backend", to_string(integ.backend())},
                   {"voxels_compared", common.size()},
                   {"truth", "occupied if any of 5^3 points spread through the voxel lies inside a solid"},
                   {"logodds", "OctoMap 1.9.7, default sensor model (hit 0.7, miss 0.4, clamping 0.1192 / 0.971)"},
                   {"logodds_ramp", "OctoMap tree, ramp inverse sensor model: +-0.15 log-odds, ramp and top 0.05 m, no clamping"},
                   {"series", series}};
    for (int m = 0; m < 3; ++m) {
        const ErrorStats e = error_stats(*views[m], common, truth_fn);
        const std::string k = keys[m];
        result["mae_" + k] = e.mae;
        result["pearson_" + k] = e.pearson_abs_error_std;
        result["ic1_" + k] = e.ic1;
        result["ic2_" + k] = e.ic2;
        result["ic1_per_voxel_" + k] = e.ic1_per_voxel;
        result["ic2_per_voxel_" + k] = e.ic2_per_voxel;
        result["seconds_" + k] = seconds[m];
        result["confusion"][k] = confusion_json(confusion(*views[m], common, truth_fn));
        if (m == 0) {
            // crm.md §5: CRM's σ scaled by 0.5/σ_prior beside the log-odds' Bernoulli std.
            const ErrorStats es = error_stats(*crm_scaled, common, truth_fn);
            result["ic1_crm_scaled_std"] = es.ic1;
            result["ic2_crm_scaled_std"] = es.ic2;
            result["crm_std_scale"] = bernoulli_std_scale(map);
        }
        // |e| − 2σ: below 0 the map owned up to its error at two standard deviations.
        std::vector<std::size_t> counts(kHistogramBins, 0);
        for (const VoxelIndex& v : common) {
            const VoxelReport r = views[m]->at(v);
            const double x = std::fabs(truth(v) - r.mean) - 2.0 * r.std;
            const int bin = int(std::floor((x + 1.0) / 2.0 * kHistogramBins));
            ++counts[std::size_t(std::clamp(bin, 0, kHistogramBins - 1))];
        }
        result["histogram"][k] = counts;
    }
    // The same over the observable voxels only: free ones, and occupied ones with a free face
    // neighbour (a surface a ray can reach). The inside of a solid is seen by no range sensor: CRM
    // keeps its prior there, log-odds maps keep whatever noisy returns put there. Chosen by the truth
    // alone, so fair to every map.
    std::vector<VoxelIndex> observable;
    for (const VoxelIndex& v : common) {
        bool seen = truth(v) < 0.5;
        const int d[6][3] = {{1, 0, 0}, {-1, 0, 0}, {0, 1, 0}, {0, -1, 0}, {0, 0, 1}, {0, 0, -1}};
        for (int n = 0; n < 6 && !seen; ++n) seen = truth({v.i + d[n][0], v.j + d[n][1], v.k + d[n][2]}) < 0.5;
        if (seen) observable.push_back(v);
    }
    result["observable"]["voxels"] = observable.size();
    for (int m = 0; m < 3; ++m) {
        const ErrorStats e = error_stats(*views[m], observable, truth_fn);
        const std::string k = keys[m];
        result["observable"]["mae_" + k] = e.mae;
        result["observable"]["pearson_" + k] = e.pearson_abs_error_std;
        result["observable"]["ic1_" + k] = e.ic1;
        result["observable"]["ic2_" + k] = e.ic2;
    }
    result["observable"]["ic1_crm_scaled_std"] = error_stats(*crm_scaled, observable, truth_fn).ic1;
    json edges;
    for (int b = 0; b <= kHistogramBins; ++b) edges.push_back(-1.0 + 2.0 * b / kHistogramBins);
    result["histogram"]["edges"] = edges;
    result["histogram"]["quantity"] = "abs(e) - 2 sigma";

    // The top-down slice through slice_z_m: |e| and σ of each map per voxel (null where the map never
    // updated the voxel), rows from low y to high y.
    const double w = scene.wall_thickness_m;
    const int i0 = int(std::floor((scene.interior.min.x - w) / s + 0.5)), i1 = int(std::floor((scene.interior.max.x + w) / s + 0.5));
    const int j0 = int(std::floor((scene.interior.min.y - w) / s + 0.5)), j1 = int(std::floor((scene.interior.max.y + w) / s + 0.5));
    const int kz = int(std::floor(opt.slice_z_m / s + 0.5));
    json slice = {{"z_m", kz * s}, {"x0_m", i0 * s}, {"y0_m", j0 * s}, {"voxel_size_m", s}, {"width", i1 - i0 + 1},
                  {"height", j1 - j0 + 1}};
    for (int m = 0; m < 3; ++m) {
        json err = json::array(), sd = json::array(), tr = json::array();
        for (int j = j0; j <= j1; ++j)
            for (int i = i0; i <= i1; ++i) {
                const VoxelIndex v{i, j, kz};
                const VoxelReport r = views[m]->at(v);
                if (m == 0) tr.push_back(truth(v));
                if (!r.known) {
                    err.push_back(nullptr);
                    sd.push_back(nullptr);
                    continue;
                }
                err.push_back(std::fabs(truth(v) - r.mean));
                sd.push_back(r.std);
            }
        if (m == 0) slice["truth"] = tr;
        slice[keys[m]] = {{"abs_error", err}, {"std", sd}};
    }
    result["slice"] = slice;
    return result.dump();
}

std::string run_sweep(const ScenarioOptions& base, const std::vector<double>& sigmas) {
    if (sigmas.empty()) throw ConfigError("run_sweep: needs at least one σ");
    json rows = json::array();
    std::ostringstream md;
    md << "| σ (voxels) | MAE CRM | MAE OctoMap | MAE log-odds ramp | Ic(γ=1) CRM, raw σ | Ic(γ=1) CRM, scaled σ | "
          "Ic(γ=1) OctoMap | Ic(γ=1) ramp | Pearson CRM | Pearson OctoMap | Pearson ramp | voxels |\n"
          "|---|---|---|---|---|---|---|---|---|---|---|---|\n";
    for (double sv : sigmas) {
        ScenarioOptions o = base;
        o.sigma_voxels = sv;
        const json r = json::parse(run_scenario(o));
        json row = {{"sigma_voxels", sv}, {"voxels_compared", r["voxels_compared"]}};
        for (const char* k : {"crm", "logodds", "logodds_ramp"})
            for (const char* q : {"mae_", "ic1_", "ic1_per_voxel_", "pearson_"}) row[std::string(q) + k] = r[std::string(q) + k];
        row["ic1_crm_scaled_std"] = r["ic1_crm_scaled_std"];
        rows.push_back(row);
        char line[512];
        std::snprintf(line, sizeof line, "| %.2f | %.4f | %.4f | %.4f | %.0f | %.0f | %.0f | %.0f | %.3f | %.3f | %.3f | %zu |\n", sv,
                      double(row["mae_crm"]), double(row["mae_logodds"]), double(row["mae_logodds_ramp"]),
                      double(row["ic1_crm"]), double(row["ic1_crm_scaled_std"]), double(row["ic1_logodds"]), double(row["ic1_logodds_ramp"]),
                      double(row["pearson_crm"]), double(row["pearson_logodds"]), double(row["pearson_logodds_ramp"]),
                      std::size_t(r["voxels_compared"]));
        md << line;
    }
    return json{{"scenario", base.name}, {"rows", rows}, {"markdown", md.str()}}.dump();
}

}  // namespace eval
}  // namespace crmap
