#include "map_cmd.h"

#include <cctype>
#include <cmath>
#include <filesystem>
#include <cstdio>
#include <limits>
#include <memory>
#include <nlohmann/json.hpp>

#include "common.h"
#include "crmap/errors.h"
#include "crmap/integrator.h"
#include "crmap/bench/settings.h"
#include "crmap/kernels/crm_types.h"
#include "crmap/map.h"
#include "crmap/sensors/datasets.h"
#include "crmap/sensors/frame.h"
#include "crmap/sensors/hku.h"
#include "crmap/sensors/octomap_io.h"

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
    const crmap::sensors::StereoModel middlebury = crmap::sensors::MiddleburyScene{}.sgbm_model(crmap::sensors::DatasetSpec{}.middlebury_max_range_m);
    return {
        {"voxel_size_m", map.voxel_size_m},
        {"levels", map.levels},
        {"prior_mean", map.prior_mean},
        {"prior_free_path_m", map.prior_free_path_m},
        {"prior_strength", map.prior_strength},
        {"storage", crmap::to_string(map.storage)},
        {"compact_tolerance", map.compact_tolerance},
        {"max_voxels", map.max_voxels},
        {"backend", "cpu"},
        {"max_frames", 0},
        {"lidar", lidar_config(crmap::sensors::LidarModel{})},
        {"hku", lidar_config(crmap::sensors::HkuSequence::lidar_model())},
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

json load_config(const std::string& path) {
    json cfg = default_config();
    return path.empty() ? cfg : crmap::bench::merge_settings(std::move(cfg), read_text_file(path, "config file"), path);
}

using crmap::bench::setting_boolean;
using crmap::bench::setting_integer;
using crmap::bench::setting_number;
using crmap::bench::setting_text;

crmap::sensors::LidarModel lidar_from(const json& c, const char* section = "lidar") {
    crmap::sensors::LidarModel l;
    l.sigma_m = setting_number(c, section, "sigma_m");
    if (c.at(section).contains("sigma_per_m")) l.sigma_per_m = setting_number(c, section, "sigma_per_m");
    l.max_range_m = setting_number(c, section, "max_range_m");
    l.spurious_rate = setting_number(c, section, "spurious_rate");
    l.validate();
    return l;
}

crmap::Vec3 origin_from(const json& c, const char* section) {
    const json& o = c.at(section).at("origin");
    if (!o.is_array() || o.size() != 3 || !o[0].is_number() || !o[1].is_number() || !o[2].is_number())
        throw crmap::ConfigError(std::string("config: '") + section + ".origin' must be 3 numbers, got " + o.dump());
    return {o[0].get<double>(), o[1].get<double>(), o[2].get<double>()};
}

// An input that gives no rays is an error unless --allow-empty: an empty or wrong file would otherwise
// write an empty map and exit 0, which a pipeline takes for success.
void need_rays(const MapCommandOptions& opt, const std::string& input, std::size_t rays, const std::string& why) {
    if (rays == 0 && !opt.allow_empty)
        throw crmap::FormatError(input + ": no rays to integrate (" + why + "); pass --allow-empty to write the map anyway");
}

// The data set the config describes, each model from its section (the defaults are the data sets' own).
crmap::sensors::DatasetSpec dataset_spec(const MapCommandOptions& opt, const json& cfg) {
    constexpr int kIntMax = std::numeric_limits<int>::max();
    crmap::sensors::DatasetSpec spec;
    spec.format = opt.format;
    spec.inputs = opt.inputs;
    const std::string& f = opt.format;
    if (f == "hku") spec.lidar = lidar_from(cfg, "hku");
    if (f == "pcd" || f == "xyz" || f == "ply" || f == "graph") spec.lidar = lidar_from(cfg);
    if (f == "pcd" || f == "xyz" || f == "ply") spec.cloud_origin_world = origin_from(cfg, f.c_str());
    if (f == "carmen") {
        spec.lidar = lidar_from(cfg, "carmen");
        spec.carmen_no_return_at_m = setting_number(cfg, "carmen", "no_return_at_m");
    }
    if (f == "tum" || f == "middlebury") {
        const char* sec = f.c_str();
        crmap::sensors::StereoModel m = f == "tum" ? crmap::sensors::TumSequence::depth_model() : crmap::sensors::StereoModel{};
        if (f == "tum") {
            m.focal_px = setting_number(cfg, sec, "focal_px");
            m.baseline_m = setting_number(cfg, sec, "baseline_m");
        }
        m.sigma_disparity_px = setting_number(cfg, sec, "sigma_disparity_px");
        m.max_range_m = setting_number(cfg, sec, "max_range_m");
        m.min_range_m = setting_number(cfg, sec, "min_range_m");
        m.spurious_rate = setting_number(cfg, sec, "spurious_rate");
        spec.stereo = m;
        spec.image.stride = setting_integer(cfg, sec, "stride", 1, kIntMax);
    }
    if (f == "middlebury") {
        const std::string source = setting_text(cfg, "middlebury", "disparity");
        if (source != "sgbm" && source != "ground_truth")
            throw crmap::ConfigError("config: 'middlebury.disparity' must be sgbm or ground_truth");
        spec.middlebury_sgbm = source == "sgbm";
    }
    return spec;
}

// The formats --format takes: the data sets', then bt.
std::string formats() {
    std::vector<std::string> all = crmap::sensors::dataset_formats();
    all.push_back("bt");
    return joined(all);
}

// An OctoMap tree imported as a map (not a data set of frames).
std::unique_ptr<crmap::Map> import_tree(const MapCommandOptions& opt, int levels) {
    if (opt.inputs.size() != 1)
        throw crmap::ConfigError("format bt: expected one .bt file, got " + std::to_string(opt.inputs.size()) + " inputs");
    if (is_dir(opt.inputs[0])) throw crmap::ConfigError(opt.inputs[0] + ": is a folder; format bt reads a file");
    crmap::sensors::BtImportOptions bo;
    bo.levels = levels;
    auto map = std::make_unique<crmap::Map>(crmap::sensors::import_bt(opt.inputs[0], bo));
    if (map->num_voxels() == 0 && !opt.allow_empty)
        throw crmap::FormatError(opt.inputs[0] + ": the tree holds no voxels; pass --allow-empty to write the map anyway");
    return map;
}

}  // namespace

int run_map_command(const MapCommandOptions& opt) {
    if (opt.print_config) {
        std::printf("%s\n", default_config().dump(2).c_str());
        return 0;
    }
    const json cfg = load_config(opt.config_path);
    if (opt.format.empty()) throw crmap::ConfigError("crmap map: --format is required (" + formats() + ")");
    if (opt.out_path.empty()) throw crmap::ConfigError("crmap map: --out is required");  // kOutputFile checked the rest
    const auto t0 = Clock::now();
    crmap::MapOptions mo;
    mo.voxel_size_m = setting_number(cfg, nullptr, "voxel_size_m");
    mo.levels = setting_integer(cfg, nullptr, "levels", 2, CRM_MAX_LEVELS);
    mo.prior_mean = setting_number(cfg, nullptr, "prior_mean");
    mo.prior_free_path_m = setting_number(cfg, nullptr, "prior_free_path_m");
    mo.prior_strength = setting_number(cfg, nullptr, "prior_strength");
    mo.storage = crmap::storage_from_string(setting_text(cfg, nullptr, "storage"));
    mo.compact_tolerance = setting_number(cfg, nullptr, "compact_tolerance");
    {
        // The voxel budget (0: none): a map that would pass it fails with a CapacityError, not by
        // exhausting memory (a voxel size far below the data's scale).
        const double budget = setting_number(cfg, nullptr, "max_voxels");
        if (!(budget >= 0.0 && budget <= 9.0e15 && budget == std::floor(budget)))
            throw crmap::ConfigError("config: 'max_voxels' must be a whole number >= 0 (0: no budget)");
        mo.max_voxels = std::size_t(budget);
    }
    const int max_frames = setting_integer(cfg, nullptr, "max_frames", 0, std::numeric_limits<int>::max());

    std::unique_ptr<crmap::Map> map;
    crmap::IntegrationStats total;
    std::size_t frames = 0;
    if (opt.format == "bt") {
        // The tree sets the voxel size (its resolution) and the beliefs (its states): of the map's
        // settings only levels applies, and a changed one that would be ignored is refused.
        const json defaults = default_config();
        for (const char* key : {"voxel_size_m", "prior_mean", "prior_free_path_m", "prior_strength", "storage",
                                "compact_tolerance", "max_voxels", "backend", "max_frames"})
            if (cfg.at(key) != defaults.at(key))
                throw crmap::ConfigError(std::string("format bt: the config's ") + key +
                                         " does not apply to an OctoMap tree (its resolution is the voxel size, its states the beliefs); only levels does");
        map = import_tree(opt, mo.levels);
    } else {
        const crmap::sensors::DatasetSpec spec = dataset_spec(opt, cfg);
        const crmap::sensors::FrameSource source = crmap::sensors::open_dataset(spec);
        map = std::make_unique<crmap::Map>(mo);
        crmap::IntegratorOptions io;
        io.backend = crmap::backend_from_string(setting_text(cfg, nullptr, "backend"));
        crmap::Integrator integ(*map, io);
        crmap::sensors::FrameFilters filters;
        filters.remove_veiling = setting_boolean(cfg, nullptr, "veiling_filter");
        const bool per_file = opt.format == "pcd" || opt.format == "xyz" || opt.format == "ply";
        const std::size_t n = max_frames > 0 ? std::min(source.size, std::size_t(max_frames)) : source.size;
        for (std::size_t i = 0; i < n; ++i) {
            const crmap::sensors::SensorFrame frame = source.frame(i);
            const crmap::IntegrationStats s = crmap::sensors::integrate_frame(integ, frame, filters);
            total += s;
            ++frames;
            if (per_file)  // each file must give rays
                need_rays(opt, frame.source, s.rays,
                          frame.num_points() == 0 ? "the file holds no points"
                                                  : "none of its " + std::to_string(frame.num_points()) +
                                                        " points is finite or kept by the veiling filter");
        }
        if (!per_file)
            need_rays(opt, opt.inputs[0], total.rays,
                      frames == 0 ? "it holds no frames" : std::to_string(frames) + " frames without a usable point");
    }
    // Everything was read and integrated: only now is anything written (atomically).
    std::string extension = std::filesystem::path(opt.out_path).extension().string();
    for (char& c : extension) c = char(std::tolower(static_cast<unsigned char>(c)));
    const bool bt_out = extension == ".bt";  // .BT too
    const auto t_write = Clock::now();
    if (bt_out) {
        const auto s = crmap::sensors::export_bt(*map, opt.out_path);
        std::printf("wrote %s: %zu occupied, %zu free voxels (%zu unknown left out)\n", opt.out_path.c_str(), s.occupied, s.free,
                    s.unknown_skipped);
    } else {
        map->save(opt.out_path);
        std::printf("wrote %s\n", opt.out_path.c_str());
    }
    const double write_s = seconds_since(t_write);
    std::printf("  %zu frame%s, %s rays (%s points skipped), %s voxels, %s, integration %.2f s, writing %.2f s, total %.2f s\n",
                frames, frames == 1 ? "" : "s", grouped(total.rays).c_str(), grouped(total.points_skipped).c_str(), grouped(map->num_voxels()).c_str(),
                human_bytes(double(map->memory_bytes())).c_str(), total.seconds, write_s, seconds_since(t0));
    return 0;
}

Command add_map_command(CLI::App& app) {
    auto opt = std::make_shared<MapCommandOptions>();
    auto& o = *opt;
    CLI::App* cmd = app.add_subcommand("map", "Map any supported input (--format) and write a .vdb (or .bt)");
    cmd->add_option("--format", o.format, formats() + " (an OctoMap tree)");
    cmd->add_option("inputs", o.inputs, "Input files or folders");
    cmd->add_option("--config", o.config_path, "JSON settings (see --print-config for every default)");
    cmd->add_option("--out", o.out_path, "Output map: .vdb, or .bt for an OctoMap tree")->check(kOutputFile);
    cmd->add_flag("--print-config", o.print_config, "Print the default settings and exit");
    cmd->add_flag("--allow-empty", o.allow_empty,
                      "Write the map even if an input gives no rays (by default that is an error naming the input)");
    return {cmd, [opt] { return run_map_command(*opt); }};
}

}  // namespace crmap_cli
