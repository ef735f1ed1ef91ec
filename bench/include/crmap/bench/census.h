// The lean tier's factor census (`crmap census`): which kinds of factor exact CRM applies on the HKU
// keyframes, and how many factors that are not simple each voxel receives (docs/lean-tier.md, "Lines").
#pragma once

#include <cstddef>
#include <functional>
#include <nlohmann/json_fwd.hpp>
#include <string>
#include <vector>

#include "crmap/map.h"
#include "crmap/sensors/hku.h"

namespace crmap {
namespace bench {

struct CensusOptions {
    /// The HKU sequence folder itself (lidar3d_hku1/), resolved by the caller.
    std::string hku_dir;
    double voxel_size_m = 0.1;
    int keyframes = 0;  ///< the first N keyframes; 0: all
    /// The tolerance τ the factors are classified at (crm_factor_kind).
    double tolerance = MapOptions{}.compact_tolerance;
    double max_range_m = sensors::HkuSequence::lidar_model().max_range_m;
    double sigma_m = sensors::HkuSequence::lidar_model().sigma_m;
    /// Receives the progress text as it happens (whole lines, newlines included); none: quiet.
    std::function<void(const std::string&)> progress;
};

/// The census of one exact map (compact_tolerance 0, library defaults otherwise, cpu backend).
struct CensusResult {
    std::size_t keyframes = 0;
    double voxel_size_m = 0.0, tolerance = 0.0;
    std::size_t voxels = 0;   ///< voxels the map stores
    std::size_t factors = 0;  ///< factors applied, of every kind below
    /// By kind at τ: near-identities and pass-throughs (simple), partial passes (1 − m) + δ·m with δ > τ
    /// and returns' evidence of a stop (1 + x·m, x > τ), both of which a record's line can hold, and the
    /// rest (a factor ∝ m, or a stop too strong for a line).
    std::size_t identities = 0, passes = 0, partial_passes = 0, stops = 0, others = 0;
    /// voxels_with[k], k < 9: voxels that received exactly k factors that are not simple; [9]: more than 8.
    std::vector<std::size_t> voxels_with = std::vector<std::size_t>(10, 0);
};

/// Runs the census. Throws ConfigError for a tolerance MapOptions::compact_tolerance would refuse, and
/// what load_hku_scans, Map and Integrator throw.
CensusResult run_census(const CensusOptions& options);

/// The result as the JSON `crmap census --json` writes.
nlohmann::json to_json(const CensusResult& result);

/// The tables `crmap census` prints: the factors by kind, and the voxels by how many factors that are not
/// simple they received (with the cumulative share).
std::string markdown_table(const CensusResult& result);

}  // namespace bench
}  // namespace crmap
