// Map exports as point clouds the field's viewers open: a PLY coloured by mean occupancy or by its
// standard deviation (MeshLab, CloudCompare, Open3D) and a PCD carrying x y z mean std state (PCL).
// Written through PCL's writers (pcl::io); available when crmap was built with PCL (Debian libpcl-dev),
// otherwise the writers throw BackendError. No PCL type appears here: crmap/sensors/pcl.h holds the
// pcl::PointCloud adapters these writers are made of. docs/export.md describes the files.
#pragma once

#include <array>
#include <cstddef>
#include <cstdint>
#include <optional>
#include <string>

#include "crmap/map.h"

namespace crmap {
namespace sensors {

/// Which stored voxels an export carries.
enum class ExportVoxels : std::uint8_t {
    All = 0,    ///< every stored (ever crossed) voxel
    Known = 1,  ///< only voxels classified Free or Occupied (Unknown ones are left out)
};

/// What the colour of an exported voxel shows (PLY).
enum class ExportColor : std::uint8_t {
    Mean = 0,  ///< mean occupancy m̂, 0 → 1 mapped onto viridis
    Std = 1,   ///< standard deviation σ, 0 → the map's prior σ mapped onto viridis (larger σ clamped)
};

/// "all", "known"; "mean", "std".
std::string to_string(ExportVoxels voxels);
std::string to_string(ExportColor color);
/// Parse to_string's names; throw ConfigError naming `what` and the text for anything else.
ExportVoxels export_voxels_from_string(const std::string& name, const std::string& what = "voxels");
ExportColor export_color_from_string(const std::string& name, const std::string& what = "color");

/// How a map becomes a cloud.
struct ExportOptions {
    ExportVoxels voxels = ExportVoxels::All;
    /// The colour of a PLY export (the PCD carries no colour).
    ExportColor color = ExportColor::Mean;
    /// Thresholds of the exported state (and of ExportVoxels::Known); unset: the map's own
    /// (options().state).
    std::optional<StateThresholds> thresholds;
};

/// The viridis colour map (matplotlib's perceptually uniform map) at t ∈ [0, 1] (clamped; NaN → 0),
/// as 8-bit sRGB. Interpolated linearly in a 17-entry table sampled from matplotlib's 256-entry map,
/// which it matches to within 6/255 per channel.
std::array<std::uint8_t, 3> viridis_rgb(double t);

/// The colour position of a voxel: mean for ExportColor::Mean, std / prior_std for ExportColor::Std,
/// clamped to [0, 1] (a prior_std ≤ 0 gives 0).
double export_color_position(ExportColor color, float mean, float std, float prior_std);

/// What an export wrote.
struct ExportStats {
    std::size_t points = 0;   ///< voxels written
    std::size_t skipped = 0;  ///< stored voxels left out by ExportOptions::voxels
};

/// Writes the map's voxels (centres in the world frame, m) as a binary little-endian PLY with vertex
/// properties x y z (float), red green blue (uchar, viridis of options.color), mean and std (float)
/// and state (uchar: 0 unknown, 1 free, 2 occupied, VoxelState), through pcl::io's PLY writer. The file
/// is written beside `path` under a temporary name and renamed over it: a failed export leaves any
/// previous file intact. Throws IoError if it cannot be written, BackendError without PCL.
ExportStats export_ply(const Map& map, const std::string& path, const ExportOptions& options = ExportOptions{});

/// Writes the map's voxels as a binary PCD (PCL's format) with fields x y z mean std (F 4) and state
/// (U 1), through pcl::io::savePCDFileBinary, atomically as export_ply. Throws IoError, BackendError
/// without PCL.
ExportStats export_pcd(const Map& map, const std::string& path, const ExportOptions& options = ExportOptions{});

/// Whether this build of crmap has PCL (export_ply, export_pcd and read_ply work).
bool have_pcl();

}  // namespace sensors
}  // namespace crmap
