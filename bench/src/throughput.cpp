// The benchmark's order of work: the keyframes and the bandwidth probe first, then every (voxel size,
// backend, configuration) run with its repeats, then the figures derived across runs (medians, ratios
// to OctoMap and to exact float32, agreement with exact float32).
#include "crmap/bench/throughput.h"

#include <tbb/task_arena.h>

#include <chrono>

#include "crmap/errors.h"
#include "hku_frames.h"
#include "machine.h"
#include "stats.h"
#include "crmap/bench/text.h"
#include "throughput_runs.h"

namespace crmap {
namespace bench {

using detail::CrmConfig;
using detail::RawRun;

namespace {

void say(const ThroughputOptions& opt, const std::string& text) {
    if (opt.progress) opt.progress(text);
}

// Every distinct (storage, tolerance) pair, storages outermost; throws ConfigError for an unknown storage,
// a tolerance MapOptions refuses or a repeat count out of [1, 100].
std::vector<CrmConfig> crm_configs(const ThroughputOptions& opt) {
    for (const std::string& st : opt.storages) storage_from_string(st);
    if (opt.repeats < 1 || opt.repeats > 100) throw ConfigError("bench: --repeats must be in [1, 100]");
    std::vector<CrmConfig> configs;
    for (const std::string& st : opt.storages)
        for (double t : opt.compact_tolerances) {
            MapOptions check;
            check.compact_tolerance = t;
            check.validate();
            bool seen = false;
            for (const CrmConfig& c : configs) seen = seen || (c.storage == st && c.tolerance == t);
            if (!seen) configs.push_back({st, t});
        }
    return configs;
}

// A configuration as the progress lines name it ("float32 τ=0.03"; nothing for OctoMap).
std::string config_label(const std::string& backend, const CrmConfig& c) {
    return backend == "octomap" ? "" : c.storage + (c.tolerance > 0 ? " τ=" + printf_string("%g", c.tolerance) : "");
}

// The repeats of every configuration of one (voxel size, backend), appended to `runs` in the order of
// `configs`: the first run of each keeps its map and figures, later ones add their times.
void run_configs(double s, const std::string& backend, const std::vector<CrmConfig>& configs,
                 const std::vector<WorldScan>& scans, const ThroughputOptions& opt, detail::PeakResident& resident,
                 std::vector<RawRun>& runs) {
    const std::size_t first = runs.size();
    // Each CRM configuration first maps the first keyframe, untimed, so that one-off costs are not counted
    // in its runs: an OpenCL driver compiles each kernel at its first launch (PoCL: about 2 s on this
    // project's 2-core machines with a cold kernel cache, which it then keeps across processes).
    if (backend != "octomap" && !scans.empty())
        for (const CrmConfig& c : configs) {
            say(opt, printf_string("  %.2f m  %-10s %-16s warm-up (first keyframe, untimed) ... ", s, backend.c_str(),
                                   config_label(backend, c).c_str()));
            const auto t0 = std::chrono::steady_clock::now();
            const RawRun w = detail::run_crm(backend, c, s, std::vector<WorldScan>(scans.begin(), scans.begin() + 1), opt);
            say(opt, w.ok ? printf_string("%.2f s\n", std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count())
                          : "skipped: " + w.note + "\n");
        }
    for (int rep = 0; rep < opt.repeats; ++rep)
        for (std::size_t q = 0; q < configs.size(); ++q) {
            // Rotated each repeat, so no configuration always runs first (or after the largest map).
            const std::size_t which = (q + std::size_t(rep)) % configs.size();
            const CrmConfig& c = configs[which];
            const std::string label = config_label(backend, c);
            say(opt, printf_string("  %.2f m  %-10s %-16s run %d ... ", s, backend.c_str(), label.c_str(), rep + 1));
            resident.start();
            RawRun r = backend == "octomap" ? detail::run_octomap(s, scans, opt) : detail::run_crm(backend, c, s, scans, opt);
            r.peak_rss_added_bytes = resident.added();
            if (r.ok)
                say(opt, printf_string("%.2f s, %.0f rays/s", r.seconds, double(r.rays) / r.seconds) +
                             (r.device_bytes_in + r.device_bytes_out > 0
                                  ? printf_string(", %.0f B/ray host <-> device", double(r.device_bytes_in + r.device_bytes_out) /
                                                                                       double(std::max<std::size_t>(1, r.rays)))
                                  : std::string()) +
                             (r.device_memory_bytes > 0
                                  ? printf_string(", %.1f MiB in device buffers", double(r.device_memory_bytes) / 1048576.0)
                                  : std::string()) +
                             "\n");
            else
                say(opt, "skipped: " + r.note + "\n");
            const double early_s = detail::early_seconds(r, opt.early_keyframes);
            if (rep == 0) {
                r.repeat_seconds = {r.seconds};
                r.repeat_belief_pass_s = {r.belief_pass_s};
                r.repeat_early_seconds = {early_s};
                runs.push_back(std::move(r));
            } else if (r.ok && runs[first + which].ok) {
                runs[first + which].repeat_seconds.push_back(r.seconds);
                runs[first + which].repeat_belief_pass_s.push_back(r.belief_pass_s);
                runs[first + which].repeat_early_seconds.push_back(early_s);
            }
        }
}

// A run's rays per second over its first `keyframes` keyframes, the median over its repeats (0: none).
double early_rays_per_s(const RawRun& r, std::size_t keyframes) {
    const double seconds = r.repeat_early_seconds.empty() ? 0.0 : detail::median(r.repeat_early_seconds);
    return seconds > 0 ? double(detail::early_rays(r, keyframes)) / seconds : 0.0;
}

// The figures of one run that need no other run.
ThroughputRun own_figures(const RawRun& r, double bandwidth_bytes_per_s, std::size_t early_keyframes) {
    ThroughputRun row;
    row.backend = r.backend;
    row.storage = r.storage;
    row.compact_tolerance = r.tolerance;
    row.voxel_size_m = r.voxel_size_m;
    row.ok = r.ok;
    row.note = r.note;
    if (!r.ok) return row;
    row.rays = r.rays;
    row.seconds_each_repeat = r.repeat_seconds;
    row.seconds = detail::median(r.repeat_seconds);
    row.rays_per_s = double(r.rays) / row.seconds;
    row.stored_voxels = r.voxels;
    row.map_bytes = r.map_bytes;
    if (r.peak_rss_added_bytes > 0) row.peak_rss_added_bytes = r.peak_rss_added_bytes;
    row.frame_s_median = detail::median(r.frame_s);
    row.frame_s_p95 = detail::percentile(r.frame_s, 0.95);
    row.frame_s_max = detail::percentile(r.frame_s, 1.0);
    if (early_keyframes > 0 && !r.frame_s.empty()) {
        row.early_keyframes = std::min(early_keyframes, r.frame_s.size());
        row.early_rays = detail::early_rays(r, early_keyframes);
        row.early_rays_per_s = early_rays_per_s(r, early_keyframes);
    }
    if (!row.crm()) return row;
    row.voxel_updates = r.voxel_updates;
    row.voxels_touched = r.voxels_touched;
    row.compact_voxels = r.compact_voxels;
    const double belief_pass_s = detail::median(r.repeat_belief_pass_s);
    row.belief_pass_voxels_per_s = belief_pass_s > 0 ? double(r.voxels_touched) / belief_pass_s : 0.0;
    // A belief update reads and writes its record once per touched voxel (N = 50: 2 × 200 B in
    // float32, 2 × 100 B in float16, 2 × 51 B in log8).
    const double record_bytes = r.storage == "float16" ? 100.0 : r.storage == "log8" ? 51.0 : 200.0;
    row.belief_pass_bandwidth_fraction = row.belief_pass_voxels_per_s * 2.0 * record_bytes / bandwidth_bytes_per_s;
    row.stages = r.stages;
    row.memory = r.usage;
    row.device_bytes_in = r.device_bytes_in;
    row.device_bytes_out = r.device_bytes_out;
    row.device_memory_bytes = r.device_memory_bytes;
    return row;
}

// The figures of run `r` against the OctoMap run and the exact float32 run of its voxel size (and
// backend), when they ran (the last such run where the voxel size is listed twice).
void relative_figures(const RawRun& r, const std::vector<RawRun>& runs, ThroughputRun& row) {
    const RawRun *octo = nullptr, *base = nullptr;
    for (const RawRun& o : runs) {
        if (o.backend == "octomap" && o.ok && o.voxel_size_m == r.voxel_size_m) octo = &o;
        if (o.backend == r.backend && o.storage == "float32" && o.tolerance == 0.0 && o.ok && o.voxel_size_m == r.voxel_size_m)
            base = &o;
    }
    const double octo_rays_per_s = octo ? double(octo->rays) / detail::median(octo->repeat_seconds) : 0.0;
    const double octo_bytes = octo ? double(octo->map_bytes) : 0.0;
    if (octo_rays_per_s > 0) row.ratio_to_octomap = row.rays_per_s / octo_rays_per_s;
    const double octo_early = octo ? early_rays_per_s(*octo, row.early_keyframes) : 0.0;
    if (row.early_keyframes > 0 && octo_early > 0) row.early_ratio_to_octomap = row.early_rays_per_s / octo_early;
    if (octo_bytes > 0) row.memory_ratio_to_octomap = double(r.map_bytes) / octo_bytes;
    if (octo && octo->peak_rss_added_bytes > 0 && r.peak_rss_added_bytes > 0)
        row.peak_rss_ratio_to_octomap = double(r.peak_rss_added_bytes) / double(octo->peak_rss_added_bytes);
    // Ratio to float32: the median over repeats of each repeat's ratio (the runs closest in time).
    if (base && base->repeat_seconds.size() == r.repeat_seconds.size()) {
        std::vector<double> ratios;
        for (std::size_t k = 0; k < r.repeat_seconds.size(); ++k)
            ratios.push_back(base->repeat_seconds[k] / r.repeat_seconds[k] * double(r.rays) / double(base->rays));
        row.ratio_to_exact_float32 = detail::median(ratios);
    }
    // The same rays into exact float32 CRM: every stored voxel compared (crmap stores the same voxels).
    if (!(r.storage == "float32" && r.tolerance == 0.0) && base && base->map && r.map)
        row.vs_exact_float32 = detail::compare_maps(*base->map, *r.map);
}

}  // namespace

ThroughputResult run_throughput(const ThroughputOptions& opt) {
    const auto scans = load_hku_scans(opt.hku_dir, opt.keyframes);
    ThroughputResult result;
    result.hku_dir = opt.hku_dir;
    result.keyframes = scans.size();
    for (const WorldScan& f : scans) result.points += f.points_world.size() / 3;
    result.max_range_m = opt.max_range_m;
    result.prior_mean = opt.prior_mean;
    result.threads = tbb::this_task_arena::max_concurrency();
    result.repeats = opt.repeats;
    say(opt, printf_string("crmap bench: %zu HKU keyframes, %zu points; max range %.0f m, %zu threads\n",
                                   result.keyframes, result.points, opt.max_range_m, std::size_t(result.threads)));
    say(opt, "measuring in-place read-modify-write bandwidth ... ");
    result.rmw_bandwidth_bytes_per_s = detail::rmw_bandwidth_bytes_per_s();
    say(opt, printf_string("%.2f GB/s\n", result.rmw_bandwidth_bytes_per_s / 1e9));

    const std::vector<CrmConfig> configs = crm_configs(opt);
    std::vector<RawRun> runs;
    detail::PeakResident resident;
    for (double s : opt.voxel_sizes_m)
        for (const std::string& b : opt.backends)
            run_configs(s, b, b == "octomap" ? std::vector<CrmConfig>{{"float32", 0.0}} : configs, scans, opt, resident, runs);
    for (const RawRun& r : runs) {
        result.runs.push_back(own_figures(r, result.rmw_bandwidth_bytes_per_s, opt.early_keyframes));
        if (r.ok) relative_figures(r, runs, result.runs.back());
    }
    result.process_peak_rss_bytes = resident.process_peak();
    return result;
}

}  // namespace bench
}  // namespace crmap
