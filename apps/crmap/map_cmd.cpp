#include "map_cmd.h"

#include <cmath>
#include <cstdio>
#include <fstream>
#include <nlohmann/json.hpp>

#include "common.h"
#include "crmap/errors.h"
#include "crmap/integrator.h"
#include "crmap/map.h"
#include "crmap/sensors/camera.h"
#include "crmap/sensors/datasets.h"
#include "crmap/sensors/filters.h"
#include "crmap/sensors/hku.h"
#include "crmap/sensors/lidar.h"
#include "crmap/sensors/octomap_io.h"
#include "crmap/sensors/stereo_match.h"

namespace crmap_cli {

namespace {

using nlohmann::json;

// Every setting of `crmap map`, with its default; a config file overrides any subset.
json default_config() {
    return {
        {"voxel_size_m", 0.1},
        {"levels", 50},
        {"prior_mean", 0.1},
        {"backend", "cpu"},
        {"max_frames", 0},
        {"lidar", {{"sigma_m", 0.03}, {"sigma_per_m", 0.0}, {"max_range_m", 30.0}, {"spurious_rate", 0.01}}},
        {"veiling_filter", false},
        {"carmen", {{"no_return_at_m", 81.0}, {"max_range_m", 40.0}, {"sigma_m", 0.05}, {"spurious_rate", 0.02}}},
        {"tum", {{"focal_px", 525.0}, {"baseline_m", 0.075}, {"sigma_disparity_px", 0.2}, {"max_range_m", 6.0},
                 {"min_range_m", 0.5}, {"spurious_rate", 0.01}, {"stride", 2}}},
        {"middlebury", {{"sigma_disparity_px", 0.3}, {"spurious_rate", 0.06}, {"min_range_m", 0.5}, {"max_range_m", 4.0},
                        {"stride", 1}, {"disparity", "sgbm"}}},
        {"xyz", {{"origin", {0.0, 0.0, 0.0}}}},
        {"pcd", {{"origin", {0.0, 0.0, 0.0}}}},
    };
}

json load_config(const std::string& path) {
    json cfg = default_config();
    if (path.empty()) return cfg;
    std::ifstream in(path);
    if (!in) throw crmap::IoError(path + ": cannot open the config file");
    json user;
    try {
        user = json::parse(in);
    } catch (const json::parse_error& e) {
        throw crmap::FormatError(path + ": " + e.what());
    }
    if (!user.is_object()) throw crmap::FormatError(path + ": the config must be a JSON object");
    for (auto it = user.begin(); it != user.end(); ++it)
        if (!cfg.contains(it.key())) throw crmap::FormatError(path + ": unknown setting '" + it.key() + "'");
    cfg.merge_patch(user);
    return cfg;
}

template <class T>
T get(const json& j, const char* section, const char* key) {
    try {
        return (section ? j.at(section) : j).at(key).get<T>();
    } catch (const json::exception&) {
        throw crmap::ConfigError(std::string("config: '") + (section ? std::string(section) + "." : "") + key + "' has the wrong type");
    }
}

crmap::sensors::LidarModel lidar_from(const json& c, const char* section = "lidar") {
    crmap::sensors::LidarModel l;
    l.sigma_m = get<double>(c, section, "sigma_m");
    if (c.at(section).contains("sigma_per_m")) l.sigma_per_m = get<double>(c, section, "sigma_per_m");
    l.max_range_m = get<double>(c, section, "max_range_m");
    l.spurious_rate = get<double>(c, section, "spurious_rate");
    l.validate();
    return l;
}

crmap::Vec3 origin_from(const json& c, const char* section) {
    const auto o = get<std::vector<double>>(c, section, "origin");
    if (o.size() != 3) throw crmap::ConfigError(std::string("config: '") + section + ".origin' needs 3 numbers");
    return {o[0], o[1], o[2]};
}

void need_inputs(const MapCommandOptions& opt, std::size_t n, const char* what) {
    if (opt.inputs.size() != n)
        throw crmap::ConfigError("crmap map --format " + opt.format + ": expected " + what + ", got " + std::to_string(opt.inputs.size()) +
                                 " inputs");
}

}  // namespace

int run_map_command(const MapCommandOptions& opt) {
    if (opt.print_config) {
        std::printf("%s\n", default_config().dump(2).c_str());
        return 0;
    }
    const json cfg = load_config(opt.config_path);
    if (opt.out_path.empty()) throw crmap::ConfigError("crmap map: --out is required");
    const auto t0 = Clock::now();
    crmap::MapOptions mo;
    mo.voxel_size_m = get<double>(cfg, nullptr, "voxel_size_m");
    mo.levels = get<int>(cfg, nullptr, "levels");
    mo.prior_mean = get<double>(cfg, nullptr, "prior_mean");
    const int max_frames = get<int>(cfg, nullptr, "max_frames");
    auto limit = [&](std::size_t n) { return max_frames > 0 ? std::min(n, std::size_t(max_frames)) : n; };

    std::unique_ptr<crmap::Map> map;
    crmap::IntegrationStats total;
    std::size_t frames = 0;
    if (opt.format == "bt") {
        need_inputs(opt, 1, "one .bt file");
        crmap::sensors::BtImportOptions bo;
        bo.levels = mo.levels;
        map = std::make_unique<crmap::Map>(crmap::sensors::import_bt(opt.inputs[0], bo));
    } else {
        map = std::make_unique<crmap::Map>(mo);
        crmap::IntegratorOptions io;
        io.backend = crmap::backend_from_string(get<std::string>(cfg, nullptr, "backend"));
        crmap::Integrator integ(*map, io);
        const bool veil = get<bool>(cfg, nullptr, "veiling_filter");
        // A sensor-frame cloud at a pose, optionally cleaned of veiling returns first.
        auto scan = [&](std::vector<double> pts, const crmap::Pose& T, const crmap::sensors::LidarModel& l) {
            if (veil) pts = crmap::sensors::remove_veiling_points(crmap::PointSpan(pts.data(), pts.size() / 3));
            if (pts.empty()) return;
            total += crmap::sensors::integrate_scan(integ, crmap::PointSpan(pts.data(), pts.size() / 3), T, l);
            ++frames;
        };
        auto doubles = [](const std::vector<float>& f) { return std::vector<double>(f.begin(), f.end()); };
        if (opt.format == "hku") {
            need_inputs(opt, 1, "the lidar3d_hku1 folder");
            const auto seq = crmap::sensors::HkuSequence::open(opt.inputs[0]);
            const auto lidar = lidar_from(cfg);
            for (std::size_t i = 0; i < limit(seq.size()); ++i) {
                auto body = doubles(crmap::sensors::read_pcd(seq[i].scan_path).xyz);
                for (std::size_t k = 0; k < body.size(); k += 3)
                    for (int a = 0; a < 3; ++a) body[k + std::size_t(a)] -= crmap::sensors::HkuSequence::kLidarInBody[a];
                crmap::Pose T = seq[i].T_world_body;
                T.t = seq[i].origin_world;
                scan(std::move(body), T, lidar);
            }
        } else if (opt.format == "pcd" || opt.format == "xyz") {
            if (opt.inputs.empty()) throw crmap::ConfigError("crmap map --format " + opt.format + ": expected one or more files");
            crmap::Pose T;
            T.t = origin_from(cfg, opt.format.c_str());
            const auto lidar = lidar_from(cfg);
            for (const std::string& f : opt.inputs) {
                const auto cloud = opt.format == "pcd" ? crmap::sensors::read_pcd(f) : crmap::sensors::read_xyz(f);
                auto pts = doubles(cloud.xyz);
                for (std::size_t k = 0; k < pts.size(); k += 3) {  // the files hold world points seen from the origin
                    pts[k] -= T.t.x;
                    pts[k + 1] -= T.t.y;
                    pts[k + 2] -= T.t.z;
                }
                scan(std::move(pts), T, lidar);
            }
        } else if (opt.format == "graph") {
            need_inputs(opt, 1, "one .graph file");
            const auto nodes = crmap::sensors::read_scan_graph(opt.inputs[0]);
            const auto lidar = lidar_from(cfg);
            for (std::size_t i = 0; i < limit(nodes.size()); ++i) scan(doubles(nodes[i].points_sensor.xyz), nodes[i].T_world_sensor, lidar);
        } else if (opt.format == "carmen") {
            need_inputs(opt, 1, "one CARMEN log");
            const auto scans = crmap::sensors::read_carmen(opt.inputs[0]);
            const auto lidar = lidar_from(cfg, "carmen");
            const double no_return = get<double>(cfg, "carmen", "no_return_at_m");
            for (std::size_t i = 0; i < limit(scans.size()); ++i) {
                const auto pts = scans[i].points_world(no_return, lidar.max_range_m);
                total += crmap::sensors::integrate_points(integ, crmap::PointSpan(pts.data(), pts.size() / 3), scans[i].origin_world(), lidar);
                ++frames;
            }
        } else if (opt.format == "tum") {
            need_inputs(opt, 1, "the rgbd_tum_fr2_pioneer folder");
            const auto seq = crmap::sensors::TumSequence::open(opt.inputs[0]);
            crmap::sensors::StereoModel m;
            m.focal_px = get<double>(cfg, "tum", "focal_px");
            m.baseline_m = get<double>(cfg, "tum", "baseline_m");
            m.sigma_disparity_px = get<double>(cfg, "tum", "sigma_disparity_px");
            m.max_range_m = get<double>(cfg, "tum", "max_range_m");
            m.min_range_m = get<double>(cfg, "tum", "min_range_m");
            m.spurious_rate = get<double>(cfg, "tum", "spurious_rate");
            crmap::sensors::DepthImageOptions d;
            d.stride = get<int>(cfg, "tum", "stride");
            for (std::size_t i = 0; i < limit(seq.frames.size()); ++i) {
                const auto depth = seq.depth_m(i);
                total += crmap::sensors::integrate_depth_image(integ, {depth.pixels.data(), depth.width, depth.height, 0},
                                                               seq.intrinsics, seq.frames[i].T_world_camera, m, d);
                ++frames;
            }
        } else if (opt.format == "middlebury") {
            need_inputs(opt, 1, "one Middlebury scene folder");
            const auto scene = crmap::sensors::MiddleburyScene::open(opt.inputs[0]);
            crmap::sensors::StereoModel m;
            m.sigma_disparity_px = get<double>(cfg, "middlebury", "sigma_disparity_px");
            m.spurious_rate = get<double>(cfg, "middlebury", "spurious_rate");
            m.min_range_m = get<double>(cfg, "middlebury", "min_range_m");
            m.max_range_m = get<double>(cfg, "middlebury", "max_range_m");
            crmap::sensors::DepthImageOptions d;
            d.stride = get<int>(cfg, "middlebury", "stride");
            const std::string source = get<std::string>(cfg, "middlebury", "disparity");
            if (source != "sgbm" && source != "ground_truth")
                throw crmap::ConfigError("config: 'middlebury.disparity' must be sgbm or ground_truth");
            const auto disparity = source == "sgbm"
                                       ? crmap::sensors::match_stereo_sgbm(scene.left_path, scene.right_path, scene.calib.ndisp)
                                       : scene.disparity_gt;
            total += crmap::sensors::integrate_disparity_image(integ, disparity, scene.calib, crmap::Pose{}, m, d);
            ++frames;
        } else {
            throw crmap::ConfigError("crmap map: unknown --format '" + opt.format +
                                     "' (known: hku, pcd, xyz, graph, carmen, tum, middlebury, bt)");
        }
    }
    // Everything was read and integrated: only now is anything written (atomically).
    const bool bt_out = opt.out_path.size() > 3 && opt.out_path.compare(opt.out_path.size() - 3, 3, ".bt") == 0;
    if (bt_out) {
        const auto s = crmap::sensors::export_bt(*map, opt.out_path);
        std::printf("wrote %s: %zu occupied, %zu free voxels (%zu unknown left out)\n", opt.out_path.c_str(), s.occupied, s.free,
                    s.unknown_skipped);
    } else {
        map->save(opt.out_path);
        std::printf("wrote %s\n", opt.out_path.c_str());
    }
    std::printf("  %zu frames, %s rays (%s points skipped), %s voxels, %s, integration %.2f s, total %.2f s\n", frames,
                grouped(total.rays).c_str(), grouped(total.points_skipped).c_str(), grouped(map->num_voxels()).c_str(),
                human_bytes(double(map->memory_bytes())).c_str(), total.seconds, seconds_since(t0));
    return 0;
}

}  // namespace crmap_cli
