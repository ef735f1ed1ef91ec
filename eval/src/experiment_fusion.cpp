// Fusion on the analytic room: a precise short-range LiDAR and a far-reaching stereo camera, alone and
// fused (experiments.h); and the experiment names.
#include <cmath>
#include <sstream>

#include "crmap/eval/experiments.h"
#include "crmap/integrator.h"
#include "crmap/map.h"
#include "crmap/sensors/camera.h"
#include "crmap/sensors/lidar.h"
#include "crmap/sensors/scene.h"
#include "experiment_util.h"
#include "text.h"

namespace crmap {
namespace eval {

namespace {

using nlohmann::json;
using text::f3;
using text::f4;

// The two sensors and the path they are carried along.
struct FusionSensors {
    sensors::SimulatedLidar lidar_sim;
    sensors::LidarModel lidar;
    sensors::SimulatedDepthCamera cam_sim;
    sensors::StereoModel cam;
    sensors::PinholeIntrinsics K;
    std::vector<Vec3> path = {{-3.0, -2.0, 1.2}, {-1.0, -2.5, 1.2}, {1.0, -2.0, 1.2}, {3.0, -2.5, 1.2},
                              {3.5, 0.0, 1.2},   {2.5, 2.5, 1.2},   {0.0, 2.5, 1.2},  {-3.0, 2.0, 1.2}};

    FusionSensors() {
        lidar_sim.range_sigma_m = 0.02;
        lidar_sim.rays_azimuth = 720;
        lidar_sim.rays_elevation = 32;
        lidar_sim.elevation_min_rad = -0.6;
        lidar_sim.elevation_max_rad = 0.6;
        lidar_sim.max_range_m = 3.0;  // short-range: the far walls are the camera's alone
        lidar.sigma_m = 0.02;
        lidar.max_range_m = 3.0;
        cam_sim.sigma_disparity_px = 0.5;
        cam = cam_sim.stereo_model();
        K = cam_sim.intrinsics();
    }
};

// A 0.1 m map of three rounds along the path, from the LiDAR, the camera (4 views per pose) or both.
Map fusion_map(const sensors::Scene& scene, const FusionSensors& s, const CrmSettings& crm, bool use_lidar, bool use_cam) {
    Map map(crm.map_at(0.1));
    Integrator integ(map, crm.integrator);
    for (int round = 0; round < 3; ++round)
        for (std::size_t k = 0; k < s.path.size(); ++k) {
            const std::uint64_t seed = 1000 * std::uint64_t(round) + k;
            if (use_lidar) {
                const auto pts = s.lidar_sim.scan(scene, s.path[k], seed);
                sensors::integrate_points(integ, PointSpan(pts.data(), pts.size() / 3), s.path[k], s.lidar);
            }
            if (use_cam)
                for (int view = 0; view < 4; ++view) {
                    const double a = 1.5707963 * view + 0.3 * round;
                    const Pose T = sensors::look_at(s.path[k], {std::cos(a), std::sin(a), -0.15});
                    const auto depth = s.cam_sim.render(scene, T, seed * 7 + std::uint64_t(view));
                    sensors::integrate_depth_image(integ, {depth.data(), s.cam_sim.width, s.cam_sim.height, 0}, s.K, T, s.cam);
                }
        }
    return map;
}

// Every map updates voxels behind surfaces with near-identity factors (the ray extent reaches 4σ past
// the return, crm.md §4): they stay at the prior, which says nothing about fusion. These are the voxels
// each map observed, σ below 95 % of the prior's.
std::vector<VoxelIndex> observed_by_all(const std::vector<VoxelIndex>& voxels, const std::vector<const Map*>& maps) {
    std::vector<VoxelIndex> observed;
    for (const VoxelIndex& v : voxels) {
        bool all = true;
        for (const Map* m : maps) {
            const Vec3 c = m->center_of(v);
            float sd;
            m->std(PointSpan(&c.x, 1), &sd);
            all = all && sd < 0.95f * m->prior_std();
        }
        if (all) observed.push_back(v);
    }
    return observed;
}

}  // namespace

std::vector<std::string> experiment_names() { return {"stereo", "tum", "fusion", "veiling", "pose"}; }

FusionExperiment run_fusion_experiment(const ExperimentOptions& options) {
    const auto scene = sensors::Scene::box_room_with_pillar();
    const FusionSensors sensors;
    const Map lidar_map = fusion_map(scene, sensors, options.crm, true, false),
              cam_map = fusion_map(scene, sensors, options.crm, false, true),
              fused = fusion_map(scene, sensors, options.crm, true, true);
    const auto lv = view_of(lidar_map, "LiDAR"), cv = view_of(cam_map, "camera"), fv = view_of(fused, "fused");
    const auto voxels = common_known_voxels({lv.get(), cv.get(), fv.get()});
    auto truth = [&](const VoxelIndex& v) { return scene.occupied(fused.center_of(v)) ? 1.0 : 0.0; };
    // Compare over the voxels each map observed as well as over all updated ones.
    const std::vector<VoxelIndex> observed = observed_by_all(voxels, {&lidar_map, &cam_map, &fused});
    FusionExperiment r;
    r.lidar = error_stats(*lv, observed, truth);
    r.camera = error_stats(*cv, observed, truth);
    r.fused = error_stats(*fv, observed, truth);
    r.lidar_all_updated = error_stats(*lv, voxels, truth);
    r.camera_all_updated = error_stats(*cv, voxels, truth);
    r.fused_all_updated = error_stats(*fv, voxels, truth);
    r.voxels_updated_by_all = voxels.size();
    // σ in the fused map where only the camera saw against where the LiDAR saw too.
    std::vector<double> cam_only, with_lidar;
    fused.for_each_voxel([&](const VoxelView& v) { (lidar_map.contains(v.index) ? with_lidar : cam_only).push_back(v.std); });
    r.median_std_camera_only = experiment::median_of(cam_only);
    r.median_std_with_lidar = experiment::median_of(with_lidar);
    r.voxels_camera_only = cam_only.size();
    r.voxels_with_lidar = with_lidar.size();
    return r;
}

json to_json(const FusionExperiment& r) {
    using experiment::stats_json;
    return {{"lidar", stats_json(r.lidar)}, {"camera", stats_json(r.camera)}, {"fused", stats_json(r.fused)},
            {"lidar_all_updated", stats_json(r.lidar_all_updated)}, {"camera_all_updated", stats_json(r.camera_all_updated)},
            {"fused_all_updated", stats_json(r.fused_all_updated)},
            {"median_std_camera_only", r.median_std_camera_only}, {"median_std_with_lidar", r.median_std_with_lidar},
            {"voxels_camera_only", r.voxels_camera_only}, {"voxels_with_lidar", r.voxels_with_lidar}};
}

std::string markdown(const FusionExperiment& r) {
    std::ostringstream md;
    md << "| map | voxels observed by all three | MAE | Pearson r(abs e, σ) | Ic(γ=1)/voxel | MAE over all "
       << r.voxels_updated_by_all << " updated by all three |\n|---|---|---|---|---|---|\n";
    const std::pair<const char*, const ErrorStats*> rows[] = {
        {"LiDAR (σ = 2 cm, 3 m)", &r.lidar}, {"stereo camera (σ_d = 0.5 px, 8 m)", &r.camera}, {"fused", &r.fused}};
    const ErrorStats* all_rows[] = {&r.lidar_all_updated, &r.camera_all_updated, &r.fused_all_updated};
    for (int k = 0; k < 3; ++k)
        md << "| " << rows[k].first << " | " << rows[k].second->voxels << " | " << f4(rows[k].second->mae) << " | "
           << f3(rows[k].second->pearson_abs_error_std) << " | " << f4(rows[k].second->ic1_per_voxel) << " | "
           << f4(all_rows[k]->mae) << " |\n";
    md << "\nMedian σ of the fused map: " << f4(r.median_std_camera_only) << " where only the camera saw (" << r.voxels_camera_only
       << " voxels), " << f4(r.median_std_with_lidar) << " where the LiDAR saw too (" << r.voxels_with_lidar << ").\n";
    return md.str();
}

}  // namespace eval
}  // namespace crmap
