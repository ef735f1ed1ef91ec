// `crmap info` (what a saved map holds) and `crmap export`: a saved map as a PLY coloured by mean or std and / or a PCD with x y z mean std state
// (crmap::sensors::export_ply / export_pcd, through PCL; docs/export.md).
#pragma once

#include "common.h"

#include <string>

#include "crmap/sensors/export.h"

namespace crmap_cli {

struct ExportCommandOptions {
    std::string map_path;  ///< a .vdb written by crmap
    std::string ply_path;  ///< "" : no PLY
    std::string pcd_path;  ///< "" : no PCD
    /// Parsed by crmap::sensors::export_color_from_string / export_voxels_from_string; the defaults are
    /// those of crmap::sensors::ExportOptions.
    std::string color = crmap::sensors::to_string(crmap::sensors::ExportOptions{}.color);
    std::string voxels = crmap::sensors::to_string(crmap::sensors::ExportOptions{}.voxels);
};

int run_export(const ExportCommandOptions& options);

/// Registers `crmap export` on `app`.
Command add_export_command(CLI::App& app);

/// Registers `crmap info MAP`: what a saved map holds.
Command add_info_command(CLI::App& app);

}  // namespace crmap_cli
