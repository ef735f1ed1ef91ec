// The factor census: exact CRM on the HKU keyframes with a factor sink that classifies every applied
// factor as the lean tier would (crm_factor_kind) and counts, per voxel, the factors that are not simple.
#include "crmap/bench/census.h"

#include <cstdint>
#include <nlohmann/json.hpp>
#include <sstream>
#include <unordered_map>

#include "crmap/integrator.h"
#include "crmap/kernels/crm_math.h"
#include "crmap/sensors/lidar.h"
#include "crmap/bench/text.h"
#include "hku_frames.h"

namespace crmap {
namespace bench {

CensusResult run_census(const CensusOptions& opt) {
    MapOptions at_tolerance;  // the tier's own check of the tolerance's range
    at_tolerance.compact_tolerance = opt.tolerance;
    at_tolerance.validate();
    const auto scans = load_hku_scans(opt.hku_dir, opt.keyframes);
    MapOptions mo;
    mo.voxel_size_m = opt.voxel_size_m;
    mo.compact_tolerance = 0.0;  // exact CRM: the factors as every voxel receives them
    const sensors::LidarModel lidar = hku_lidar_model(opt.max_range_m, opt.sigma_m);
    Map map(mo);
    IntegratorOptions io;
    io.backend = Backend::Cpu;
    Integrator integ(map, io);
    CensusResult r;
    r.keyframes = scans.size();
    r.voxel_size_m = opt.voxel_size_m;
    r.tolerance = opt.tolerance;
    std::unordered_map<VoxelIndex, std::uint32_t, VoxelIndexHash> others_per_voxel;
    integ.set_factor_sink([&](const AppliedFactor* f, std::size_t n) {
        for (std::size_t k = 0; k < n; ++k) {
            double value = 0.0;
            const int kind = crm_factor_kind(f[k].factor, opt.tolerance, &value);
            if (kind == CRM_FACTOR_MARKER) continue;  // a skip or none marker: not a factor
            ++r.factors;
            if (kind == CRM_FACTOR_IDENTITY) {
                ++r.identities;
            } else if (kind == CRM_FACTOR_PASS) {
                ++r.passes;
            } else {
                ++(kind == CRM_FACTOR_LINE ? (value < 0.0 ? r.partial_passes : r.stops) : r.others);
                ++others_per_voxel[f[k].voxel];
            }
        }
    });
    std::size_t done = 0;
    for (const WorldScan& s : scans) {
        sensors::integrate_points(integ, PointSpan(s.points_world.data(), s.points_world.size() / 3), s.origin_world, lidar);
        if (opt.progress && ++done % 50 == 0) opt.progress(printf_string("  %zu of %zu keyframes\n", done, scans.size()));
    }
    r.voxels = map.num_voxels();
    r.voxels_with[0] = r.voxels - others_per_voxel.size();
    for (const auto& entry : others_per_voxel) ++r.voxels_with[entry.second < 9 ? entry.second : 9];
    return r;
}

nlohmann::json to_json(const CensusResult& r) {
    return nlohmann::json{{"keyframes", r.keyframes},
                          {"voxel_size_m", r.voxel_size_m},
                          {"tolerance", r.tolerance},
                          {"voxels", r.voxels},
                          {"factors", r.factors},
                          {"identities", r.identities},
                          {"passes", r.passes},
                          {"partial_passes", r.partial_passes},
                          {"stops", r.stops},
                          {"others", r.others},
                          {"voxels_with", r.voxels_with}};
}

std::string markdown_table(const CensusResult& r) {
    std::ostringstream md;
    const double f = double(r.factors) > 0 ? double(r.factors) : 1.0, v = double(r.voxels) > 0 ? double(r.voxels) : 1.0;
    md << "| factors | near-identities | pass-throughs | partial passes | stops | others |\n|---|---|---|---|---|---|\n| "
       << grouped(r.factors) << " | " << printf_string("%.1f %%", 100.0 * double(r.identities) / f) << " | "
       << printf_string("%.1f %%", 100.0 * double(r.passes) / f) << " | " << printf_string("%.1f %%", 100.0 * double(r.partial_passes) / f)
       << " | " << printf_string("%.1f %%", 100.0 * double(r.stops) / f) << " | " << printf_string("%.2f %%", 100.0 * double(r.others) / f)
       << " |\n\n| factors that are not simple | voxels | share | at most this many |\n|---|---|---|---|\n";
    std::size_t cumulative = 0;
    for (std::size_t k = 0; k < r.voxels_with.size(); ++k) {
        cumulative += r.voxels_with[k];
        md << "| " << (k + 1 < r.voxels_with.size() ? std::to_string(k) : "more than " + std::to_string(k - 1)) << " | "
           << grouped(r.voxels_with[k]) << " | " << printf_string("%.1f %%", 100.0 * double(r.voxels_with[k]) / v) << " | "
           << (k + 1 < r.voxels_with.size() ? printf_string("%.1f %%", 100.0 * double(cumulative) / v) : std::string("100 %")) << " |\n";
    }
    return md.str();
}

}  // namespace bench
}  // namespace crmap
