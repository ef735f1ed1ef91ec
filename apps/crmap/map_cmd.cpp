#include "map_cmd.h"

#include <cmath>
#include <cstdio>
#include <limits>
#include <nlohmann/json.hpp>

#include "common.h"
#include "crmap/errors.h"
#include "crmap/integrator.h"
#include "crmap/kernels/crm_types.h"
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

json lidar_config(const crmap::sensors::LidarModel& l) {
    return {{"sigma_m", l.sigma_m}, {"sigma_per_m", l.sigma_per_m}, {"max_range_m", l.max_range_m}, {"spurious_rate", l.spurious_rate}};
}

// Every setting of `crmap map`, with its default; a config file overrides any subset. The map's and the
// data sets' defaults are the library's (MapOptions, the sensor model beside each data set's reader).
json default_config() {
    const crmap::MapOptions map;
    const crmap::sensors::StereoModel tum = crmap::sensors::TumSequence::depth_model();
    const crmap::sensors::StereoModel middlebury = crmap::sensors::MiddleburyScene{}.sgbm_model(4.0);
    return {
        {"voxel_size_m", map.voxel_size_m},
        {"levels", map.levels},
        {"prior_mean", map.prior_mean},
        {"backend", "cpu"},
        {"max_frames", 0},
        {"lidar", lidar_config(crmap::sensors::LidarModel{})},
        {"veiling_filter", false},
        {"carmen", [] {
             json c = lidar_config(crmap::sensors::CarmenScan::lidar_model());
             c.erase("sigma_per_m");
             c["no_return_at_m"] = crmap::sensors::CarmenScan::kNoReturnAtM;
             return c;
         }()},
        {"tum", {{"focal_px", tum.focal_px}, {"baseline_m", tum.baseline_m}, {"sigma_disparity_px", tum.sigma_disparity_px},
                 {"max_range_m", tum.max_range_m}, {"min_range_m", tum.min_range_m}, {"spurious_rate", tum.spurious_rate},
                 {"stride", 2}}},
        {"middlebury", {{"sigma_disparity_px", middlebury.sigma_disparity_px}, {"spurious_rate", middlebury.spurious_rate},
                        {"min_range_m", middlebury.min_range_m}, {"max_range_m", middlebury.max_range_m}, {"stride", 1},
                        {"disparity", "sgbm"}}},
        {"xyz", {{"origin", {0.0, 0.0, 0.0}}}},
        {"pcd", {{"origin", {0.0, 0.0, 0.0}}}},
        {"ply", {{"origin", {0.0, 0.0, 0.0}}}},
    };
}

// Every key the user gives must exist among the defaults, at any depth, with the same kind of value: an
// object where the default is an object (its keys checked in turn), never null (merge_patch would
// delete the setting). `where` is the dotted path of `user` ("" at the top).
void check_keys(const json& defaults, const json& user, const std::string& where, const std::string& file) {
    for (auto it = user.begin(); it != user.end(); ++it) {
        const std::string key = where.empty() ? it.key() : where + "." + it.key();
        if (!defaults.contains(it.key())) throw crmap::FormatError(file + ": unknown setting '" + key + "'");
        const json& d = defaults.at(it.key());
        if (it->is_null()) throw crmap::FormatError(file + ": setting '" + key + "' is null");
        if (d.is_object()) {
            if (!it->is_object()) throw crmap::FormatError(file + ": setting '" + key + "' must be an object of settings");
            check_keys(d, *it, key, file);
        }
    }
}

json load_config(const std::string& path) {
    json cfg = default_config();
    if (path.empty()) return cfg;
    json user;
    try {
        user = json::parse(read_text_file(path, "config file"));
    } catch (const json::parse_error& e) {
        throw crmap::FormatError(path + ": " + e.what());
    }
    if (!user.is_object()) throw crmap::FormatError(path + ": the config must be a JSON object");
    check_keys(cfg, user, "", path);
    cfg.merge_patch(user);
    return cfg;
}

// Typed reads of a setting, named by its full key in errors. JSON has one number type: a number is any
// JSON number (never true/false, which nlohmann would turn into 1/0); an integer is a number with no
// fractional part inside [lo, hi] (so 2.5 and 1e10 are errors, not 2 and INT_MIN).
const json& setting(const json& j, const char* section, const char* key) { return (section ? j.at(section) : j).at(key); }

std::string key_name(const char* section, const char* key) { return section ? std::string(section) + "." + key : std::string(key); }

double number(const json& j, const char* section, const char* key) {
    const json& v = setting(j, section, key);
    if (!v.is_number()) throw crmap::ConfigError("config: '" + key_name(section, key) + "' must be a number, got " + v.dump());
    return v.get<double>();
}

int integer(const json& j, const char* section, const char* key, int lo, int hi) {
    const json& v = setting(j, section, key);
    bool ok = false;
    std::int64_t n = 0;
    if (v.is_number_unsigned()) {  // compared as 64 bits, so a large value cannot wrap into range
        const auto u = v.get<std::uint64_t>();
        ok = hi >= 0 && u <= std::uint64_t(hi);
        n = ok ? std::int64_t(u) : 0;
    } else if (v.is_number_integer()) {
        n = v.get<std::int64_t>();
        ok = true;
    } else if (v.is_number_float()) {  // 3.0 or 1e2 are integers; 2.5 is not
        const double d = v.get<double>();
        ok = std::isfinite(d) && d == std::floor(d) && d >= double(lo) && d <= double(hi);
        n = ok ? std::int64_t(d) : 0;
    }
    if (!ok || n < lo || n > hi)
        throw crmap::ConfigError("config: '" + key_name(section, key) + "' must be an integer in [" + std::to_string(lo) + ", " +
                                 std::to_string(hi) + "], got " + v.dump());
    return int(n);
}

bool boolean(const json& j, const char* section, const char* key) {
    const json& v = setting(j, section, key);
    if (!v.is_boolean()) throw crmap::ConfigError("config: '" + key_name(section, key) + "' must be true or false, got " + v.dump());
    return v.get<bool>();
}

std::string text(const json& j, const char* section, const char* key) {
    const json& v = setting(j, section, key);
    if (!v.is_string()) throw crmap::ConfigError("config: '" + key_name(section, key) + "' must be a string, got " + v.dump());
    return v.get<std::string>();
}

crmap::sensors::LidarModel lidar_from(const json& c, const char* section = "lidar") {
    crmap::sensors::LidarModel l;
    l.sigma_m = number(c, section, "sigma_m");
    if (c.at(section).contains("sigma_per_m")) l.sigma_per_m = number(c, section, "sigma_per_m");
    l.max_range_m = number(c, section, "max_range_m");
    l.spurious_rate = number(c, section, "spurious_rate");
    l.validate();
    return l;
}

crmap::Vec3 origin_from(const json& c, const char* section) {
    const json& o = setting(c, section, "origin");
    if (!o.is_array() || o.size() != 3 || !o[0].is_number() || !o[1].is_number() || !o[2].is_number())
        throw crmap::ConfigError(std::string("config: '") + section + ".origin' must be 3 numbers, got " + o.dump());
    return {o[0].get<double>(), o[1].get<double>(), o[2].get<double>()};
}

enum class Kind { File, Folder };

// Each input is of the kind the format reads: a folder given for a file (or the reverse) is named here,
// before a reader fails on it with a stream error that names nothing. Missing paths are left to the
// readers, whose errors name them.
void need_kind(const MapCommandOptions& opt, Kind kind) {
    for (const std::string& in : opt.inputs) {
        if (kind == Kind::File && is_dir(in))
            throw crmap::ConfigError(in + ": is a folder; --format " + opt.format + " reads a file");
        if (kind == Kind::Folder && path_exists(in) && !is_dir(in))
            throw crmap::ConfigError(in + ": is not a folder; --format " + opt.format + " reads a folder");
    }
}

void need_inputs(const MapCommandOptions& opt, std::size_t n, const char* what, Kind kind) {
    if (opt.inputs.size() != n)
        throw crmap::ConfigError("crmap map --format " + opt.format + ": expected " + what + ", got " + std::to_string(opt.inputs.size()) +
                                 " inputs");
    need_kind(opt, kind);
}

// An input that gives no rays is an error unless --allow-empty: an empty or wrong file would otherwise
// write an empty map and exit 0, which a pipeline takes for success.
void need_rays(const MapCommandOptions& opt, const std::string& input, std::size_t rays, const std::string& why) {
    if (rays == 0 && !opt.allow_empty)
        throw crmap::FormatError(input + ": no rays to integrate (" + why + "); pass --allow-empty to write the map anyway");
}

}  // namespace

int run_map_command(const MapCommandOptions& opt) {
    if (opt.print_config) {
        std::printf("%s\n", default_config().dump(2).c_str());
        return 0;
    }
    const json cfg = load_config(opt.config_path);
    if (opt.out_path.empty()) throw crmap::ConfigError("crmap map: --out is required");
    if (is_dir(opt.out_path)) throw crmap::ConfigError("crmap map: --out " + opt.out_path + " is a folder; name a .vdb or .bt file");
    const auto t0 = Clock::now();
    crmap::MapOptions mo;
    constexpr int kIntMax = std::numeric_limits<int>::max();
    mo.voxel_size_m = number(cfg, nullptr, "voxel_size_m");
    mo.levels = integer(cfg, nullptr, "levels", 2, CRM_MAX_LEVELS);
    mo.prior_mean = number(cfg, nullptr, "prior_mean");
    const int max_frames = integer(cfg, nullptr, "max_frames", 0, kIntMax);
    auto limit = [&](std::size_t n) { return max_frames > 0 ? std::min(n, std::size_t(max_frames)) : n; };

    std::unique_ptr<crmap::Map> map;
    crmap::IntegrationStats total;
    std::size_t frames = 0;
    if (opt.format == "bt") {
        need_inputs(opt, 1, "one .bt file", Kind::File);
        crmap::sensors::BtImportOptions bo;
        bo.levels = mo.levels;
        map = std::make_unique<crmap::Map>(crmap::sensors::import_bt(opt.inputs[0], bo));
        if (map->num_voxels() == 0 && !opt.allow_empty)
            throw crmap::FormatError(opt.inputs[0] + ": the tree holds no voxels; pass --allow-empty to write the map anyway");
    } else {
        map = std::make_unique<crmap::Map>(mo);
        crmap::IntegratorOptions io;
        io.backend = crmap::backend_from_string(text(cfg, nullptr, "backend"));
        crmap::Integrator integ(*map, io);
        const bool veil = boolean(cfg, nullptr, "veiling_filter");
        // A sensor-frame cloud at a pose, optionally cleaned of veiling returns first.
        auto scan = [&](std::vector<double> pts, const crmap::Pose& T, const crmap::sensors::LidarModel& l) {
            if (veil) pts = crmap::sensors::remove_veiling_points(crmap::PointSpan(pts.data(), pts.size() / 3));
            if (pts.empty()) return;
            total += crmap::sensors::integrate_scan(integ, crmap::PointSpan(pts.data(), pts.size() / 3), T, l);
            ++frames;
        };
        auto doubles = [](const std::vector<float>& f) { return std::vector<double>(f.begin(), f.end()); };
        if (opt.format == "hku") {
            need_inputs(opt, 1, "the lidar3d_hku1 folder", Kind::Folder);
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
        } else if (opt.format == "pcd" || opt.format == "xyz" || opt.format == "ply") {
            if (opt.inputs.empty()) throw crmap::ConfigError("crmap map --format " + opt.format + ": expected one or more files");
            need_kind(opt, Kind::File);
            crmap::Pose T;
            T.t = origin_from(cfg, opt.format.c_str());
            const auto lidar = lidar_from(cfg);
            for (const std::string& f : opt.inputs) {
                // read_ply throws BackendError in a build without PCL; its message says so and reaches the user.
                const auto cloud = opt.format == "pcd"   ? crmap::sensors::read_pcd(f)
                                   : opt.format == "ply" ? crmap::sensors::read_ply(f)
                                                         : crmap::sensors::read_xyz(f);
                auto pts = doubles(cloud.xyz);
                for (std::size_t k = 0; k < pts.size(); k += 3) {  // the files hold world points seen from the origin
                    pts[k] -= T.t.x;
                    pts[k + 1] -= T.t.y;
                    pts[k + 2] -= T.t.z;
                }
                const std::size_t before = total.rays, points = pts.size() / 3;
                scan(std::move(pts), T, lidar);
                need_rays(opt, f, total.rays - before,
                          points == 0 ? "the file holds no points"
                                      : "none of its " + std::to_string(points) + " points is finite or kept by the veiling filter");
            }
        } else if (opt.format == "graph") {
            need_inputs(opt, 1, "one .graph file", Kind::File);
            const auto nodes = crmap::sensors::read_scan_graph(opt.inputs[0]);
            const auto lidar = lidar_from(cfg);
            for (std::size_t i = 0; i < limit(nodes.size()); ++i) scan(doubles(nodes[i].points_sensor.xyz), nodes[i].T_world_sensor, lidar);
        } else if (opt.format == "carmen") {
            need_inputs(opt, 1, "one CARMEN log", Kind::File);
            const auto scans = crmap::sensors::read_carmen(opt.inputs[0]);
            const auto lidar = lidar_from(cfg, "carmen");
            const double no_return = number(cfg, "carmen", "no_return_at_m");
            for (std::size_t i = 0; i < limit(scans.size()); ++i) {
                const auto pts = scans[i].points_world(no_return, lidar.max_range_m);
                total += crmap::sensors::integrate_points(integ, crmap::PointSpan(pts.data(), pts.size() / 3), scans[i].origin_world(), lidar);
                ++frames;
            }
        } else if (opt.format == "tum") {
            need_inputs(opt, 1, "the rgbd_tum_fr2_pioneer folder", Kind::Folder);
            const auto seq = crmap::sensors::TumSequence::open(opt.inputs[0]);
            crmap::sensors::StereoModel m;
            m.focal_px = number(cfg, "tum", "focal_px");
            m.baseline_m = number(cfg, "tum", "baseline_m");
            m.sigma_disparity_px = number(cfg, "tum", "sigma_disparity_px");
            m.max_range_m = number(cfg, "tum", "max_range_m");
            m.min_range_m = number(cfg, "tum", "min_range_m");
            m.spurious_rate = number(cfg, "tum", "spurious_rate");
            crmap::sensors::DepthImageOptions d;
            d.stride = integer(cfg, "tum", "stride", 1, kIntMax);
            for (std::size_t i = 0; i < limit(seq.frames.size()); ++i) {
                const auto depth = seq.depth_m(i);
                total += crmap::sensors::integrate_depth_image(integ, {depth.pixels.data(), depth.width, depth.height, 0},
                                                               seq.intrinsics, seq.frames[i].T_world_camera, m, d);
                ++frames;
            }
        } else if (opt.format == "middlebury") {
            need_inputs(opt, 1, "one Middlebury scene folder", Kind::Folder);
            const auto scene = crmap::sensors::MiddleburyScene::open(opt.inputs[0]);
            crmap::sensors::StereoModel m;
            m.sigma_disparity_px = number(cfg, "middlebury", "sigma_disparity_px");
            m.spurious_rate = number(cfg, "middlebury", "spurious_rate");
            m.min_range_m = number(cfg, "middlebury", "min_range_m");
            m.max_range_m = number(cfg, "middlebury", "max_range_m");
            crmap::sensors::DepthImageOptions d;
            d.stride = integer(cfg, "middlebury", "stride", 1, kIntMax);
            const std::string source = text(cfg, "middlebury", "disparity");
            if (source != "sgbm" && source != "ground_truth")
                throw crmap::ConfigError("config: 'middlebury.disparity' must be sgbm or ground_truth");
            const auto disparity = source == "sgbm"
                                       ? crmap::sensors::match_stereo_sgbm(scene.left_path, scene.right_path, scene.calib.ndisp)
                                       : scene.disparity_gt;
            total += crmap::sensors::integrate_disparity_image(integ, disparity, scene.calib, crmap::Pose{}, m, d);
            ++frames;
        } else {
            throw crmap::ConfigError("crmap map: unknown --format '" + opt.format +
                                     "' (known: hku, pcd, xyz, ply, graph, carmen, tum, middlebury, bt)");
        }
        if (opt.format != "pcd" && opt.format != "xyz" && opt.format != "ply")  // those were checked file by file
            need_rays(opt, opt.inputs[0], total.rays,
                      frames == 0 ? "it holds no frames" : std::to_string(frames) + " frames without a usable point");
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
