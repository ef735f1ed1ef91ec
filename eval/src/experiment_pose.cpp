// Pose uncertainty (experiments.h): the corrected CARMEN poses are the truth; every scan's pose gets
// independent Gaussian noise of a known covariance; maps from the noisy poses with and without that
// covariance are compared with the scans and with the map from the true poses. Then the cost of the
// pose samples on the first HKU keyframes.
#include <chrono>
#include <cmath>
#include <memory>
#include <random>
#include <sstream>

#include "crmap/eval/experiments.h"
#include "crmap/integrator.h"
#include "crmap/map.h"
#include "crmap/sensors/datasets.h"
#include "crmap/sensors/hku.h"
#include "crmap/sensors/lidar.h"
#include "crmap/sensors/pcd.h"
#include "crmap/sensors/pose_uncertainty.h"
#include "experiment_util.h"
#include "text.h"

namespace crmap {
namespace eval {

namespace {

using nlohmann::json;
using text::f3;
using text::f4;

constexpr double kVoxelM = 0.1, kSigmaXyM = 0.05, kSigmaThetaRad = 0.02;

Pose planar_pose(double x, double y, double theta) {
    Pose T;
    T.t = {x, y, 0.0};
    T.R = {std::cos(theta), -std::sin(theta), 0.0, std::sin(theta), std::cos(theta), 0.0, 0.0, 0.0, 1.0};
    return T;
}

// Every `every`-th scan of a log: the true and the noisy poses, and the points in the laser frame.
struct PoseScans {
    std::vector<Pose> truth, noisy;
    std::vector<std::vector<double>> sensor;
};

PoseScans read_pose_scans(const std::string& path, std::size_t every, const sensors::LidarModel& lidar) {
    const auto all = sensors::read_carmen(path);
    PoseScans s;
    std::mt19937_64 rng(2026);
    std::normal_distribution<double> n01(0.0, 1.0);
    for (std::size_t k = 0; k < all.size(); k += every) {
        const auto& sc = all[k];
        s.truth.push_back(planar_pose(sc.x_m, sc.y_m, sc.theta_rad));
        s.noisy.push_back(planar_pose(sc.x_m + kSigmaXyM * n01(rng), sc.y_m + kSigmaXyM * n01(rng),
                                      sc.theta_rad + kSigmaThetaRad * n01(rng)));
        sensors::CarmenScan local = sc;
        local.x_m = local.y_m = local.theta_rad = 0.0;
        s.sensor.push_back(local.points_world(sensors::CarmenScan::kNoReturnAtM, lidar.max_range_m));
    }
    return s;
}

// One map of a log: which poses, whether the integrator is told their covariance, how samples combine.
struct PoseRun {
    std::string name;
    const std::vector<Pose>* poses;
    bool with_covariance;
    SampleCombination how;
    sensors::PoseSamplingOptions sampling;
};

// Ray consistency of every 5th scan placed at `poses`.
double scan_consistency(const OccupancyView& view, const PoseScans& s, const std::vector<Pose>& poses, double max_range_m) {
    double sum = 0.0;
    std::size_t used = 0;
    for (std::size_t k = 0; k < s.sensor.size(); k += 5, ++used) {
        const Pose& T = poses[k];
        std::vector<double> w(s.sensor[k].size());
        for (std::size_t i = 0; i < w.size(); i += 3) {
            const Vec3 p = T.apply({s.sensor[k][i], s.sensor[k][i + 1], s.sensor[k][i + 2]});
            w[i] = p.x, w[i + 1] = p.y, w[i + 2] = p.z;
        }
        sum += ray_consistency(view, PointSpan(w.data(), w.size() / 3), T.t, max_range_m);
    }
    return sum / double(used);
}

PoseLogResult pose_log(const std::string& path, const char* log, std::size_t every, const CrmSettings& crm) {
    const sensors::LidarModel lidar = sensors::CarmenScan::simulation_lidar_model();
    const PoseScans s = read_pose_scans(path, every, lidar);
    const double cov3[9] = {kSigmaXyM * kSigmaXyM, 0.0, 0.0, 0.0, kSigmaXyM * kSigmaXyM, 0.0, 0.0, 0.0, kSigmaThetaRad * kSigmaThetaRad};
    const auto covariance = sensors::PoseCovariance::planar_xy_theta(cov3);
    sensors::PoseSamplingOptions sampling;
    sampling.max_samples = 64;  // the ε of the formula decides M here
    PoseLogResult r{log, s.truth.size(), every, kVoxelM, kSigmaXyM, kSigmaThetaRad, lidar.max_range_m,
                    sensors::pose_sample_count(covariance.max_rotation_variance(), sampling),
                    sensors::pose_sample_count(covariance.max_rotation_variance(), {}), 0, {}};
    const std::string m_formula = " (M = " + std::to_string(r.samples_per_ray) + ")";
    const std::string m_default = " (M = " + std::to_string(r.samples_per_ray_default_cap) + ", the default cap)";
    const PoseRun runs[] = {{"true poses", &s.truth, false, SampleCombination::Marginal, sampling},
                            {"noisy poses, no covariance", &s.noisy, false, SampleCombination::Marginal, sampling},
                            {"noisy poses + covariance, marginal" + m_formula, &s.noisy, true, SampleCombination::Marginal, sampling},
                            {"noisy poses + covariance, tempered" + m_formula, &s.noisy, true, SampleCombination::Tempered, sampling},
                            {"noisy poses + covariance, marginal" + m_default, &s.noisy, true, SampleCombination::Marginal,
                             sensors::PoseSamplingOptions{}}};
    std::vector<Map> maps;
    for (const PoseRun& run : runs) {
        maps.emplace_back(crm.map_at(kVoxelM));
        IntegratorOptions io = crm.integrator;
        io.pose_samples = run.how;
        Integrator integ(maps.back(), io);
        double seconds = 0.0;
        for (std::size_t k = 0; k < s.sensor.size(); ++k) {
            const PointSpan pts(s.sensor[k].data(), s.sensor[k].size() / 3);
            seconds += (run.with_covariance ? sensors::integrate_scan(integ, pts, (*run.poses)[k], lidar, covariance, run.sampling)
                                            : sensors::integrate_scan(integ, pts, (*run.poses)[k], lidar))
                           .seconds;
        }
        r.maps.push_back({run.name, 0.0, 0.0, {}, seconds});
    }
    // Ray consistency (crm.md §6) of every 5th scan, placed at the true poses and at the noisy poses the
    // robot believed; MAE and Pearson r(|e|, σ) against the true-pose map's mean over the voxels every
    // map updated.
    std::vector<std::unique_ptr<OccupancyView>> views;
    std::vector<const OccupancyView*> all_views;
    for (const Map& m : maps) views.push_back(view_of(m));
    for (const auto& v : views) all_views.push_back(v.get());
    const auto voxels = common_known_voxels(all_views);
    r.voxels_compared = voxels.size();
    for (std::size_t m = 0; m < maps.size(); ++m) {
        r.maps[m].ray_consistency_true_poses = scan_consistency(*views[m], s, s.truth, lidar.max_range_m);
        r.maps[m].ray_consistency_noisy_poses = scan_consistency(*views[m], s, s.noisy, lidar.max_range_m);
        r.maps[m].vs_true_map = error_stats(*views[m], voxels, [&](const VoxelIndex& v) { return views[0]->at(v).mean; });
    }
    return r;
}

// Cost: rays and keyframes per second against M on the first HKU keyframes (3D, a full 6×6 covariance
// with isotropic rotation variance M ε² / 4, so that M samples are drawn).
void pose_cost(const std::string& data, const CrmSettings& crm, PoseExperiment& out) {
    const sensors::PoseSamplingOptions sampling;
    const auto seq = sensors::HkuSequence::open(data + "/lidar3d_hku1");
    const std::size_t frames = std::min<std::size_t>(30, seq.size());
    out.cost_keyframes = frames;
    out.cost_backend = crm.integrator.backend;
    out.hku_keyframe_rate_hz = double(seq.size()) / (seq[seq.size() - 1].time_s - seq[0].time_s);
    std::vector<std::vector<double>> body;
    for (std::size_t i = 0; i < frames; ++i) {
        const auto cloud = sensors::read_pcd(seq[i].scan_path);
        body.emplace_back(cloud.xyz.begin(), cloud.xyz.end());
        for (std::size_t k = 0; k < body.back().size(); k += 3)
            for (int a = 0; a < 3; ++a) body.back()[k + std::size_t(a)] -= sensors::HkuSequence::kLidarInBody[a];
    }
    const sensors::LidarModel avia = sensors::HkuSequence::lidar_model();
    for (int samples : {1, 2, 4, 8, 16, 32}) {
        double cov6[36] = {};
        cov6[0] = cov6[7] = cov6[14] = 0.05 * 0.05;
        cov6[21] = cov6[28] = cov6[35] = samples * sampling.max_mean_error_rad * sampling.max_mean_error_rad / 4.0;
        sensors::PoseSamplingOptions so;
        so.max_samples = 64;
        Map map(crm.map_at(0.2));
        Integrator integ(map, crm.integrator);
        IntegrationStats total;
        const auto start = std::chrono::steady_clock::now();
        for (std::size_t i = 0; i < frames; ++i) {
            Pose T = seq[i].T_world_body;
            T.t = seq[i].origin_world;
            total += sensors::integrate_scan(integ, PointSpan(body[i].data(), body[i].size() / 3), T, avia,
                                             sensors::PoseCovariance::full(cov6), so);
        }
        const double wall = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
        const double kf = double(frames) / wall;
        out.cost.push_back({samples, total.rays, total.measurements, wall, kf, kf / out.hku_keyframe_rate_hz});
    }
}

json log_json(const PoseLogResult& r) {
    json out = {{"log", r.log}, {"scans", r.scans}, {"every_nth_scan", r.every_nth_scan}, {"voxel_size_m", r.voxel_size_m},
                {"sigma_xy_m", r.sigma_xy_m}, {"sigma_theta_rad", r.sigma_theta_rad}, {"samples_per_ray", r.samples_per_ray},
                {"samples_per_ray_default_cap", r.samples_per_ray_default_cap}, {"max_range_m", r.max_range_m},
                {"voxels_compared", r.voxels_compared}};
    for (const PoseMapResult& m : r.maps)
        out["maps"].push_back({{"name", m.name}, {"ray_consistency_true_poses", m.ray_consistency_true_poses},
                               {"ray_consistency_noisy_poses", m.ray_consistency_noisy_poses},
                               {"vs_true_map", experiment::stats_json(m.vs_true_map)}, {"integration_s", m.integration_s}});
    return out;
}

void log_markdown(const PoseLogResult& r, std::ostringstream& md) {
    md << "**" << r.log << "**: " << r.scans << " scans"
       << (r.every_nth_scan > 1 ? " (every " + std::to_string(r.every_nth_scan) + "th)" : "") << ", " << r.voxel_size_m
       << " m voxels; pose noise σ_xy = " << r.sigma_xy_m << " m, σ_θ = " << r.sigma_theta_rad << " rad per scan; M = "
       << r.samples_per_ray << " samples per ray; MAE and Pearson over the " << r.voxels_compared
       << " voxels every map updated.\n\n"
       << "| map | ray consistency, scans at true poses | at the noisy poses | MAE vs true-pose map | "
          "Pearson r(abs e, σ) | integration (s) |\n|---|---|---|---|---|---|\n";
    for (const PoseMapResult& m : r.maps)
        md << "| " << m.name << " | " << f4(m.ray_consistency_true_poses) << " | " << f4(m.ray_consistency_noisy_poses) << " | "
           << f4(m.vs_true_map.mae) << " | " << f3(m.vs_true_map.pearson_abs_error_std) << " | " << f3(m.integration_s) << " |\n";
    md << "\n";
}

}  // namespace

PoseExperiment run_pose_experiment(const ExperimentOptions& options) {
    const std::string& data = experiment::data_dir(options, "pose");
    PoseExperiment out;
    out.intel = pose_log(data + "/laser2d_carmen/intel-corrected.log.gz", "Intel", 1, options.crm);
    out.fr079 = pose_log(data + "/laser2d_carmen/freiburg-079-corrected.log.gz", "fr079", 4, options.crm);
    pose_cost(data, options.crm, out);
    return out;
}

json to_json(const PoseExperiment& r) {
    json out;
    out["intel"] = log_json(r.intel);
    out["fr079"] = log_json(r.fr079);
    for (const PoseCostRow& c : r.cost)
        out["cost"].push_back({{"samples", c.samples}, {"rays", c.rays}, {"measurements", c.measurements},
                               {"wall_s", c.wall_s}, {"keyframes_per_s", c.keyframes_per_s},
                               {"real_time_factor", c.real_time_factor}});
    out["hku_keyframe_rate_hz"] = r.hku_keyframe_rate_hz;
    return out;
}

std::string markdown(const PoseExperiment& r) {
    std::ostringstream md;
    log_markdown(r.intel, md);
    log_markdown(r.fr079, md);
    md << "Cost on the first " << r.cost_keyframes << " HKU keyframes (0.2 m voxels, backend " << to_string(r.cost_backend)
       << "; the sequence runs at " << f3(r.hku_keyframe_rate_hz) << " keyframes/s):\n\n"
       << "| M | rays/s | measurements/s | keyframes/s | real-time factor |\n|---|---|---|---|---|\n";
    for (const PoseCostRow& c : r.cost)
        md << "| " << c.samples << " | " << std::lround(double(c.rays) / c.wall_s) << " | "
           << std::lround(double(c.measurements) / c.wall_s) << " | " << f3(c.keyframes_per_s) << " | "
           << f3(c.real_time_factor) << " |\n";
    return md.str();
}

}  // namespace eval
}  // namespace crmap
