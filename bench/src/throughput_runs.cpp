#include "throughput_runs.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <numeric>

#include "crmap/errors.h"
#include "crmap/integrator.h"
#include "crmap/sensors/lidar.h"
#include "stats.h"

#if CRMAP_HAVE_OCTOMAP
#include <octomap/OcTree.h>
#endif

namespace crmap {
namespace bench {
namespace detail {

namespace {

void record_totals(const IntegrationStats& total, const Map& map, RawRun& r) {
    r.ok = true;
    r.rays = total.rays;
    r.voxel_updates = total.voxel_updates;
    r.voxels_touched = total.voxels_touched;
    r.seconds = total.seconds;
    r.belief_pass_s = total.belief_pass_s;
    r.device_bytes_in = total.device_bytes_in;
    r.device_bytes_out = total.device_bytes_out;
    r.voxels = map.num_voxels();
    r.compact_voxels = map.num_compact_voxels();
    r.map_bytes = map.memory_bytes();
    r.usage = map.memory_usage();
    r.stages = {total.traverse_s, total.allocate_s, total.bucket_s, total.ray_pass_s, total.belief_pass_s};
}

}  // namespace

RawRun run_crm(const std::string& backend, const CrmConfig& config, double s, const std::vector<WorldScan>& scans,
               const ThroughputOptions& opt) {
    RawRun r;
    r.backend = backend;
    r.storage = config.storage;
    r.tolerance = config.tolerance;
    r.voxel_size_m = s;
    MapOptions mo;
    mo.voxel_size_m = s;
    mo.prior_mean = opt.prior_mean;
    mo.storage = storage_from_string(config.storage);
    mo.compact_tolerance = config.tolerance;
    const sensors::LidarModel lidar = hku_lidar_model(opt.max_range_m, opt.sigma_m);
    r.map = std::make_shared<Map>(mo);
    IntegratorOptions io;
    io.backend = backend_from_string(backend);
    io.max_rays_per_batch = opt.max_rays_per_batch;
    io.interleave_batches = opt.interleave_batches;
    std::unique_ptr<Integrator> integ;
    try {
        integ = std::make_unique<Integrator>(*r.map, io);
    } catch (const BackendError& e) {
        r.note = e.what();
        return r;
    }
    if (backend == "opencl") r.note = integ->device_name();
    IntegrationStats total;
    for (const WorldScan& f : scans) {
        const auto st = sensors::integrate_points(*integ, PointSpan(f.points_world.data(), f.points_world.size() / 3),
                                                  f.origin_world, lidar);
        r.frame_s.push_back(st.seconds);
        r.frame_rays.push_back(st.rays);
        total += st;
    }
    record_totals(total, *r.map, r);
    r.device_memory_bytes = integ->device_memory_bytes();
    return r;
}

RawRun run_octomap(double s, const std::vector<WorldScan>& scans, const ThroughputOptions& opt) {
    RawRun r;
    r.backend = "octomap";
    r.voxel_size_m = s;
#if CRMAP_HAVE_OCTOMAP
    using Clock = std::chrono::steady_clock;
    octomap::OcTree tree(s);
    for (const WorldScan& f : scans) {
        octomap::Pointcloud cloud;
        cloud.reserve(f.points_world.size() / 3);
        for (std::size_t k = 0; k + 2 < f.points_world.size(); k += 3)
            cloud.push_back(f.points_world[k], f.points_world[k + 1], f.points_world[k + 2]);
        const octomap::point3d origin(float(f.origin_world.x), float(f.origin_world.y), float(f.origin_world.z));
        const auto t = Clock::now();
        tree.insertPointCloud(cloud, origin, opt.max_range_m);
        r.frame_s.push_back(std::chrono::duration<double>(Clock::now() - t).count());
        r.seconds += r.frame_s.back();
        r.frame_rays.push_back(cloud.size());
        r.rays += cloud.size();
    }
    r.ok = true;
    r.voxels = tree.getNumLeafNodes();
    r.map_bytes = tree.memoryUsage();
    r.note = "OctoMap " + std::string("1.9.7 insertPointCloud, default sensor model");
#else
    (void)s;
    (void)scans;
    (void)opt;
    r.note = "built without OctoMap (liboctomap-dev)";
#endif
    return r;
}

double early_seconds(const RawRun& run, std::size_t keyframes) {
    const std::size_t n = std::min(keyframes, run.frame_s.size());
    return std::accumulate(run.frame_s.begin(), run.frame_s.begin() + std::ptrdiff_t(n), 0.0);
}

std::size_t early_rays(const RawRun& run, std::size_t keyframes) {
    const std::size_t n = std::min(keyframes, run.frame_rays.size());
    return std::accumulate(run.frame_rays.begin(), run.frame_rays.begin() + std::ptrdiff_t(n), std::size_t(0));
}

Agreement compare_maps(const Map& a, const Map& b) {
    std::vector<double> xyz;
    std::vector<float> mean_a, std_a;
    a.for_each_voxel([&](const VoxelView& v) {
        const Vec3 c = a.center_of(v.index);
        xyz.insert(xyz.end(), {c.x, c.y, c.z});
        mean_a.push_back(v.mean);
        std_a.push_back(v.std);
    });
    const std::size_t n = mean_a.size();
    std::vector<float> mean_b(n), std_b(n);
    std::vector<VoxelState> sa(n), sb(n);
    const PointSpan pts(xyz.data(), n);
    b.mean(pts, mean_b.data());
    b.std(pts, std_b.data());
    a.state(pts, sa.data());
    b.state(pts, sb.data());
    Agreement g;
    g.voxels = n;
    std::vector<double> dms(n), dss(n);
    for (std::size_t k = 0; k < n; ++k) {
        dms[k] = std::fabs(double(mean_a[k]) - mean_b[k]);
        dss[k] = std::fabs(double(std_a[k]) - std_b[k]);
        g.max_abs_delta_mean = std::max(g.max_abs_delta_mean, dms[k]);
        g.max_abs_delta_std = std::max(g.max_abs_delta_std, dss[k]);
        g.voxels_delta_mean_over_2e3 += dms[k] > 2e-3;
        g.voxels_state_identical += sa[k] == sb[k];
    }
    g.p999_abs_delta_mean = percentile(dms, 0.999);
    g.p999_abs_delta_std = percentile(dss, 0.999);
    return g;
}

}  // namespace detail
}  // namespace bench
}  // namespace crmap
