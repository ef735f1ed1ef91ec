// The JSON and markdown of the scenario, sweep and real-data results (scenario.h): pure formatting.
#include <cmath>
#include <nlohmann/json.hpp>

#include "crmap/eval/scenario.h"
#include "text.h"

namespace crmap {
namespace eval {

namespace {

using nlohmann::json;
using text::printf_string;

// The names the summaries give the maps, in kScenarioMapKeys order.
constexpr const char* kMapNames[kScenarioMaps] = {"CRM", "OctoMap (default model)", "log-odds ramp"};

json confusion_json(const Confusion& c) {
    return {{"counts_truth_free", {c.counts[0][0], c.counts[0][1], c.counts[0][2]}},
            {"counts_truth_occupied", {c.counts[1][0], c.counts[1][1], c.counts[1][2]}},
            {"state_order", {"unknown", "free", "occupied"}},
            {"ic1_by_state", {c.ic1_by_state[0], c.ic1_by_state[1], c.ic1_by_state[2]}},
            {"occupied_recall", c.occupied_recall()},
            {"occupied_precision", c.occupied_precision()},
            {"wrong_call_rate", c.wrong_call_rate()},
            {"unknown_rate", c.unknown_rate()}};
}

// A slice layer: the values, null where the map never updated the voxel (NaN).
json nullable(const std::vector<double>& values) {
    json out = json::array();
    for (double v : values) {
        if (std::isnan(v))
            out.push_back(nullptr);
        else
            out.push_back(v);
    }
    return out;
}

json series_json(const ScenarioResult& r) {
    json series;
    series["scans"] = r.series_scans;
    series["voxels_compared"] = r.series_voxels_compared;
    for (int m = 0; m < kScenarioMaps; ++m) {
        json& out = series[kScenarioMapKeys[m]];
        for (const ErrorStats& e : r.maps[m].series) {
            out["mae"].push_back(e.mae);
            out["pearson"].push_back(e.pearson_abs_error_std);
            out["ic1"].push_back(e.ic1);
            out["ic2"].push_back(e.ic2);
            out["ic1_per_voxel"].push_back(e.ic1_per_voxel);
        }
    }
    for (const ErrorStats& e : r.crm_scaled_series) series["crm"]["ic1_scaled_std"].push_back(e.ic1);
    return series;
}

json slice_json(const ScenarioResult& r) {
    const ScenarioSlice& sl = r.slice;
    json slice = {{"z_m", sl.z_m}, {"x0_m", sl.x0_m}, {"y0_m", sl.y0_m}, {"voxel_size_m", sl.voxel_size_m},
                  {"width", sl.width}, {"height", sl.height}, {"truth", sl.truth}};
    for (int m = 0; m < kScenarioMaps; ++m)
        slice[kScenarioMapKeys[m]] = {{"abs_error", nullable(r.maps[m].slice_abs_error)}, {"std", nullable(r.maps[m].slice_std)}};
    return slice;
}

}  // namespace

json to_json(const ScenarioResult& r) {
    json result = {{"scenario", r.scenario},
                   {"description", scenario_description(r.scenario)},
                   {"voxel_size_m", r.voxel_size_m},
                   {"sigma_voxels", r.sigma_voxels},
                   {"sigma_m", r.sigma_m},
                   {"stereo_sigma_disparity_px", r.stereo_sigma_disparity_px},
                   {"rounds", r.rounds},
                   {"scans", r.scans},
                   {"seed", r.seed},
                   {"prior_mean_crm", r.prior_mean_crm},
                   {"frame_evidence_rays", r.frame_evidence_rays},
                   {"backend", to_string(r.backend)},
                   {"voxels_compared", r.voxels_compared},
                   {"truth", "occupied if any of 5^3 points spread through the voxel lies inside a solid"},
                   {"logodds", "OctoMap 1.9.7, default sensor model (hit 0.7, miss 0.4, clamping 0.1192 / 0.971)"},
                   {"logodds_ramp", "OctoMap tree, ramp inverse sensor model: +-0.15 log-odds, ramp and top 0.05 m, no clamping"},
                   {"series", series_json(r)}};
    for (int m = 0; m < kScenarioMaps; ++m) {
        const ScenarioMapResult& map = r.maps[m];
        const std::string k = kScenarioMapKeys[m];
        result["mae_" + k] = map.stats.mae;
        result["pearson_" + k] = map.stats.pearson_abs_error_std;
        result["ic1_" + k] = map.stats.ic1;
        result["ic2_" + k] = map.stats.ic2;
        result["ic1_per_voxel_" + k] = map.stats.ic1_per_voxel;
        result["ic2_per_voxel_" + k] = map.stats.ic2_per_voxel;
        result["seconds_" + k] = map.seconds;
        result["confusion"][k] = confusion_json(map.confusion);
        result["histogram"][k] = map.histogram;
        result["observable"]["mae_" + k] = map.observable.mae;
        result["observable"]["pearson_" + k] = map.observable.pearson_abs_error_std;
        result["observable"]["ic1_" + k] = map.observable.ic1;
        result["observable"]["ic2_" + k] = map.observable.ic2;
    }
    result["ic1_crm_scaled_std"] = r.crm_scaled_stats.ic1;
    result["ic2_crm_scaled_std"] = r.crm_scaled_stats.ic2;
    result["crm_std_scale"] = r.crm_std_scale;
    result["observable"]["voxels"] = r.observable_voxels;
    result["observable"]["ic1_crm_scaled_std"] = r.crm_scaled_observable.ic1;
    result["histogram"]["edges"] = r.histogram_edges;
    result["histogram"]["quantity"] = "abs(e) - 2 sigma";
    result["slice"] = slice_json(r);
    return result;
}

std::string summary_markdown(const ScenarioResult& r) {
    std::string out = printf_string("%s, sigma = %.2f voxels (%.3f m), %d scans, %zu voxels compared\n\n", r.scenario.c_str(),
                                    r.sigma_voxels, r.sigma_m, int(r.scans), r.voxels_compared);
    out += "| map | MAE | Pearson r(abs e, std) | Ic(1) | Ic(1) where unknown | Ic(2) | wrong calls | unknown | seconds |\n"
           "|---|---|---|---|---|---|---|---|---|\n";
    for (int m = 0; m < kScenarioMaps; ++m) {
        const ScenarioMapResult& map = r.maps[m];
        out += printf_string("| %s | %.4f | %.3f | %.1f | %.1f | %.1f | %.4f | %.4f | %.2f |\n", kMapNames[m], map.stats.mae,
                             map.stats.pearson_abs_error_std, map.stats.ic1, map.confusion.ic1_by_state[0], map.stats.ic2,
                             map.confusion.wrong_call_rate(), map.confusion.unknown_rate(), map.seconds);
    }
    out += printf_string("\nCRM with σ scaled by 0.5/σ_prior = %.3f (crm.md §5, the footing of a Bernoulli std): Ic(1) %.1f, Ic(2) %.1f\n",
                         r.crm_std_scale, r.crm_scaled_stats.ic1, r.crm_scaled_stats.ic2);
    out += printf_string("\nOver the %zu observable voxels (free, or occupied with a free face neighbour):\n\n"
                         "| map | MAE | Pearson r(abs e, std) | Ic(1) | Ic(2) |\n|---|---|---|---|---|\n",
                         r.observable_voxels);
    for (int m = 0; m < kScenarioMaps; ++m) {
        const ErrorStats& o = r.maps[m].observable;
        out += printf_string("| %s | %.4f | %.3f | %.1f | %.1f |\n", kMapNames[m], o.mae, o.pearson_abs_error_std, o.ic1, o.ic2);
    }
    return out;
}

std::string markdown_table(const SweepResult& result) {
    std::string md =
        "| σ (voxels) | MAE CRM | MAE OctoMap | MAE log-odds ramp | Ic(γ=1) CRM, raw σ | Ic(γ=1) CRM, scaled σ | "
        "Ic(γ=1) OctoMap | Ic(γ=1) ramp | Pearson CRM | Pearson OctoMap | Pearson ramp | voxels |\n"
        "|---|---|---|---|---|---|---|---|---|---|---|---|\n";
    for (const SweepRow& row : result.rows) {
        const ErrorStats &crm = row.maps[0], &octo = row.maps[1], &ramp = row.maps[2];
        md += printf_string("| %.2f | %.4f | %.4f | %.4f | %.0f | %.0f | %.0f | %.0f | %.3f | %.3f | %.3f | %zu |\n", row.sigma_voxels,
                            crm.mae, octo.mae, ramp.mae, crm.ic1, row.ic1_crm_scaled_std, octo.ic1, ramp.ic1,
                            crm.pearson_abs_error_std, octo.pearson_abs_error_std, ramp.pearson_abs_error_std, row.voxels_compared);
    }
    return md;
}

json to_json(const SweepResult& result) {
    json rows = json::array();
    for (const SweepRow& r : result.rows) {
        json row = {{"sigma_voxels", r.sigma_voxels}, {"voxels_compared", r.voxels_compared}};
        for (int m = 0; m < kScenarioMaps; ++m) {
            const std::string k = kScenarioMapKeys[m];
            row["mae_" + k] = r.maps[m].mae;
            row["ic1_" + k] = r.maps[m].ic1;
            row["ic1_per_voxel_" + k] = r.maps[m].ic1_per_voxel;
            row["pearson_" + k] = r.maps[m].pearson_abs_error_std;
        }
        row["ic1_crm_scaled_std"] = r.ic1_crm_scaled_std;
        rows.push_back(row);
    }
    return {{"scenario", result.scenario}, {"rows", rows}, {"markdown", markdown_table(result)}};
}

json to_json(const HeldOutConsistency& c, json extra) {
    extra["held_out_rays"] = c.held_out_rays;
    extra["ray_consistency_crm"] = c.crm;
    extra["ray_consistency_crm_logodds_rule"] = c.crm_logodds_rule;
    extra["ray_consistency_logodds"] = c.logodds;
    extra["ray_consistency_logodds_ramp"] = c.logodds_ramp;
    json rules = json::array();
    for (const auto& [rule, consistency] : c.crm_by_rule)
        rules.push_back({{"occupied_level", rule.occupied_level},
                         {"occupied_probability", rule.occupied_probability},
                         {"free_probability", rule.free_probability},
                         {"unknown_std_fraction", rule.unknown_std_fraction},
                         {"ray_consistency_crm", consistency}});
    extra["ray_consistency_crm_by_rule"] = rules;
    auto failures = [](const RayFailures& f) {
        json j{{"return_free", f.return_free},
               {"return_unknown", f.return_unknown},
               {"before_unknown", f.before_unknown},
               {"before_occupied", f.before_occupied},
               {"any", f.any},
               {"return_unreached", f.return_unreached},
               {"before_unreached", f.before_unreached},
               {"return_free_mapped_rays", f.return_free_mapped_rays}};
        // The mean share of mapped rays ending at FREE returns; null when no FREE return had mapped rays.
        j["return_free_mapped_share"] = f.return_free_mapped_rays ? json(f.return_free_mapped_share) : json(nullptr);
        return j;
    };
    extra["ray_failures"] = {{"crm", failures(c.failures_crm)},
                             {"logodds", failures(c.failures_logodds)},
                             {"logodds_ramp", failures(c.failures_logodds_ramp)}};
    return extra;
}

json to_json(const TumHeldOut& tum) {
    return to_json(tum.consistency, {{"frames_mapped", tum.frames_mapped}, {"voxel_size_m", tum.voxel_size_m}});
}

json to_json(const MiddleburyHeldOut& mb) {
    json out;
    for (const auto& [name, c] : mb.scenes) out[name] = to_json(c, {{"voxel_size_m", mb.voxel_size_m}});
    out["all"] = to_json(mb.all, {{"voxel_size_m", mb.voxel_size_m}});
    return out;
}

json to_json(const HkuHeldOut& hku) {
    return to_json(hku.consistency, {{"keyframes_mapped", hku.keyframes_mapped},
                                     {"keyframes_held_out", hku.keyframes_held_out},
                                     {"voxel_size_m", hku.voxel_size_m}});
}

json to_json(const RealDataResult& r) {
    json out;
    if (r.tum) out["tum"] = to_json(*r.tum);
    if (r.middlebury) out["middlebury"] = to_json(*r.middlebury);
    if (r.hku) out["hku"] = to_json(*r.hku);
    return out;
}

std::string markdown_table(const RealDataResult& r) {
    std::string out =
        "Ray consistency of held-out real data (crm.md §6), the same rays into every map:\n\n"
        "| data | held-out rays | CRM | CRM, log-odds decision rule | OctoMap (default model) | log-odds ramp |\n"
        "|---|---|---|---|---|---|\n";
    auto row = [&](const std::string& name, const HeldOutConsistency& c) {
        out += printf_string("| %s | %zu | %.4f | %.4f | %.4f | %.4f |\n", name.c_str(), c.held_out_rays, c.crm, c.crm_logodds_rule,
                             c.logodds, c.logodds_ramp);
    };
    if (r.tum) row("TUM fr2/pioneer, 10th frame (0.05 m)", r.tum->consistency);
    if (r.middlebury)
        for (const auto& [name, c] : r.middlebury->scenes) row("Middlebury " + name + ", odd pixels (0.02 m)", c);
    if (r.hku) row("HKU keyframes 60-69 (0.2 m)", r.hku->consistency);
    return out;
}

}  // namespace eval
}  // namespace crmap
