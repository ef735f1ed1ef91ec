// The benchmark's result as JSON and as markdown tables: the formats `crmap bench` writes.
#include <algorithm>
#include <nlohmann/json.hpp>
#include <sstream>

#include "crmap/bench/throughput.h"
#include "crmap/bench/text.h"

namespace crmap {
namespace bench {


namespace {

double per(std::size_t count) { return 1.0 / double(std::max<std::size_t>(1, count)); }

nlohmann::json agreement_json(const Agreement& g) {
    return {{"voxels", g.voxels},
            {"max_abs_delta_mean", g.max_abs_delta_mean},
            {"max_abs_delta_std", g.max_abs_delta_std},
            {"p999_abs_delta_mean", g.p999_abs_delta_mean},
            {"p999_abs_delta_std", g.p999_abs_delta_std},
            {"voxels_delta_mean_over_2e-3", g.voxels_delta_mean_over_2e3},
            {"state_identical_fraction", double(g.voxels_state_identical) / double(std::max<std::size_t>(1, g.voxels))}};
}

nlohmann::json run_json(const ThroughputRun& r) {
    nlohmann::json e{{"backend", r.backend}, {"storage", r.storage}, {"compact_tolerance", r.compact_tolerance},
                     {"voxel_size_m", r.voxel_size_m}, {"ok", r.ok}, {"note", r.note}};
    if (!r.ok) return e;
    if (r.vs_exact_float32) e["vs_exact_float32"] = agreement_json(*r.vs_exact_float32);
    const std::size_t voxels = std::max<std::size_t>(1, r.stored_voxels);
    e.update({{"rays", r.rays}, {"seconds", r.seconds}, {"seconds_each_repeat", r.seconds_each_repeat},
              {"rays_per_s", r.rays_per_s}, {"ratio_to_octomap", r.ratio_to_octomap.value_or(0.0)},
              {"stored_voxels", r.stored_voxels}, {"map_bytes", r.map_bytes},
              {"bytes_per_voxel", double(r.map_bytes) / double(voxels)},
              {"memory_ratio_to_octomap", r.memory_ratio_to_octomap.value_or(0.0)},
              {"peak_rss_added_bytes", r.peak_rss_added_bytes.value_or(0)},
              {"peak_rss_ratio_to_octomap", r.peak_rss_ratio_to_octomap.value_or(0.0)},
              {"frame_s_median", r.frame_s_median}, {"frame_s_p95", r.frame_s_p95}, {"frame_s_max", r.frame_s_max},
              {"early_keyframes", r.early_keyframes}, {"early_rays", r.early_rays}, {"early_rays_per_s", r.early_rays_per_s},
              {"early_ratio_to_octomap", r.early_ratio_to_octomap.value_or(0.0)}});
    if (r.crm()) {
        const StageTimes& t = r.stages;
        const MemoryUsage& m = r.memory;
        e.update({{"voxel_updates", r.voxel_updates}, {"voxel_updates_per_s", double(r.voxel_updates) / r.seconds},
                  {"voxels_touched", r.voxels_touched}, {"belief_pass_voxels_per_s", r.belief_pass_voxels_per_s},
                  {"compact_voxels", r.compact_voxels}, {"compact_fraction", double(r.compact_voxels) / double(voxels)},
                  {"belief_pass_bandwidth_fraction", r.belief_pass_bandwidth_fraction},
                  {"stages", {{"traverse_s", t.traverse_s}, {"allocate_s", t.allocate_s}, {"bucket_s", t.bucket_s},
                              {"ray_pass_s", t.ray_pass_s}, {"belief_pass_s", t.belief_pass_s}}},
                  {"memory", {{"index_bytes", m.index_bytes}, {"belief_bytes", m.belief_bytes}, {"cache_bytes", m.cache_bytes},
                              {"compact_bytes", m.compact_bytes}, {"other_bytes", m.other_bytes}}},
                  {"device_bytes_in", r.device_bytes_in}, {"device_bytes_out", r.device_bytes_out},
                  {"device_bytes_per_ray", r.device_bytes_per_ray()}, {"device_memory_bytes", r.device_memory_bytes}});
    }
    e["ratio_to_exact_float32"] = r.ratio_to_exact_float32;
    return e;
}

const char* const kSpeedHeader =
    "| voxel | backend | storage | tier τ | rays/s | × OctoMap | × exact float32 | voxel updates/s | K2 voxels/s | K2 % of RMW bandwidth | keyframe "
    "latency median / p95 / max (ms) | stored voxels | compact | map memory | bytes/voxel | × OctoMap memory | index + beliefs + caches + compact |\n"
    "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|\n";

const char* const kAgreementHeader =
    "| voxel | backend | storage | tier τ | max abs Δ mean | max abs Δ std | 99.9 % of voxels: abs Δ mean / std within | "
    "voxels with abs Δ mean > 2e-3 | state identical |\n|---|---|---|---|---|---|---|---|---|\n";

const char* const kStageHeader =
    "| voxel | backend | storage | tier τ | traversal | voxel creation | grouping by voxel | ray pass (K1) | belief pass (K2) | "
    "other | total |\n|---|---|---|---|---|---|---|---|---|---|---|\n";

const char* const kPeakHeader =
    "| voxel | backend | storage | tier τ | map memory | peak resident memory added | × OctoMap's |\n|---|---|---|---|---|---|---|\n";

// The resident memory a run's first repeat added at its peak, beside its map's own count.
void peak_row(std::ostream& md, const ThroughputRun& r) {
    const std::string none = "–";
    md << "| " << r.voxel_size_m << " m | " << r.backend << " | " << (r.crm() ? r.storage : none) << " | "
       << (r.crm() ? printf_string("%g", r.compact_tolerance) : none) << " | " << human_bytes(double(r.map_bytes)) << " | "
       << human_bytes(double(*r.peak_rss_added_bytes)) << " | "
       << (r.peak_rss_ratio_to_octomap ? printf_string("%.2f", *r.peak_rss_ratio_to_octomap) : none) << " |\n";
}

// Where a CRM run's first repeat spent its time (s); "other" is the rest of the integration calls
// (batching, the frontend, the pose-sample and statistics bookkeeping).
void stage_row(std::ostream& md, const ThroughputRun& r) {
    const StageTimes& t = r.stages;
    const double total = r.seconds_each_repeat.empty() ? r.seconds : r.seconds_each_repeat.front();
    const double staged = t.traverse_s + t.allocate_s + t.bucket_s + t.ray_pass_s + t.belief_pass_s;
    md << "| " << r.voxel_size_m << " m | " << r.backend << " | " << r.storage << " | " << printf_string("%g", r.compact_tolerance);
    for (double v : {t.traverse_s, t.allocate_s, t.bucket_s, t.ray_pass_s, t.belief_pass_s, std::max(0.0, total - staged), total})
        md << " | " << printf_string("%.2f", v);
    md << " |\n";
}

// Index, belief, cache and compact bytes per stored voxel.
std::string memory_parts(const ThroughputRun& r) {
    const double pv = per(r.stored_voxels);
    const MemoryUsage& m = r.memory;
    return printf_string("%.1f", double(m.index_bytes) * pv) + " + " + printf_string("%.1f", double(m.belief_bytes) * pv) + " + " +
           printf_string("%.1f", double(m.cache_bytes) * pv) + " + " + printf_string("%.1f", double(m.compact_bytes) * pv);
}

void speed_row(std::ostream& md, const ThroughputRun& r) {
    if (!r.ok) {
        md << "| " << r.voxel_size_m << " m | " << r.backend << " | " << r.storage << " | " << r.compact_tolerance
           << " | not run: " << r.note << " ||||||||||||||\n";
        return;
    }
    const bool crm = r.crm();
    const double pv = per(r.stored_voxels);
    const std::string none = "–";
    md << "| " << r.voxel_size_m << " m | " << r.backend << (r.backend == "opencl" && !r.note.empty() ? " (" + r.note + ")" : "") << " | "
       << (crm ? r.storage : none) << " | " << (crm ? printf_string("%g", r.compact_tolerance) : none) << " | "
       << printf_string("%.0f", r.rays_per_s) << " | "
       << (r.ratio_to_octomap ? printf_string("%.1f", *r.ratio_to_octomap) : none) << " | "
       << (crm && r.ratio_to_exact_float32 > 0 ? printf_string("%.2f", r.ratio_to_exact_float32) : none) << " | "
       << (crm ? printf_string("%.2f M", double(r.voxel_updates) / r.seconds / 1e6) : none) << " | "
       << (crm ? printf_string("%.2f M", r.belief_pass_voxels_per_s / 1e6) : none) << " | "
       << (crm ? printf_string("%.0f %%", 100.0 * r.belief_pass_bandwidth_fraction) : none) << " | "
       << printf_string("%.0f", 1e3 * r.frame_s_median) << " / " << printf_string("%.0f", 1e3 * r.frame_s_p95) << " / "
       << printf_string("%.0f", 1e3 * r.frame_s_max) << " | " << grouped(r.stored_voxels) << " | "
       << (crm ? printf_string("%.1f %%", 100.0 * double(r.compact_voxels) * pv) : none) << " | "
       << human_bytes(double(r.map_bytes)) << " | " << printf_string("%.0f", double(r.map_bytes) * pv) << " | "
       << (r.memory_ratio_to_octomap ? printf_string("%.2f", *r.memory_ratio_to_octomap) : none) << " | "
       << (crm ? memory_parts(r) : none) << " |\n";
}

const char* const kEarlyHeader = "| voxel | backend | storage | tier τ | rays/s | × OctoMap |\n|---|---|---|---|---|---|\n";

void early_row(std::ostream& md, const ThroughputRun& r) {
    const bool crm = r.crm();
    const std::string none = "–";
    md << "| " << r.voxel_size_m << " m | " << r.backend << " | " << (crm ? r.storage : none) << " | "
       << (crm ? printf_string("%g", r.compact_tolerance) : none) << " | " << printf_string("%.0f", r.early_rays_per_s) << " | "
       << (r.early_ratio_to_octomap ? printf_string("%.1f", *r.early_ratio_to_octomap) : none) << " |\n";
}

void agreement_row(std::ostream& md, const ThroughputRun& r, const Agreement& g) {
    md << "| " << r.voxel_size_m << " m | " << r.backend << " | " << r.storage << " | " << r.compact_tolerance << " | "
       << printf_string("%.3g", g.max_abs_delta_mean) << " | " << printf_string("%.3g", g.max_abs_delta_std) << " | "
       << printf_string("%.2g", g.p999_abs_delta_mean) << " / " << printf_string("%.2g", g.p999_abs_delta_std) << " | "
       << g.voxels_delta_mean_over_2e3 << " of " << grouped(g.voxels) << " | "
       << printf_string("%.4f %%", 100.0 * double(g.voxels_state_identical) / double(std::max<std::size_t>(1, g.voxels)))
       << " |\n";
}

}  // namespace

nlohmann::json to_json(const ThroughputResult& result) {
    nlohmann::json j;
    j["data"] = result.hku_dir;
    j["keyframes"] = result.keyframes;
    j["points"] = result.points;
    j["max_range_m"] = result.max_range_m;
    j["prior_mean"] = result.prior_mean;  // 0: from the mean free path of MapOptions
    j["threads"] = result.threads;
    j["rmw_bandwidth_bytes_per_s"] = result.rmw_bandwidth_bytes_per_s;
    j["repeats"] = result.repeats;
    for (const ThroughputRun& r : result.runs) j["runs"].push_back(run_json(r));
    j["process_peak_rss_bytes"] = result.process_peak_rss_bytes;
    return j;
}

std::string markdown_table(const ThroughputResult& result) {
    std::ostringstream md, agreement;
    md << kSpeedHeader;
    agreement << kAgreementHeader;
    bool any_agreement = false;
    for (const ThroughputRun& r : result.runs) {
        if (r.ok && r.vs_exact_float32) {
            agreement_row(agreement, r, *r.vs_exact_float32);
            any_agreement = true;
        }
        speed_row(md, r);
    }
    if (result.repeats > 1)
        md << "\nSpeeds are medians of " << result.repeats << " runs each (storages in a rotated order; × float32: the median of "
           << "each run's ratio); latencies, memory and agreement are the first run's.\n";
    bool any_stages = false;
    std::ostringstream stages;
    stages << kStageHeader;
    for (const ThroughputRun& r : result.runs)
        if (r.ok && r.crm()) {
            stage_row(stages, r);
            any_stages = true;
        }
    std::ostringstream early;
    std::size_t early_keyframes = 0;
    for (const ThroughputRun& r : result.runs)
        if (r.ok && r.early_keyframes > 0 && r.early_keyframes < result.keyframes) {
            early_row(early, r);
            early_keyframes = r.early_keyframes;
        }
    if (early_keyframes > 0)
        md << "\nThe first " << early_keyframes << " keyframes (exploring new space; the same runs' keyframe times"
           << (result.repeats > 1 ? ", medians over the runs" : "") << "):\n\n" << kEarlyHeader << early.str();
    if (any_stages) md << "\nWhere the time goes (s, the first run of each):\n\n" << stages.str();
    if (any_agreement) md << "\nAgainst exact CRM in float32 storage (τ = 0), same backend and rays:\n\n" << agreement.str();
    std::ostringstream peaks;
    bool any_peak = false;
    for (const ThroughputRun& r : result.runs)
        if (r.ok && r.peak_rss_added_bytes) {
            peak_row(peaks, r);
            any_peak = true;
        }
    if (any_peak)
        md << "\nPeak resident memory each run added (the first run of each: its map and the buffers the integration held on "
              "the way, the kernel's peak reset before it):\n\n"
           << kPeakHeader << peaks.str();
    md << "\nProcess peak resident memory over the whole run: " << human_bytes(double(result.process_peak_rss_bytes)) << ".\n";
    return md.str();
}

}  // namespace bench
}  // namespace crmap
