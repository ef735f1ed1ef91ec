#include "bench.h"

#include <tbb/parallel_for.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <memory>
#include <nlohmann/json.hpp>
#include <sstream>

#include "common.h"
#include "crmap/errors.h"
#include "crmap/integrator.h"
#include "crmap/map.h"
#include "crmap/sensors/lidar.h"

#if CRMAP_HAVE_OCTOMAP
#include <octomap/OcTree.h>
#endif

namespace crmap_cli {

namespace {

double median(std::vector<double> v) {
    if (v.empty()) return 0.0;
    std::sort(v.begin(), v.end());
    return v[v.size() / 2];
}

double percentile(std::vector<double> v, double q) {
    if (v.empty()) return 0.0;
    std::sort(v.begin(), v.end());
    return v[std::min(v.size() - 1, std::size_t(q * double(v.size())))];
}

// In-place read-modify-write bandwidth of this machine (all threads), the bound of the belief pass:
// best of 5 passes of x = x·a + b over 512 MiB, counting the bytes read and written.
double rmw_bandwidth_bytes_per_s() {
    const std::size_t n = (std::size_t(512) << 20) / sizeof(float);
    std::unique_ptr<float[]> x(new float[n]);
    tbb::parallel_for(std::size_t(0), n, std::size_t(1) << 16, [&](std::size_t i0) {
        for (std::size_t i = i0; i < std::min(n, i0 + (std::size_t(1) << 16)); ++i) x[i] = 1.0f;
    });
    double best = 1e30;
    for (int rep = 0; rep < 5; ++rep) {
        const auto t = Clock::now();
        tbb::parallel_for(tbb::blocked_range<std::size_t>(0, n, std::size_t(1) << 16), [&](const tbb::blocked_range<std::size_t>& r) {
            for (std::size_t i = r.begin(); i < r.end(); ++i) x[i] = x[i] * 0.999f + 0.001f;
        });
        best = std::min(best, seconds_since(t));
    }
    volatile float sink = x[n / 2];
    (void)sink;
    return 2.0 * double(n) * sizeof(float) / best;
}

struct RunResult {
    std::string backend;
    std::string storage = "float32";
    double tolerance = 0.0;           // MapOptions::compact_tolerance
    std::shared_ptr<crmap::Map> map;  // kept for the comparison with exact float32
    double voxel_size_m = 0;
    bool ok = false;
    std::string note;
    std::size_t rays = 0, voxel_updates = 0, voxels = 0, voxels_touched = 0, compact_voxels = 0;
    double seconds = 0, belief_pass_s = 0;
    std::uint64_t map_bytes = 0;
    crmap::MemoryUsage usage;  // crmap runs: map_bytes by part
    std::vector<double> frame_s;
    nlohmann::json stages;
    // Every repeat's integration and belief-pass time (the first run's are seconds, belief_pass_s).
    std::vector<double> repeat_seconds, repeat_belief_pass_s;
};

// One CRM configuration of the bench: a belief storage and a lean-tier tolerance.
struct Config {
    std::string storage;
    double tolerance;
    bool exact_float32() const { return storage == "float32" && tolerance == 0.0; }
};

RunResult run_crmap(const std::string& backend, const Config& config, double s, const std::vector<Frame>& frames,
                    const BenchOptions& opt) {
    RunResult r;
    r.backend = backend;
    r.storage = config.storage;
    r.tolerance = config.tolerance;
    r.voxel_size_m = s;
    crmap::MapOptions mo;
    mo.voxel_size_m = s;
    mo.prior_mean = opt.prior_mean;
    mo.storage = crmap::storage_from_string(config.storage);
    mo.compact_tolerance = config.tolerance;
    crmap::sensors::LidarModel lidar;
    lidar.max_range_m = opt.max_range_m;
    lidar.sigma_m = opt.sigma_m;
    {
        r.map = std::make_shared<crmap::Map>(mo);
        crmap::Map& map = *r.map;
        crmap::IntegratorOptions io;
        io.backend = crmap::backend_from_string(backend);
        io.max_rays_per_batch = opt.max_rays_per_batch;
        std::unique_ptr<crmap::Integrator> integ;
        try {
            integ = std::make_unique<crmap::Integrator>(map, io);
        } catch (const crmap::BackendError& e) {
            r.note = e.what();
            return r;
        }
        if (backend == "opencl") r.note = integ->device_name();
        crmap::IntegrationStats total;
        for (const Frame& f : frames) {
            const auto st = crmap::sensors::integrate_points(
                *integ, crmap::PointSpan(f.points_world.data(), f.points_world.size() / 3), f.origin_world, lidar);
            r.frame_s.push_back(st.seconds);
            total += st;
        }
        r.ok = true;
        r.rays = total.rays;
        r.voxel_updates = total.voxel_updates;
        r.voxels_touched = total.voxels_touched;
        r.seconds = total.seconds;
        r.belief_pass_s = total.belief_pass_s;
        r.voxels = map.num_voxels();
        r.compact_voxels = map.num_compact_voxels();
        r.map_bytes = map.memory_bytes();
        r.usage = map.memory_usage();
        r.stages = {{"traverse_s", total.traverse_s}, {"allocate_s", total.allocate_s}, {"bucket_s", total.bucket_s},
                    {"ray_pass_s", total.ray_pass_s}, {"belief_pass_s", total.belief_pass_s}};
    }
    return r;
}

RunResult run_octomap(double s, const std::vector<Frame>& frames, const BenchOptions& opt) {
    RunResult r;
    r.backend = "octomap";
    r.voxel_size_m = s;
#if CRMAP_HAVE_OCTOMAP
    {
        octomap::OcTree tree(s);
        for (const Frame& f : frames) {
            octomap::Pointcloud cloud;
            cloud.reserve(f.points_world.size() / 3);
            for (std::size_t k = 0; k + 2 < f.points_world.size(); k += 3)
                cloud.push_back(f.points_world[k], f.points_world[k + 1], f.points_world[k + 2]);
            const octomap::point3d origin(float(f.origin_world.x), float(f.origin_world.y), float(f.origin_world.z));
            const auto t = Clock::now();
            tree.insertPointCloud(cloud, origin, opt.max_range_m);
            r.frame_s.push_back(seconds_since(t));
            r.seconds += r.frame_s.back();
            r.rays += cloud.size();
        }
        r.ok = true;
        r.voxels = tree.getNumLeafNodes();
        r.map_bytes = tree.memoryUsage();
        r.note = "OctoMap " + std::string("1.9.7 insertPointCloud, default sensor model");
    }
#else
    (void)s;
    (void)frames;
    (void)opt;
    r.note = "built without OctoMap (liboctomap-dev)";
#endif
    return r;
}

std::string fmt(const char* f, double v) {
    char b[64];
    std::snprintf(b, sizeof b, f, v);
    return b;
}

// The HKU keyframes both commands measure on; throws IoError naming the folder when they are absent.
std::vector<Frame> hku_frames(const std::string& data_option, int keyframes, std::string* hku_dir) {
    *hku_dir = resolve_data_dir(data_option) + "/lidar3d_hku1";
    if (!is_dir(*hku_dir)) throw crmap::IoError("no HKU data at " + *hku_dir + " (set CRMAP_DATA or --data)");
    return load_hku_frames(*hku_dir, keyframes);
}

}  // namespace

int run_bench(const BenchOptions& opt) {
    std::string hku_dir;
    const auto frames = hku_frames(opt.data_dir, opt.keyframes, &hku_dir);
    std::size_t points = 0;
    for (const Frame& f : frames) points += f.points_world.size() / 3;
    std::printf("crmap bench: %zu HKU keyframes, %zu points; max range %.0f m, %zu threads\n", frames.size(), points,
                opt.max_range_m, std::size_t(tbb::this_task_arena::max_concurrency()));
    std::printf("measuring in-place read-modify-write bandwidth ... ");
    std::fflush(stdout);
    const double bandwidth = rmw_bandwidth_bytes_per_s();
    std::printf("%.2f GB/s\n", bandwidth / 1e9);

    for (const std::string& st : opt.storages) crmap::storage_from_string(st);
    if (opt.repeats < 1 || opt.repeats > 100) throw crmap::ConfigError("bench: --repeats must be in [1, 100]");
    std::vector<Config> crmap_configs;
    for (const std::string& st : opt.storages)
        for (double t : opt.compact_tolerances) {
            crmap::MapOptions check;
            check.compact_tolerance = t;
            check.validate();
            bool seen = false;
            for (const Config& c : crmap_configs) seen = seen || (c.storage == st && c.tolerance == t);
            if (!seen) crmap_configs.push_back({st, t});
        }
    std::vector<RunResult> results;
    for (double s : opt.voxel_sizes_m)
        for (const std::string& b : opt.backends) {
            const std::vector<Config> configs = b == "octomap" ? std::vector<Config>{{"float32", 0.0}} : crmap_configs;
            const std::size_t first = results.size();
            for (int rep = 0; rep < opt.repeats; ++rep)
                for (std::size_t q = 0; q < configs.size(); ++q) {
                    // Rotated each repeat, so no configuration always runs first (or after the largest map).
                    const std::size_t which = (q + std::size_t(rep)) % configs.size();
                    const Config& c = configs[which];
                    const std::string label = b == "octomap" ? "" : c.storage + (c.tolerance > 0 ? " τ=" + fmt("%g", c.tolerance) : "");
                    std::printf("  %.2f m  %-10s %-16s run %d ... ", s, b.c_str(), label.c_str(), rep + 1);
                    std::fflush(stdout);
                    RunResult r = b == "octomap" ? run_octomap(s, frames, opt) : run_crmap(b, c, s, frames, opt);
                    if (r.ok)
                        std::printf("%.2f s, %.0f rays/s\n", r.seconds, double(r.rays) / r.seconds);
                    else
                        std::printf("skipped: %s\n", r.note.c_str());
                    if (rep == 0) {
                        r.repeat_seconds = {r.seconds};
                        r.repeat_belief_pass_s = {r.belief_pass_s};
                        results.push_back(std::move(r));
                    } else if (r.ok && results[first + which].ok) {  // the first run's map and figures stay
                        results[first + which].repeat_seconds.push_back(r.seconds);
                        results[first + which].repeat_belief_pass_s.push_back(r.belief_pass_s);
                    }
                }
        }

    nlohmann::json j;
    j["data"] = hku_dir;
    j["keyframes"] = frames.size();
    j["points"] = points;
    j["max_range_m"] = opt.max_range_m;
    j["prior_mean"] = opt.prior_mean;  // 0: from the mean free path of MapOptions
    j["threads"] = tbb::this_task_arena::max_concurrency();
    j["rmw_bandwidth_bytes_per_s"] = bandwidth;
    j["repeats"] = opt.repeats;
    std::ostringstream md;
    md << "| voxel | backend | storage | tier τ | rays/s | × OctoMap | × exact float32 | voxel updates/s | K2 voxels/s | K2 % of RMW bandwidth | keyframe "
          "latency median / p95 / max (ms) | stored voxels | compact | map memory | bytes/voxel | × OctoMap memory | index + beliefs + caches + compact |\n"
       << "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|\n";
    std::ostringstream agreement;
    agreement << "| voxel | backend | storage | tier τ | max abs Δ mean | max abs Δ std | 99.9 % of voxels: abs Δ mean / std within | "
                 "voxels with abs Δ mean > 2e-3 | state identical |\n|---|---|---|---|---|---|---|---|---|\n";
    bool any_agreement = false;
    for (const RunResult& r : results) {
        nlohmann::json e{{"backend", r.backend}, {"storage", r.storage}, {"compact_tolerance", r.tolerance},
                         {"voxel_size_m", r.voxel_size_m}, {"ok", r.ok}, {"note", r.note}};
        if (!r.ok) {
            j["runs"].push_back(e);
            md << "| " << r.voxel_size_m << " m | " << r.backend << " | " << r.storage << " | " << r.tolerance << " | not run: " << r.note
               << " ||||||||||||||\n";
            continue;
        }
        double octo = 0, octo_bytes = 0;
        const RunResult* base = nullptr;
        for (const RunResult& o : results) {
            if (o.backend == "octomap" && o.ok && o.voxel_size_m == r.voxel_size_m) {
                octo = double(o.rays) / median(o.repeat_seconds);
                octo_bytes = double(o.map_bytes);
            }
            if (o.backend == r.backend && o.storage == "float32" && o.tolerance == 0.0 && o.ok && o.voxel_size_m == r.voxel_size_m)
                base = &o;
        }
        // Ratio to float32: the median over repeats of each repeat's ratio (the runs closest in time).
        double to_f32 = 0.0;
        if (base && base->repeat_seconds.size() == r.repeat_seconds.size()) {
            std::vector<double> ratios;
            for (std::size_t k = 0; k < r.repeat_seconds.size(); ++k)
                ratios.push_back(base->repeat_seconds[k] / r.repeat_seconds[k] * double(r.rays) / double(base->rays));
            to_f32 = median(ratios);
        }
        if (!(r.storage == "float32" && r.tolerance == 0.0) && base && base->map && r.map) {
            // The same rays into exact float32 CRM: every stored voxel compared (crmap stores the same voxels).
            const crmap::Map &a = *base->map, &b = *r.map;
            double max_dm = 0, max_ds = 0;
            std::size_t over = 0, same_state = 0, n = 0;
            std::vector<double> xyz;
            std::vector<float> mean_a, std_a;
            a.for_each_voxel([&](const crmap::VoxelView& v) {
                const crmap::Vec3 c = a.center_of(v.index);
                xyz.insert(xyz.end(), {c.x, c.y, c.z});
                mean_a.push_back(v.mean);
                std_a.push_back(v.std);
            });
            n = mean_a.size();
            std::vector<float> mean_b(n), std_b(n);
            std::vector<crmap::VoxelState> sa(n), sb(n);
            const crmap::PointSpan pts(xyz.data(), n);
            b.mean(pts, mean_b.data());
            b.std(pts, std_b.data());
            a.state(pts, sa.data());
            b.state(pts, sb.data());
            std::vector<double> dms(n), dss(n);
            for (std::size_t k = 0; k < n; ++k) {
                const double dm = std::fabs(double(mean_a[k]) - mean_b[k]);
                dms[k] = dm;
                dss[k] = std::fabs(double(std_a[k]) - std_b[k]);
                max_dm = std::max(max_dm, dm);
                max_ds = std::max(max_ds, dss[k]);
                over += dm > 2e-3;
                same_state += sa[k] == sb[k];
            }
            const double q_dm = percentile(dms, 0.999), q_ds = percentile(dss, 0.999);
            e["vs_exact_float32"] = {{"voxels", n}, {"max_abs_delta_mean", max_dm}, {"max_abs_delta_std", max_ds},
                               {"p999_abs_delta_mean", q_dm}, {"p999_abs_delta_std", q_ds},
                               {"voxels_delta_mean_over_2e-3", over}, {"state_identical_fraction", double(same_state) / double(std::max<std::size_t>(1, n))}};
            agreement << "| " << r.voxel_size_m << " m | " << r.backend << " | " << r.storage << " | " << r.tolerance << " | " << fmt("%.3g", max_dm) << " | "
                      << fmt("%.3g", max_ds) << " | " << fmt("%.2g", q_dm) << " / " << fmt("%.2g", q_ds) << " | " << over << " of " << grouped(n) << " | "
                      << fmt("%.4f %%", 100.0 * double(same_state) / double(std::max<std::size_t>(1, n))) << " |\n";
            any_agreement = true;
        }
        const double rays_per_s = double(r.rays) / median(r.repeat_seconds);
        const bool crmap_run = r.backend != "octomap";
        const double belief_pass_s = median(r.repeat_belief_pass_s);
        const double k2_vox_per_s = crmap_run && belief_pass_s > 0 ? double(r.voxels_touched) / belief_pass_s : 0.0;
        // A belief update reads and writes its record once per touched voxel (N = 50: 2 × 200 B in
        // float32, 2 × 100 B in float16, 2 × 51 B in log8).
        const double record_bytes = r.storage == "float16" ? 100.0 : r.storage == "log8" ? 51.0 : 200.0;
        const double k2_fraction = k2_vox_per_s * 2.0 * record_bytes / bandwidth;
        const double per_voxel = 1.0 / double(std::max<std::size_t>(1, r.voxels));
        e.update({{"rays", r.rays}, {"seconds", median(r.repeat_seconds)}, {"seconds_each_repeat", r.repeat_seconds},
                  {"rays_per_s", rays_per_s},
                  {"ratio_to_octomap", octo > 0 ? rays_per_s / octo : 0.0}, {"stored_voxels", r.voxels},
                  {"map_bytes", r.map_bytes}, {"bytes_per_voxel", double(r.map_bytes) / double(std::max<std::size_t>(1, r.voxels))},
                  {"memory_ratio_to_octomap", octo_bytes > 0 ? double(r.map_bytes) / octo_bytes : 0.0},
                  {"frame_s_median", median(r.frame_s)},
                  {"frame_s_p95", percentile(r.frame_s, 0.95)}, {"frame_s_max", percentile(r.frame_s, 1.0)}});
        if (crmap_run)
            e.update({{"voxel_updates", r.voxel_updates}, {"voxel_updates_per_s", double(r.voxel_updates) / median(r.repeat_seconds)},
                      {"voxels_touched", r.voxels_touched}, {"belief_pass_voxels_per_s", k2_vox_per_s},
                      {"compact_voxels", r.compact_voxels},
                      {"compact_fraction", double(r.compact_voxels) / double(std::max<std::size_t>(1, r.voxels))},
                      {"belief_pass_bandwidth_fraction", k2_fraction}, {"stages", r.stages},
                      {"memory", {{"index_bytes", r.usage.index_bytes}, {"belief_bytes", r.usage.belief_bytes},
                                  {"cache_bytes", r.usage.cache_bytes}, {"compact_bytes", r.usage.compact_bytes},
                                  {"other_bytes", r.usage.other_bytes}}}});
        e["ratio_to_exact_float32"] = to_f32;
        j["runs"].push_back(e);
        md << "| " << r.voxel_size_m << " m | " << r.backend << (r.backend == "opencl" ? " (PoCL)" : "") << " | "
           << (crmap_run ? r.storage : "–") << " | " << (crmap_run ? fmt("%g", r.tolerance) : "–") << " | " << fmt("%.0f", rays_per_s) << " | "
           << (octo > 0 ? fmt("%.1f", rays_per_s / octo) : "–") << " | "
           << (crmap_run && to_f32 > 0 ? fmt("%.2f", to_f32) : "–") << " | "
           << (crmap_run ? fmt("%.2f M", double(r.voxel_updates) / median(r.repeat_seconds) / 1e6) : "–") << " | "
           << (crmap_run ? fmt("%.2f M", k2_vox_per_s / 1e6) : "–") << " | "
           << (crmap_run ? fmt("%.0f %%", 100.0 * k2_fraction) : "–") << " | "
           << fmt("%.0f", 1e3 * median(r.frame_s)) << " / " << fmt("%.0f", 1e3 * percentile(r.frame_s, 0.95)) << " / "
           << fmt("%.0f", 1e3 * percentile(r.frame_s, 1.0)) << " | " << grouped(r.voxels) << " | "
           << (crmap_run ? fmt("%.1f %%", 100.0 * double(r.compact_voxels) * per_voxel) : "–") << " | "
           << human_bytes(double(r.map_bytes)) << " | "
           << fmt("%.0f", double(r.map_bytes) * per_voxel) << " | "
           << (octo_bytes > 0 ? fmt("%.2f", double(r.map_bytes) / octo_bytes) : "–") << " | "
           << (crmap_run ? fmt("%.1f", double(r.usage.index_bytes) * per_voxel) + " + " +
                               fmt("%.1f", double(r.usage.belief_bytes) * per_voxel) + " + " +
                               fmt("%.1f", double(r.usage.cache_bytes) * per_voxel) + " + " +
                               fmt("%.1f", double(r.usage.compact_bytes) * per_voxel)
                         : std::string("–"))
           << " |\n";
    }
    if (opt.repeats > 1)
        md << "\nSpeeds are medians of " << opt.repeats << " runs each (storages in a rotated order; × float32: the median of "
           << "each run's ratio); latencies, memory and agreement are the first run's.\n";
    if (any_agreement) md << "\nAgainst exact CRM in float32 storage (τ = 0), same backend and rays:\n\n" << agreement.str();
    j["process_peak_rss_bytes"] = peak_resident_bytes();
    md << "\nProcess peak resident memory over the whole run: " << human_bytes(double(peak_resident_bytes())) << ".\n";
    std::printf("\n%s", md.str().c_str());
    if (!opt.json_path.empty()) write_file_atomic(opt.json_path, j.dump(2) + "\n");
    if (!opt.markdown_path.empty()) write_file_atomic(opt.markdown_path, md.str());
    return 0;
}

int run_divergence(const DivergenceOptions& opt) {
    std::string hku_dir;
    const auto frames = hku_frames(opt.data_dir, opt.keyframes, &hku_dir);
    crmap::MapOptions mo;
    mo.voxel_size_m = opt.voxel_size_m;
    mo.prior_mean = opt.prior_mean;
    crmap::sensors::LidarModel lidar;
    lidar.max_range_m = opt.max_range_m;
    lidar.sigma_m = opt.sigma_m;
    auto build = [&](crmap::Backend b, std::size_t per_batch, double* seconds) {
        crmap::Map map(mo);
        crmap::IntegratorOptions io;
        io.backend = b;
        io.max_rays_per_batch = per_batch == 0 ? std::size_t(1) << 30 : per_batch;
        crmap::Integrator integ(map, io);
        double t = 0;
        for (const Frame& f : frames)
            t += crmap::sensors::integrate_points(integ, crmap::PointSpan(f.points_world.data(), f.points_world.size() / 3),
                                                  f.origin_world, lidar)
                     .seconds;
        if (seconds) *seconds = t;
        return map;
    };
    std::printf("crmap divergence: %zu HKU keyframes at %.2f m, batched (cpu) against sequential CRM\n", frames.size(),
                opt.voxel_size_m);
    double t_seq = 0;
    const crmap::Map reference = build(crmap::Backend::Sequential, 1, &t_seq);
    std::vector<double> pts;
    std::vector<float> ref_mean, ref_std;
    std::vector<crmap::VoxelState> ref_state;
    reference.for_each_voxel([&](const crmap::VoxelView& v) {
        const crmap::Vec3 c = reference.center_of(v.index);
        pts.insert(pts.end(), {c.x, c.y, c.z});
        ref_mean.push_back(v.mean);
        ref_std.push_back(v.std);
        ref_state.push_back(reference.classify(v.belief, v.std, mo.state));
    });
    const std::size_t n = ref_mean.size();
    nlohmann::json j{{"keyframes", frames.size()}, {"voxel_size_m", opt.voxel_size_m}, {"voxels", n},
                     {"sequential_rays_per_s", 0.0}};
    std::ostringstream md;
    md << "| rays per batch | max abs Δ mean | mean abs Δ mean | max abs Δ std | voxels whose state differs | rays/s (cpu) |\n"
       << "|---|---|---|---|---|---|\n";
    std::size_t rays = 0;
    for (const Frame& f : frames) rays += f.points_world.size() / 3;
    j["sequential_rays_per_s"] = double(rays) / t_seq;
    for (std::size_t per_batch : opt.batches) {
        double t = 0;
        const crmap::Map m = build(crmap::Backend::Cpu, per_batch, &t);
        std::vector<float> mean(n), sd(n);
        std::vector<crmap::VoxelState> st(n);
        m.mean(crmap::PointSpan(pts.data(), n), mean.data());
        m.std(crmap::PointSpan(pts.data(), n), sd.data());
        m.state(crmap::PointSpan(pts.data(), n), st.data());
        double max_dm = 0, sum_dm = 0, max_ds = 0;
        std::size_t differ = 0;
        for (std::size_t k = 0; k < n; ++k) {
            const double dm = std::fabs(double(mean[k]) - double(ref_mean[k]));
            max_dm = std::max(max_dm, dm);
            sum_dm += dm;
            max_ds = std::max(max_ds, std::fabs(double(sd[k]) - double(ref_std[k])));
            differ += st[k] != ref_state[k];
        }
        const std::string label = per_batch == 0 ? "whole keyframe" : std::to_string(per_batch);
        j["batches"].push_back({{"rays_per_batch", label}, {"max_abs_dmean", max_dm}, {"mean_abs_dmean", sum_dm / double(n)},
                                {"max_abs_dstd", max_ds}, {"state_differs_fraction", double(differ) / double(n)},
                                {"cpu_rays_per_s", double(rays) / t}, {"voxels", m.num_voxels()}});
        md << "| " << label << " | " << fmt("%.3g", max_dm) << " | " << fmt("%.3g", sum_dm / double(n)) << " | "
           << fmt("%.3g", max_ds) << " | " << fmt("%.4f %%", 100.0 * double(differ) / double(n)) << " | "
           << fmt("%.0f", double(rays) / t) << " |\n";
        std::printf("  batch %-15s done\n", label.c_str());
        std::fflush(stdout);
    }
    std::printf("\n%zu voxels, sequential %.0f rays/s\n\n%s", n, double(rays) / t_seq, md.str().c_str());
    if (!opt.json_path.empty()) write_file_atomic(opt.json_path, j.dump(2) + "\n");
    return 0;
}

}  // namespace crmap_cli
