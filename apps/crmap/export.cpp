#include "export.h"

#include <cstdio>
#include <filesystem>
#include <memory>

#include "common.h"
#include "crmap/errors.h"
#include "crmap/map.h"

namespace crmap_cli {

int run_export(const ExportCommandOptions& opt) {
    if (opt.ply_path.empty() && opt.pcd_path.empty())
        throw crmap::ConfigError("crmap export: give --ply PATH and / or --pcd PATH");
    // The same file under two spellings (./a.x and a.x, a link) too: the second write would replace the first.
    auto same_file = [](const std::string& a, const std::string& b) {
        std::error_code ea, eb;
        const auto ca = std::filesystem::weakly_canonical(std::filesystem::absolute(a), ea);
        const auto cb = std::filesystem::weakly_canonical(std::filesystem::absolute(b), eb);
        return a == b || (!ea && !eb && ca == cb);
    };
    if (!opt.ply_path.empty() && !opt.pcd_path.empty() && same_file(opt.ply_path, opt.pcd_path))
        throw crmap::ConfigError("crmap export: --ply and --pcd name the same file " + opt.ply_path + "; give each its own");
    crmap::sensors::ExportOptions eo;
    eo.color = crmap::sensors::export_color_from_string(opt.color, "crmap export --color");
    eo.voxels = crmap::sensors::export_voxels_from_string(opt.voxels, "crmap export --voxels");
    if (!crmap::sensors::have_pcl())
        throw crmap::BackendError("crmap export needs a crmap built with PCL (install libpcl-dev and rebuild with CRMAP_WITH_PCL=ON)");
    const crmap::Map map = crmap::Map::load(opt.map_path);
    if (!opt.ply_path.empty()) {
        const auto s = crmap::sensors::export_ply(map, opt.ply_path, eo);
        std::printf("wrote %s: %zu voxels coloured by %s (%zu left out)\n", opt.ply_path.c_str(), s.points,
                    crmap::sensors::to_string(eo.color).c_str(), s.skipped);
    }
    if (!opt.pcd_path.empty()) {
        const auto s = crmap::sensors::export_pcd(map, opt.pcd_path, eo);
        std::printf("wrote %s: %zu voxels with x y z mean std state (%zu left out)\n", opt.pcd_path.c_str(), s.points, s.skipped);
    }
    return 0;
}

Command add_export_command(CLI::App& app) {
    auto opt = std::make_shared<ExportCommandOptions>();
    auto& o = *opt;
    CLI::App* cmd = app.add_subcommand("export", "Write a saved map as a PLY coloured by mean or std and/or a PCD (needs PCL)");
    cmd->add_option("map", o.map_path, "A .vdb map written by crmap")->required();
    cmd->add_option("--ply", o.ply_path, "PLY output: x y z, red green blue (viridis), mean, std, state")->check(kOutputFile);
    cmd->add_option("--pcd", o.pcd_path, "PCD output: x y z mean std state")->check(kOutputFile);
    cmd->add_option("--color", o.color, "PLY colour: mean (0..1) or std (0..the prior's std)")->capture_default_str();
    cmd->add_option("--voxels", o.voxels, "all stored voxels, or known (free or occupied) only")->capture_default_str();
    return {cmd, [opt] { return run_export(*opt); }};
}


namespace {

int run_info(const std::string& path) {
    const crmap::Map map = crmap::Map::load(path);
    const auto& o = map.options();
    std::size_t occupied = 0, free_ = 0;
    map.for_each_voxel([&](const crmap::VoxelView& v) {
        const auto s = map.classify(v.belief, v.std, o.state);
        occupied += s == crmap::VoxelState::Occupied;
        free_ += s == crmap::VoxelState::Free;
    });
    // A prior mean of 0 in the options means "from the mean free path": print the mean the map was made with.
    char prior_from[64] = "", tier[64] = "exact (no lean tier)";
    if (!(o.prior_mean > 0.0)) std::snprintf(prior_from, sizeof prior_from, ", from a mean free path of %.4g m", o.prior_free_path_m);
    if (o.compact_tolerance > 0.0) std::snprintf(tier, sizeof tier, "lean tier at tolerance %.4g", o.compact_tolerance);
    std::printf("%s\n  voxel size   %.4g m\n  levels       %d\n  prior        mean %.4g%s (strength %.4g), std %.4f\n"
                "  beliefs      %s, %s\n"
                "  voxels       %zu stored: %zu occupied, %zu free, %zu unknown\n  memory       %zu bytes\n",
                path.c_str(), o.voxel_size_m, o.levels, double(map.prior_mean()), prior_from, o.prior_strength,
                double(map.prior_std()), crmap::to_string(o.storage).c_str(), tier, map.num_voxels(), occupied, free_,
                map.num_voxels() - occupied - free_, map.memory_bytes());
    return 0;
}

}  // namespace

Command add_info_command(CLI::App& app) {
    auto path = std::make_shared<std::string>();
    CLI::App* cmd = app.add_subcommand("info", "Print what a saved map holds");
    cmd->add_option("map", *path, "A .vdb map written by crmap")->required();
    return {cmd, [path] { return run_info(*path); }};
}

}  // namespace crmap_cli
