// The experiments on real depth and LiDAR data (experiments.h): tum (held-out TUM frame) and veiling
// (HKU keyframes with and without the veiling filter).
#include <sstream>

#include "crmap/eval/experiments.h"
#include "crmap/integrator.h"
#include "crmap/map.h"
#include "crmap/sensors/filters.h"
#include "crmap/sensors/hku.h"
#include "crmap/sensors/lidar.h"
#include "crmap/sensors/pcd.h"
#include "experiment_util.h"
#include "text.h"

namespace crmap {
namespace eval {

namespace {

using nlohmann::json;
using text::f3;
using text::f4;

constexpr std::size_t kVeilingMapped = 60, kVeilingHeld = 10;

// The first kVeilingMapped HKU keyframes in a 0.1 m map, in the sensor frame, optionally through the
// veiling filter (counting the points it saw and removed).
Map veiling_map(const sensors::HkuSequence& seq, const CrmSettings& crm, bool filter, VeilingExperiment& r) {
    const sensors::LidarModel lidar;
    Map map(crm.map_at(0.1));
    Integrator integ(map, crm.integrator);
    for (std::size_t i = 0; i < kVeilingMapped; ++i) {
        const auto cloud = sensors::read_pcd(seq[i].scan_path);
        std::vector<double> body(cloud.xyz.begin(), cloud.xyz.end());
        // Sensor frame = body frame shifted by the extrinsic (R = I).
        for (std::size_t k = 0; k < body.size(); k += 3)
            for (int a = 0; a < 3; ++a) body[k + std::size_t(a)] -= sensors::HkuSequence::kLidarInBody[a];
        if (filter) {
            std::size_t removed = 0;
            body = sensors::remove_veiling_points(PointSpan(body.data(), body.size() / 3), {}, &removed);
            r.removed += removed;
            r.points += cloud.size();
        }
        Pose T = seq[i].T_world_body;
        T.t = seq[i].origin_world;
        sensors::integrate_scan(integ, PointSpan(body.data(), body.size() / 3), T, lidar);
    }
    return map;
}

}  // namespace

TumHeldOut run_tum_experiment(const ExperimentOptions& options) {
    RealDataOptions real;
    real.data_dir = experiment::data_dir(options, "tum");
    real.sets = {"tum"};
    real.crm = options.crm;
    return *run_real_data(real).tum;
}

std::string markdown(const TumHeldOut& r) {
    std::ostringstream md;
    md << "| frames mapped | held-out rays | ray consistency CRM | ray consistency OctoMap | ray consistency log-odds ramp |\n"
          "|---|---|---|---|---|\n| "
       << r.frames_mapped << " | " << r.consistency.held_out_rays << " | " << f4(r.consistency.crm) << " | "
       << f4(r.consistency.logodds) << " | " << f4(r.consistency.logodds_ramp) << " |\n";
    return md.str();
}

VeilingExperiment run_veiling_experiment(const ExperimentOptions& options) {
    const auto seq = sensors::HkuSequence::open(experiment::data_dir(options, "veiling") + "/lidar3d_hku1");
    const sensors::LidarModel lidar;
    VeilingExperiment r;
    r.keyframes_mapped = kVeilingMapped;
    const Map plain = veiling_map(seq, options.crm, false, r), filtered = veiling_map(seq, options.crm, true, r);
    const auto pv = view_of(plain), fv = view_of(filtered);
    // Held-out keyframes: the share of their rays that pass through a voxel either map calls occupied
    // (phantom obstacles), and ray consistency (crm.md §6).
    std::size_t frames = 0;
    for (std::size_t i = kVeilingMapped; i < kVeilingMapped + kVeilingHeld && i < seq.size(); ++i, ++frames) {
        const auto pts = seq.points_world(i);
        const PointSpan span(pts.xyz.data(), pts.size());
        r.ray_consistency_without += ray_consistency(*pv, span, seq[i].origin_world, lidar.max_range_m);
        r.ray_consistency_with += ray_consistency(*fv, span, seq[i].origin_world, lidar.max_range_m);
        r.contradicted_rays_without += ray_contradiction(*pv, span, seq[i].origin_world, lidar.max_range_m);
        r.contradicted_rays_with += ray_contradiction(*fv, span, seq[i].origin_world, lidar.max_range_m);
    }
    for (double* v : {&r.ray_consistency_without, &r.ray_consistency_with, &r.contradicted_rays_without, &r.contradicted_rays_with})
        *v /= double(frames);
    r.held_out_keyframes = frames;
    return r;
}

json to_json(const VeilingExperiment& r) {
    return {{"keyframes_mapped", r.keyframes_mapped}, {"points", r.points}, {"removed", r.removed},
            {"held_out_keyframes", r.held_out_keyframes}, {"ray_consistency_without", r.ray_consistency_without},
            {"ray_consistency_with", r.ray_consistency_with}, {"contradicted_rays_without", r.contradicted_rays_without},
            {"contradicted_rays_with", r.contradicted_rays_with}};
}

std::string markdown(const VeilingExperiment& r) {
    std::ostringstream md;
    md << "| keyframes mapped | points removed by the filter | held-out keyframes | held-out rays through an occupied voxel, "
          "without / with filter | ray consistency, without / with |\n|---|---|---|---|---|\n| "
       << r.keyframes_mapped << " | " << r.removed << " of " << r.points << " ("
       << f3(100.0 * double(r.removed) / double(r.points)) << " %) | " << r.held_out_keyframes << " | "
       << f4(r.contradicted_rays_without) << " / " << f4(r.contradicted_rays_with) << " | " << f4(r.ray_consistency_without)
       << " / " << f4(r.ray_consistency_with) << " |\n";
    return md.str();
}

}  // namespace eval
}  // namespace crmap
