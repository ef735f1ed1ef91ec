#include "experiments.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <chrono>
#include <functional>
#include <nlohmann/json.hpp>
#include <random>
#include <set>
#include <sstream>
#include <tuple>

#include "common.h"
#include "crmap/errors.h"
#include "crmap/eval/logodds.h"
#include "crmap/eval/metrics.h"
#include "crmap/eval/scenario.h"
#include "crmap/integrator.h"
#include "crmap/map.h"
#include "crmap/sensors/camera.h"
#include "crmap/sensors/datasets.h"
#include "crmap/sensors/filters.h"
#include "crmap/sensors/hku.h"
#include "crmap/sensors/lidar.h"
#include "crmap/sensors/pose_uncertainty.h"
#include "crmap/sensors/scene.h"
#include "crmap/sensors/stereo_match.h"

namespace crmap_cli {

namespace {

using nlohmann::json;
using crmap::PointSpan;
using crmap::Vec3;
using crmap::VoxelIndex;

std::string f3(double v) {
    char b[32];
    std::snprintf(b, sizeof b, "%.3f", v);
    return b;
}

std::string f4(double v) {
    char b[32];
    std::snprintf(b, sizeof b, "%.4f", v);
    return b;
}

json stats_json(const crmap::eval::ErrorStats& s) {
    return {{"voxels", s.voxels}, {"mae", s.mae}, {"pearson_abs_error_std", s.pearson_abs_error_std},
            {"ic1", s.ic1}, {"ic2", s.ic2}, {"ic1_per_voxel", s.ic1_per_voxel}, {"ic2_per_voxel", s.ic2_per_voxel}};
}

double median_of(std::vector<double> v) {
    if (v.empty()) return 0.0;
    std::nth_element(v.begin(), v.begin() + long(v.size() / 2), v.end());
    return v[v.size() / 2];
}

using Key = std::tuple<int, int, int>;
Key key_of(const VoxelIndex& v) { return {v.i, v.j, v.k}; }


// ---------------------------------------------------------------------------------------------------
// Real stereo: Middlebury pairs matched with SGBM; σ_d from the matching errors against ground truth;
// CRM and OctoMap maps from the same rays against the ground-truth surface.

json stereo(const std::string& data, const crmap::eval::CrmSettings& crm, std::ostringstream& md) {
    const double voxel = 0.02;
    const int stride = 2;
    json out;
    md << "| scene | σ_d (px) | outliers ε | voxels compared | MAE CRM | MAE OctoMap | Pearson CRM | Pearson OctoMap | "
          "Ic(γ=1)/voxel CRM | Ic(γ=1)/voxel OctoMap |\n|---|---|---|---|---|---|---|---|---|---|\n";
    std::ostringstream share_md;
    share_md << "\nAgainst the share of true rays each voxel blocks (CRM's m), over the compared voxels those rays reach:\n\n"
                "| scene | voxels | MAE CRM | MAE OctoMap | Pearson CRM | Pearson OctoMap | Ic(γ=1)/voxel CRM | Ic(γ=1)/voxel OctoMap |\n"
                "|---|---|---|---|---|---|---|---|\n";
    for (const char* name : {"Adirondack", "Motorcycle", "Piano"}) {
        const auto scene = crmap::sensors::MiddleburyScene::open(data + "/stereo_middlebury/" + name);
        const auto& c = scene.calib;
        const auto matched = crmap::sensors::match_stereo_sgbm(scene.left_path, scene.right_path, c.ndisp);
        // σ_d: robust spread (1.4826 · MAD) of matched − true disparity over non-occluded pixels;
        // ε: the share of errors beyond 4σ (the spurious term covers them, crm.md §3).
        std::vector<double> err;
        for (std::size_t k = 0; k < matched.pixels.size(); ++k) {
            const double a = matched.pixels[k], g = scene.disparity_gt.pixels[k];
            if (std::isfinite(a) && std::isfinite(g) && scene.mask_nonoccluded.samples[k] == 255) err.push_back(a - g);
        }
        const double med = median_of(err);
        std::vector<double> dev;
        for (double e : err) dev.push_back(std::fabs(e - med));
        const double sigma_d = std::max(0.05, 1.4826 * median_of(dev));
        std::size_t outliers = 0;
        for (double e : err) outliers += std::fabs(e - med) > 4.0 * sigma_d;
        const double eps = std::clamp(double(outliers) / double(std::max<std::size_t>(1, err.size())), 0.005, 0.5);

        double max_depth = 0.0;
        std::set<Key> truth;
        crmap::Map map(crm.map_at(voxel));
        const double fb = c.focal_px * c.baseline_m;
        for (int y = 0; y < scene.disparity_gt.height; ++y)
            for (int x = 0; x < scene.disparity_gt.width; ++x) {
                const double d = double(scene.disparity_gt.at(x, y)) + c.doffs_px;
                if (!std::isfinite(d) || d <= 0.0) continue;
                const double z = fb / d;
                max_depth = std::max(max_depth, z);
                const Vec3 p{(x - c.cx) / c.focal_px * z, (y - c.cy) / c.focal_px * z, z};
                truth.insert(key_of(map.index_of(p)));
            }
        crmap::sensors::StereoModel model;
        model.sigma_disparity_px = sigma_d;
        model.spurious_rate = eps;
        model.max_range_m = 1.2 * max_depth;
        model.min_range_m = 0.5;
        crmap::Integrator integ(map, crm.integrator);
        crmap::sensors::FloatImage strided = matched;
        for (int y = 0; y < strided.height; ++y)
            for (int x = 0; x < strided.width; ++x)
                if (x % stride || y % stride) strided.at(x, y) = std::nanf("");
        const auto st = crmap::sensors::integrate_disparity_image(integ, strided, c, crmap::Pose{}, model);
        // The log-odds map gets the same rays: the matched points of the same pixels.
        auto octo = crmap::eval::make_octomap(voxel);
        std::vector<double> pts;
        for (int y = 0; y < matched.height; y += stride)
            for (int x = 0; x < matched.width; x += stride) {
                const double d = double(matched.at(x, y)) + c.doffs_px;
                if (!std::isfinite(d) || d <= 0.0 || fb / d >= model.max_range_m) continue;
                const double z = fb / d;
                pts.insert(pts.end(), {(x - c.cx) / c.focal_px * z, (y - c.cy) / c.focal_px * z, z});
            }
        octo->insert_points(PointSpan(pts.data(), pts.size() / 3), {0, 0, 0}, model.max_range_m);
        const auto crm_view = crmap::eval::view_of(map);
        const auto voxels = crmap::eval::common_known_voxels({crm_view.get(), octo.get()});
        auto truth_fn = [&](const VoxelIndex& v) { return truth.count(key_of(v)) ? 1.0 : 0.0; };
        const auto a = crmap::eval::error_stats(*crm_view, voxels, truth_fn);
        const auto b = crmap::eval::error_stats(*octo, voxels, truth_fn);
        // Where the unowned error lies: Ic(γ=1) over the truly occupied and the truly free voxels.
        auto ic1_split = [&](const crmap::eval::OccupancyView& view) {
            double occ = 0.0, fre = 0.0;
            std::size_t n_occ = 0;
            for (const VoxelIndex& v : voxels) {
                const auto r = view.at(v);
                const double t = truth_fn(v), e = std::fabs(t - r.mean), u = std::fmax(0.0, e - r.std);
                (t > 0.5 ? occ : fre) += u;
                n_occ += t > 0.5;
            }
            return json{{"ic1_truth_occupied", occ}, {"ic1_truth_free", fre}, {"voxels_truth_occupied", n_occ}};
        };
        // The same against the share of true rays each voxel blocks (CRM's m), from the true disparity of
        // the mapped pixels, over the compared voxels those rays reach.
        std::vector<double> gt_pts;
        for (int y = 0; y < scene.disparity_gt.height; y += stride)
            for (int x = 0; x < scene.disparity_gt.width; x += stride) {
                const double d = double(scene.disparity_gt.at(x, y)) + c.doffs_px;
                if (!std::isfinite(d) || d <= 0.0 || fb / d >= model.max_range_m) continue;
                const double z = fb / d;
                gt_pts.insert(gt_pts.end(), {(x - c.cx) / c.focal_px * z, (y - c.cy) / c.focal_px * z, z});
            }
        const auto share = crmap::eval::blocked_share(PointSpan(gt_pts.data(), gt_pts.size() / 3), {0, 0, 0}, model.max_range_m, voxel);
        auto vs_share = [&](const crmap::eval::OccupancyView& view) {
            std::vector<double> t, m, sd;
            for (const VoxelIndex& v : voxels) {
                const auto it = share.find(key_of(v));
                if (it == share.end()) continue;
                const auto r = view.at(v);
                t.push_back(it->second);
                m.push_back(r.mean);
                sd.push_back(r.std);
            }
            return crmap::eval::error_stats(t, m, sd);
        };
        const auto a_share = vs_share(*crm_view), b_share = vs_share(*octo);
        out[name] = {{"sigma_disparity_px", sigma_d}, {"outlier_rate", eps}, {"matched_pixels", err.size()},
                     {"rays", st.rays}, {"crm", stats_json(a)}, {"octomap", stats_json(b)}, {"voxel_size_m", voxel},
                     {"crm_ic1_split", ic1_split(*crm_view)}, {"octomap_ic1_split", ic1_split(*octo)},
                     {"crm_vs_blocked_share", stats_json(a_share)}, {"octomap_vs_blocked_share", stats_json(b_share)}};
        share_md << "| " << name << " | " << a_share.voxels << " | " << f4(a_share.mae) << " | " << f4(b_share.mae) << " | "
                 << f3(a_share.pearson_abs_error_std) << " | " << f3(b_share.pearson_abs_error_std) << " | "
                 << f4(a_share.ic1_per_voxel) << " | " << f4(b_share.ic1_per_voxel) << " |\n";
        md << "| " << name << " | " << f3(sigma_d) << " | " << f3(eps) << " | " << a.voxels << " | " << f4(a.mae) << " | "
           << f4(b.mae) << " | " << f3(a.pearson_abs_error_std) << " | " << f3(b.pearson_abs_error_std) << " | "
           << f4(a.ic1_per_voxel) << " | " << f4(b.ic1_per_voxel) << " |\n";
    }
    md << share_md.str();
    return out;
}

// ---------------------------------------------------------------------------------------------------
// Real depth camera: 9 TUM frames mapped, ray consistency of the 10th, CRM and OctoMap.

json tum(const std::string& data, const crmap::eval::CrmSettings& crm, std::ostringstream& md) {
    crmap::eval::RealDataOptions real;
    real.data_dir = data;
    real.sets = {"tum"};
    real.crm = crm;
    const json r = crmap::eval::to_json(*crmap::eval::run_real_data(real).tum);
    md << "| frames mapped | held-out rays | ray consistency CRM | ray consistency OctoMap | ray consistency log-odds ramp |\n"
          "|---|---|---|---|---|\n| "
       << r["frames_mapped"] << " | " << r["held_out_rays"] << " | " << f4(r["ray_consistency_crm"]) << " | "
       << f4(r["ray_consistency_logodds"]) << " | " << f4(r["ray_consistency_logodds_ramp"]) << " |\n";
    return r;
}

// ---------------------------------------------------------------------------------------------------
// Fusion on the analytic room: a precise short-range LiDAR and a far-reaching stereo camera.

json fusion(const crmap::eval::CrmSettings& crm, std::ostringstream& md) {
    const auto scene = crmap::sensors::Scene::box_room_with_pillar();
    crmap::sensors::SimulatedLidar lidar_sim;
    lidar_sim.range_sigma_m = 0.02;
    lidar_sim.rays_azimuth = 720;
    lidar_sim.rays_elevation = 32;
    lidar_sim.elevation_min_rad = -0.6;
    lidar_sim.elevation_max_rad = 0.6;
    lidar_sim.max_range_m = 3.0;  // short-range: the far walls are the camera's alone
    crmap::sensors::LidarModel lidar;
    lidar.sigma_m = 0.02;
    lidar.max_range_m = 3.0;
    crmap::sensors::SimulatedDepthCamera cam_sim;
    cam_sim.sigma_disparity_px = 0.5;
    crmap::sensors::StereoModel cam;
    cam.focal_px = cam_sim.fx;
    cam.baseline_m = cam_sim.baseline_m;
    cam.sigma_disparity_px = cam_sim.sigma_disparity_px;
    cam.max_range_m = cam_sim.max_range_m;
    cam.min_range_m = 0.3;
    const crmap::sensors::PinholeIntrinsics K{cam_sim.fx, cam_sim.fy, cam_sim.cx, cam_sim.cy};
    const std::vector<Vec3> path = {{-3.0, -2.0, 1.2}, {-1.0, -2.5, 1.2}, {1.0, -2.0, 1.2}, {3.0, -2.5, 1.2},
                                    {3.5, 0.0, 1.2},   {2.5, 2.5, 1.2},   {0.0, 2.5, 1.2},  {-3.0, 2.0, 1.2}};
    auto make = [&](bool use_lidar, bool use_cam) {
        crmap::Map map(crm.map_at(0.1));
        crmap::Integrator integ(map, crm.integrator);
        for (int round = 0; round < 3; ++round)
            for (std::size_t k = 0; k < path.size(); ++k) {
                const std::uint64_t seed = 1000 * std::uint64_t(round) + k;
                if (use_lidar) {
                    const auto pts = lidar_sim.scan(scene, path[k], seed);
                    crmap::sensors::integrate_points(integ, PointSpan(pts.data(), pts.size() / 3), path[k], lidar);
                }
                if (use_cam)
                    for (int view = 0; view < 4; ++view) {
                        const double a = 1.5707963 * view + 0.3 * round;
                        const crmap::Pose T = crmap::sensors::look_at(path[k], {std::cos(a), std::sin(a), -0.15});
                        const auto depth = cam_sim.render(scene, T, seed * 7 + std::uint64_t(view));
                        crmap::sensors::integrate_depth_image(integ, {depth.data(), cam_sim.width, cam_sim.height, 0}, K, T, cam);
                    }
            }
        return map;
    };
    const crmap::Map lidar_map = make(true, false), cam_map = make(false, true), fused = make(true, true);
    const auto lv = crmap::eval::view_of(lidar_map, "LiDAR"), cv = crmap::eval::view_of(cam_map, "camera"),
               fv = crmap::eval::view_of(fused, "fused");
    const auto voxels = crmap::eval::common_known_voxels({lv.get(), cv.get(), fv.get()});
    auto truth = [&](const VoxelIndex& v) { return scene.occupied(fused.center_of(v)) ? 1.0 : 0.0; };
    // Every map updates voxels behind surfaces with near-identity factors (the ray extent reaches 4σ
    // past the return, crm.md §4): they stay at the prior, which says nothing about fusion. Compare
    // over the voxels each map observed, σ below 95 % of the prior's, as well as over all updated ones.
    std::vector<VoxelIndex> observed;
    for (const VoxelIndex& v : voxels) {
        bool all = true;
        for (const crmap::Map* m : {&lidar_map, &cam_map, &fused}) {
            const Vec3 c = m->center_of(v);
            float sd;
            m->std(PointSpan(&c.x, 1), &sd);
            all = all && sd < 0.95f * m->prior_std();
        }
        if (all) observed.push_back(v);
    }
    const auto a = crmap::eval::error_stats(*lv, observed, truth), b = crmap::eval::error_stats(*cv, observed, truth),
               c = crmap::eval::error_stats(*fv, observed, truth);
    const auto a_all = crmap::eval::error_stats(*lv, voxels, truth), b_all = crmap::eval::error_stats(*cv, voxels, truth),
               c_all = crmap::eval::error_stats(*fv, voxels, truth);
    // σ in the fused map where only the camera saw against where the LiDAR saw too.
    std::vector<double> cam_only, with_lidar;
    fused.for_each_voxel([&](const crmap::VoxelView& v) {
        (lidar_map.contains(v.index) ? with_lidar : cam_only).push_back(v.std);
    });
    const double std_cam_only = median_of(cam_only), std_with_lidar = median_of(with_lidar);
    md << "| map | voxels observed by all three | MAE | Pearson r(abs e, σ) | Ic(γ=1)/voxel | MAE over all "
       << voxels.size() << " updated by all three |\n|---|---|---|---|---|---|\n";
    const std::pair<const char*, const crmap::eval::ErrorStats*> rows[] = {
        {"LiDAR (σ = 2 cm, 3 m)", &a}, {"stereo camera (σ_d = 0.5 px, 8 m)", &b}, {"fused", &c}};
    const crmap::eval::ErrorStats* all_rows[] = {&a_all, &b_all, &c_all};
    for (int k = 0; k < 3; ++k)
        md << "| " << rows[k].first << " | " << rows[k].second->voxels << " | " << f4(rows[k].second->mae) << " | "
           << f3(rows[k].second->pearson_abs_error_std) << " | " << f4(rows[k].second->ic1_per_voxel) << " | "
           << f4(all_rows[k]->mae) << " |\n";
    md << "\nMedian σ of the fused map: " << f4(std_cam_only) << " where only the camera saw (" << cam_only.size()
       << " voxels), " << f4(std_with_lidar) << " where the LiDAR saw too (" << with_lidar.size() << ").\n";
    return {{"lidar", stats_json(a)}, {"camera", stats_json(b)}, {"fused", stats_json(c)},
            {"lidar_all_updated", stats_json(a_all)}, {"camera_all_updated", stats_json(b_all)},
            {"fused_all_updated", stats_json(c_all)},
            {"median_std_camera_only", std_cam_only}, {"median_std_with_lidar", std_with_lidar},
            {"voxels_camera_only", cam_only.size()}, {"voxels_with_lidar", with_lidar.size()}};
}

// ---------------------------------------------------------------------------------------------------
// Veiling filter on real LiDAR data: held-out keyframes' ray consistency with and without it.

json veiling(const std::string& data, const crmap::eval::CrmSettings& crm, std::ostringstream& md) {
    const auto seq = crmap::sensors::HkuSequence::open(data + "/lidar3d_hku1");
    const std::size_t mapped = 60, held = 10;
    crmap::sensors::LidarModel lidar;
    std::size_t points = 0, removed = 0;
    auto build = [&](bool filter) {
        crmap::Map map(crm.map_at(0.1));
        crmap::Integrator integ(map, crm.integrator);
        for (std::size_t i = 0; i < mapped; ++i) {
            const auto cloud = crmap::sensors::read_pcd(seq[i].scan_path);
            std::vector<double> body(cloud.xyz.begin(), cloud.xyz.end());
            // Sensor frame = body frame shifted by the extrinsic (R = I).
            for (std::size_t k = 0; k < body.size(); k += 3)
                for (int a = 0; a < 3; ++a) body[k + std::size_t(a)] -= crmap::sensors::HkuSequence::kLidarInBody[a];
            if (filter) {
                std::size_t r = 0;
                body = crmap::sensors::remove_veiling_points(PointSpan(body.data(), body.size() / 3), {}, &r);
                removed += r;
                points += cloud.size();
            }
            crmap::Pose T = seq[i].T_world_body;
            T.t = seq[i].origin_world;
            crmap::sensors::integrate_scan(integ, PointSpan(body.data(), body.size() / 3), T, lidar);
        }
        return map;
    };
    const crmap::Map plain = build(false), filtered = build(true);
    const auto pv = crmap::eval::view_of(plain), fv = crmap::eval::view_of(filtered);
    // Held-out keyframes: the share of their rays that pass through a voxel either map calls occupied
    // (phantom obstacles), and ray consistency (crm.md §6).
    double rc_plain = 0, rc_filtered = 0, x_plain = 0, x_filtered = 0;
    std::size_t frames = 0;
    for (std::size_t i = mapped; i < mapped + held && i < seq.size(); ++i, ++frames) {
        const auto pts = seq.points_world(i);
        const PointSpan span(pts.xyz.data(), pts.size());
        rc_plain += crmap::eval::ray_consistency(*pv, span, seq[i].origin_world, lidar.max_range_m);
        rc_filtered += crmap::eval::ray_consistency(*fv, span, seq[i].origin_world, lidar.max_range_m);
        x_plain += crmap::eval::ray_contradiction(*pv, span, seq[i].origin_world, lidar.max_range_m);
        x_filtered += crmap::eval::ray_contradiction(*fv, span, seq[i].origin_world, lidar.max_range_m);
    }
    for (double* v : {&rc_plain, &rc_filtered, &x_plain, &x_filtered}) *v /= double(frames);
    md << "| keyframes mapped | points removed by the filter | held-out keyframes | held-out rays through an occupied voxel, "
          "without / with filter | ray consistency, without / with |\n|---|---|---|---|---|\n| "
       << mapped << " | " << removed << " of " << points << " (" << f3(100.0 * double(removed) / double(points)) << " %) | "
       << frames << " | " << f4(x_plain) << " / " << f4(x_filtered) << " | " << f4(rc_plain) << " / " << f4(rc_filtered) << " |\n";
    return {{"keyframes_mapped", mapped}, {"points", points}, {"removed", removed}, {"held_out_keyframes", frames},
            {"ray_consistency_without", rc_plain}, {"ray_consistency_with", rc_filtered},
            {"contradicted_rays_without", x_plain}, {"contradicted_rays_with", x_filtered}};
}

// ---------------------------------------------------------------------------------------------------
// Pose uncertainty on the Intel log: the corrected poses are the truth; every scan's pose
// gets independent Gaussian noise of a known covariance; maps from the noisy poses with and without
// that covariance are compared with the scans and with the map from the true poses.

crmap::Pose planar_pose(double x, double y, double theta) {
    crmap::Pose T;
    T.t = {x, y, 0.0};
    T.R = {std::cos(theta), -std::sin(theta), 0.0, std::sin(theta), std::cos(theta), 0.0, 0.0, 0.0, 1.0};
    return T;
}

json pose_log(const std::string& path, const char* log, std::size_t every, const crmap::eval::CrmSettings& crm, std::ostringstream& md) {
    const double voxel = 0.1, sigma_xy = 0.05, sigma_theta = 0.02, no_return_at = crmap::sensors::CarmenScan::kNoReturnAtM;
    const auto all = crmap::sensors::read_carmen(path);
    std::vector<crmap::sensors::CarmenScan> scans;
    for (std::size_t k = 0; k < all.size(); k += every) scans.push_back(all[k]);
    const crmap::sensors::LidarModel lidar = crmap::sensors::CarmenScan::simulation_lidar_model();
    std::mt19937_64 rng(2026);
    std::normal_distribution<double> n01(0.0, 1.0);
    std::vector<crmap::Pose> truth, noisy;
    std::vector<std::vector<double>> sensor;  // per scan, points in the laser frame
    for (const auto& sc : scans) {
        truth.push_back(planar_pose(sc.x_m, sc.y_m, sc.theta_rad));
        noisy.push_back(planar_pose(sc.x_m + sigma_xy * n01(rng), sc.y_m + sigma_xy * n01(rng),
                                    sc.theta_rad + sigma_theta * n01(rng)));
        crmap::sensors::CarmenScan local = sc;
        local.x_m = local.y_m = local.theta_rad = 0.0;
        sensor.push_back(local.points_world(no_return_at, lidar.max_range_m));
    }
    const double cov3[9] = {sigma_xy * sigma_xy, 0.0, 0.0, 0.0, sigma_xy * sigma_xy, 0.0, 0.0, 0.0, sigma_theta * sigma_theta};
    const auto covariance = crmap::sensors::PoseCovariance::planar_xy_theta(cov3);
    crmap::sensors::PoseSamplingOptions sampling;
    sampling.max_samples = 64;  // the ε of the formula decides M here
    const int M = crmap::sensors::pose_sample_count(covariance.max_rotation_variance(), sampling);
    const int M_default = crmap::sensors::pose_sample_count(covariance.max_rotation_variance(), {});

    struct Run {
        std::string name;
        const std::vector<crmap::Pose>* poses;
        bool with_covariance;
        crmap::SampleCombination how;
        crmap::sensors::PoseSamplingOptions sampling;
    };
    const std::string m_formula = " (M = " + std::to_string(M) + ")";
    const std::string m_default = " (M = " + std::to_string(M_default) + ", the default cap)";
    const Run runs[] = {{"true poses", &truth, false, crmap::SampleCombination::Marginal, sampling},
                        {"noisy poses, no covariance", &noisy, false, crmap::SampleCombination::Marginal, sampling},
                        {"noisy poses + covariance, marginal" + m_formula, &noisy, true, crmap::SampleCombination::Marginal, sampling},
                        {"noisy poses + covariance, tempered" + m_formula, &noisy, true, crmap::SampleCombination::Tempered, sampling},
                        {"noisy poses + covariance, marginal" + m_default, &noisy, true, crmap::SampleCombination::Marginal,
                         crmap::sensors::PoseSamplingOptions{}}};
    std::vector<crmap::Map> maps;
    std::vector<double> seconds;
    for (const Run& r : runs) {
        maps.emplace_back(crm.map_at(voxel));
        crmap::IntegratorOptions io = crm.integrator;
        io.pose_samples = r.how;
        crmap::Integrator integ(maps.back(), io);
        double s = 0.0;
        for (std::size_t k = 0; k < scans.size(); ++k) {
            const PointSpan pts(sensor[k].data(), sensor[k].size() / 3);
            s += (r.with_covariance ? crmap::sensors::integrate_scan(integ, pts, (*r.poses)[k], lidar, covariance, r.sampling)
                                    : crmap::sensors::integrate_scan(integ, pts, (*r.poses)[k], lidar))
                     .seconds;
        }
        seconds.push_back(s);
    }
    // Ray consistency (crm.md §6) of every 5th scan, placed at the true poses and at the noisy poses the
    // robot believed; MAE and Pearson r(|e|, σ) against the true-pose map's mean over the voxels every
    // map updated.
    std::vector<std::unique_ptr<crmap::eval::OccupancyView>> views;
    for (const crmap::Map& m : maps) views.push_back(crmap::eval::view_of(m));
    std::vector<const crmap::eval::OccupancyView*> all_views;
    for (const auto& v : views) all_views.push_back(v.get());
    const auto voxels = crmap::eval::common_known_voxels(all_views);
    json out = {{"log", log}, {"scans", scans.size()}, {"every_nth_scan", every}, {"voxel_size_m", voxel},
                {"sigma_xy_m", sigma_xy}, {"sigma_theta_rad", sigma_theta}, {"samples_per_ray", M},
                {"samples_per_ray_default_cap", M_default}, {"max_range_m", lidar.max_range_m},
                {"voxels_compared", voxels.size()}};
    md << "**" << log << "**: " << scans.size() << " scans" << (every > 1 ? " (every " + std::to_string(every) + "th)" : "")
       << ", " << voxel << " m voxels; pose noise σ_xy = " << sigma_xy << " m, σ_θ = " << sigma_theta
       << " rad per scan; M = " << M << " samples per ray; MAE and Pearson over the " << voxels.size()
       << " voxels every map updated.\n\n"
       << "| map | ray consistency, scans at true poses | at the noisy poses | MAE vs true-pose map | "
          "Pearson r(abs e, σ) | integration (s) |\n|---|---|---|---|---|---|\n";
    for (std::size_t m = 0; m < maps.size(); ++m) {
        double rc_true = 0.0, rc_noisy = 0.0;
        std::size_t used = 0;
        for (std::size_t k = 0; k < scans.size(); k += 5, ++used) {
            for (const auto* poses : {&truth, &noisy}) {
                const crmap::Pose& T = (*poses)[k];
                std::vector<double> w(sensor[k].size());
                for (std::size_t i = 0; i < w.size(); i += 3) {
                    const Vec3 p = T.apply({sensor[k][i], sensor[k][i + 1], sensor[k][i + 2]});
                    w[i] = p.x, w[i + 1] = p.y, w[i + 2] = p.z;
                }
                (poses == &truth ? rc_true : rc_noisy) +=
                    crmap::eval::ray_consistency(*views[m], PointSpan(w.data(), w.size() / 3), T.t, lidar.max_range_m);
            }
        }
        rc_true /= double(used);
        rc_noisy /= double(used);
        const auto e = crmap::eval::error_stats(*views[m], voxels, [&](const VoxelIndex& v) { return views[0]->at(v).mean; });
        md << "| " << runs[m].name << " | " << f4(rc_true) << " | " << f4(rc_noisy) << " | " << f4(e.mae) << " | "
           << f3(e.pearson_abs_error_std) << " | " << f3(seconds[m]) << " |\n";
        out["maps"].push_back({{"name", runs[m].name}, {"ray_consistency_true_poses", rc_true},
                               {"ray_consistency_noisy_poses", rc_noisy}, {"vs_true_map", stats_json(e)},
                               {"integration_s", seconds[m]}});
    }
    md << "\n";
    return out;
}

json pose(const std::string& data, const crmap::eval::CrmSettings& crm, std::ostringstream& md) {
    json out;
    out["intel"] = pose_log(data + "/laser2d_carmen/intel-corrected.log.gz", "Intel", 1, crm, md);
    out["fr079"] = pose_log(data + "/laser2d_carmen/freiburg-079-corrected.log.gz", "fr079", 4, crm, md);
    const crmap::sensors::PoseSamplingOptions sampling;
    // Cost: rays and keyframes per second against M on the first HKU keyframes (3D, a full 6×6
    // covariance with isotropic rotation variance M ε² / 4, so that M samples are drawn).
    const auto seq = crmap::sensors::HkuSequence::open(data + "/lidar3d_hku1");
    const std::size_t frames = std::min<std::size_t>(30, seq.size());
    const double keyframe_rate = double(seq.size()) / (seq[seq.size() - 1].time_s - seq[0].time_s);
    std::vector<std::vector<double>> body;
    for (std::size_t i = 0; i < frames; ++i) {
        const auto cloud = crmap::sensors::read_pcd(seq[i].scan_path);
        body.emplace_back(cloud.xyz.begin(), cloud.xyz.end());
        for (std::size_t k = 0; k < body.back().size(); k += 3)
            for (int a = 0; a < 3; ++a) body.back()[k + std::size_t(a)] -= crmap::sensors::HkuSequence::kLidarInBody[a];
    }
    md << "Cost on the first " << frames << " HKU keyframes (0.2 m voxels, backend " << crmap::to_string(crm.integrator.backend)
       << "; the sequence runs at " << f3(keyframe_rate) << " keyframes/s):\n\n"
       << "| M | rays/s | measurements/s | keyframes/s | real-time factor |\n|---|---|---|---|---|\n";
    const crmap::sensors::LidarModel avia = crmap::sensors::HkuSequence::lidar_model();
    for (int samples : {1, 2, 4, 8, 16, 32}) {
        double cov6[36] = {};
        cov6[0] = cov6[7] = cov6[14] = 0.05 * 0.05;
        cov6[21] = cov6[28] = cov6[35] = samples * sampling.max_mean_error_rad * sampling.max_mean_error_rad / 4.0;
        crmap::sensors::PoseSamplingOptions so;
        so.max_samples = 64;
        crmap::Map map(crm.map_at(0.2));
        crmap::Integrator integ(map, crm.integrator);
        crmap::IntegrationStats total;
        const auto start = std::chrono::steady_clock::now();
        for (std::size_t i = 0; i < frames; ++i) {
            crmap::Pose T = seq[i].T_world_body;
            T.t = seq[i].origin_world;
            total += crmap::sensors::integrate_scan(integ, PointSpan(body[i].data(), body[i].size() / 3), T, avia,
                                                    crmap::sensors::PoseCovariance::full(cov6), so);
        }
        const double wall = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
        const double kf = double(frames) / wall;
        md << "| " << samples << " | " << std::lround(double(total.rays) / wall) << " | "
           << std::lround(double(total.measurements) / wall) << " | " << f3(kf) << " | " << f3(kf / keyframe_rate) << " |\n";
        out["cost"].push_back({{"samples", samples}, {"rays", total.rays}, {"measurements", total.measurements},
                               {"wall_s", wall}, {"keyframes_per_s", kf}, {"real_time_factor", kf / keyframe_rate}});
    }
    out["hku_keyframe_rate_hz"] = keyframe_rate;
    return out;
}

}  // namespace

int run_experiment(const ExperimentOptions& opt) {
    const std::string data = resolve_data_dir(opt.data_dir);
    const crmap::eval::CrmSettings crm = opt.crm_settings();
    std::ostringstream md;
    json j;
    if (opt.name == "stereo")
        j = stereo(data, crm, md);
    else if (opt.name == "tum")
        j = tum(data, crm, md);
    else if (opt.name == "fusion")
        j = fusion(crm, md);
    else if (opt.name == "veiling")
        j = veiling(data, crm, md);
    else if (opt.name == "pose")
        j = pose(data, crm, md);
    else
        throw crmap::ConfigError("experiment: unknown name '" + opt.name + "' (known: stereo, tum, fusion, veiling, pose)");
    std::printf("%s", md.str().c_str());
    if (!opt.json_path.empty()) write_file_atomic(opt.json_path, j.dump(2) + "\n");
    return 0;
}

}  // namespace crmap_cli
