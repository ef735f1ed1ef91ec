#include "export.h"

#include <cstdio>

#include "common.h"
#include "crmap/errors.h"
#include "crmap/map.h"

namespace crmap_cli {

int run_export(const ExportCommandOptions& opt) {
    if (opt.ply_path.empty() && opt.pcd_path.empty())
        throw crmap::ConfigError("crmap export: give --ply PATH and / or --pcd PATH");
    for (const std::string* out : {&opt.ply_path, &opt.pcd_path})
        if (!out->empty() && is_dir(*out)) throw crmap::ConfigError("crmap export: " + *out + " is a folder; name a file");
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

}  // namespace crmap_cli
