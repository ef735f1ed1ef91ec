// The divergence study: the sequential map is the reference; each batch size rebuilds the map on the
// cpu backend from the same keyframes and is read back at the reference's voxel centres.
#include "crmap/bench/divergence.h"

#include <algorithm>
#include <cmath>
#include <nlohmann/json.hpp>
#include <sstream>

#include "crmap/integrator.h"
#include "crmap/sensors/lidar.h"
#include "hku_frames.h"
#include "crmap/bench/text.h"

namespace crmap {
namespace bench {

namespace {

// The sequential map's voxels: centres (packed xyz), mean, std and state (classified with `thresholds`).
struct Reference {
    std::vector<double> centres_xyz;
    std::vector<float> mean, std;
    std::vector<VoxelState> state;
};

Reference read_reference(const Map& map, const StateThresholds& thresholds) {
    Reference ref;
    map.for_each_voxel([&](const VoxelView& v) {
        const Vec3 c = map.center_of(v.index);
        ref.centres_xyz.insert(ref.centres_xyz.end(), {c.x, c.y, c.z});
        ref.mean.push_back(v.mean);
        ref.std.push_back(v.std);
        ref.state.push_back(map.classify(v.belief, v.std, thresholds));
    });
    return ref;
}

// The batched map `m` at the reference's voxels.
DivergenceBatch compare(const Map& m, const Reference& ref) {
    const std::size_t n = ref.mean.size();
    const PointSpan pts(ref.centres_xyz.data(), n);
    std::vector<float> mean(n), sd(n);
    std::vector<VoxelState> st(n);
    m.mean(pts, mean.data());
    m.std(pts, sd.data());
    m.state(pts, st.data());
    DivergenceBatch b;
    double sum_dm = 0;
    for (std::size_t k = 0; k < n; ++k) {
        const double dm = std::fabs(double(mean[k]) - double(ref.mean[k]));
        b.max_abs_delta_mean = std::max(b.max_abs_delta_mean, dm);
        sum_dm += dm;
        b.max_abs_delta_std = std::max(b.max_abs_delta_std, std::fabs(double(sd[k]) - double(ref.std[k])));
        b.voxels_state_differs += st[k] != ref.state[k];
    }
    b.mean_abs_delta_mean = sum_dm / double(n);
    b.voxels = m.num_voxels();
    return b;
}

}  // namespace

std::string batch_label(std::size_t rays_per_batch) {
    return rays_per_batch == 0 ? "whole keyframe" : std::to_string(rays_per_batch);
}

std::string batch_order(const DivergenceBatch& b) {
    if (b.rays_per_batch == 0 || b.rays_per_batch == 1) return "either";
    return b.interleaved ? "interleaved" : "input";
}

DivergenceResult run_divergence(const DivergenceOptions& opt) {
    const auto scans = load_hku_scans(opt.hku_dir, opt.keyframes);
    MapOptions mo;
    mo.voxel_size_m = opt.voxel_size_m;
    mo.prior_mean = opt.prior_mean;
    const sensors::LidarModel lidar = hku_lidar_model(opt.max_range_m, opt.sigma_m);
    // The map of every keyframe integrated with `backend` in batches of `per_batch` rays (0: a keyframe),
    // interleaved or in input order.
    auto build = [&](Backend backend, std::size_t per_batch, bool interleave, double* seconds) {
        Map map(mo);
        IntegratorOptions io;
        io.backend = backend;
        io.max_rays_per_batch = per_batch == 0 ? std::size_t(1) << 30 : per_batch;
        io.interleave_batches = interleave;
        Integrator integ(map, io);
        double t = 0;
        for (const WorldScan& f : scans)
            t += sensors::integrate_points(integ, PointSpan(f.points_world.data(), f.points_world.size() / 3), f.origin_world, lidar)
                     .seconds;
        *seconds = t;
        return map;
    };
    auto say = [&](const std::string& text) {
        if (opt.progress) opt.progress(text);
    };
    say(printf_string("crmap divergence: %zu HKU keyframes at %.2f m, batched (cpu) against sequential CRM\n",
                              scans.size(), opt.voxel_size_m));
    double t_seq = 0;
    const Reference ref = read_reference(build(Backend::Sequential, 1, false, &t_seq), mo.state);
    std::size_t rays = 0;
    for (const WorldScan& f : scans) rays += f.points_world.size() / 3;
    DivergenceResult result;
    result.keyframes = scans.size();
    result.voxel_size_m = opt.voxel_size_m;
    result.voxels = ref.mean.size();
    result.sequential_rays_per_s = double(rays) / t_seq;
    for (std::size_t per_batch : opt.batches) {
        // One ray per batch, or a keyframe per batch, is the same in either order.
        const bool both = per_batch != 0 && per_batch != 1;
        for (bool interleave : {true, false}) {
            if (!interleave && !both) continue;
            double t = 0;
            DivergenceBatch b = compare(build(Backend::Cpu, per_batch, interleave, &t), ref);
            b.rays_per_batch = per_batch;
            b.interleaved = interleave && both;
            b.cpu_rays_per_s = double(rays) / t;
            result.batches.push_back(b);
            say(printf_string("  batch %-15s %s done\n", batch_label(per_batch).c_str(), batch_order(b).c_str()));
        }
    }
    return result;
}

nlohmann::json to_json(const DivergenceResult& result) {
    nlohmann::json j{{"keyframes", result.keyframes}, {"voxel_size_m", result.voxel_size_m}, {"voxels", result.voxels},
                     {"sequential_rays_per_s", result.sequential_rays_per_s}};
    const double n = double(result.voxels);
    for (const DivergenceBatch& b : result.batches)
        j["batches"].push_back({{"rays_per_batch", batch_label(b.rays_per_batch)}, {"batch_order", batch_order(b)},
                                {"max_abs_dmean", b.max_abs_delta_mean},
                                {"mean_abs_dmean", b.mean_abs_delta_mean}, {"max_abs_dstd", b.max_abs_delta_std},
                                {"state_differs_fraction", double(b.voxels_state_differs) / n},
                                {"cpu_rays_per_s", b.cpu_rays_per_s}, {"voxels", b.voxels}});
    return j;
}

std::string markdown_table(const DivergenceResult& result) {
    std::ostringstream md;
    md << "| rays per batch | batch order | max abs Δ mean | mean abs Δ mean | max abs Δ std | voxels whose state differs | rays/s (cpu) |\n"
       << "|---|---|---|---|---|---|---|\n";
    const double n = double(result.voxels);
    for (const DivergenceBatch& b : result.batches)
        md << "| " << batch_label(b.rays_per_batch) << " | " << batch_order(b) << " | " << printf_string("%.3g", b.max_abs_delta_mean) << " | "
           << printf_string("%.3g", b.mean_abs_delta_mean) << " | " << printf_string("%.3g", b.max_abs_delta_std) << " | "
           << printf_string("%.4f %%", 100.0 * double(b.voxels_state_differs) / n) << " | "
           << printf_string("%.0f", b.cpu_rays_per_s) << " |\n";
    return md.str();
}

}  // namespace bench
}  // namespace crmap
