#include "experiments.h"

#include <CLI/CLI.hpp>
#include <cstdio>
#include <functional>
#include <memory>
#include <nlohmann/json.hpp>
#include <string>
#include <utility>

#include "common.h"
#include "crmap/errors.h"
#include "crmap/eval/experiments.h"

namespace crmap_cli {

namespace {

namespace ev = crmap::eval;

struct ExperimentCommand {
    std::string name;      // stereo, tum, fusion, veiling, pose
    std::string json_path;
    std::string backend = crmap::to_string(ev::ExperimentOptions{}.crm.integrator.backend);
    ev::ExperimentOptions options;  // data_dir: --data, resolved before the run
};

// Runs the named experiment: its tables (markdown) and its JSON.
std::pair<std::string, nlohmann::json> run_named(const std::string& name, const ev::ExperimentOptions& o) {
    auto both = [](const auto& result) { return std::make_pair(ev::markdown(result), ev::to_json(result)); };
    if (name == "stereo") return both(ev::run_stereo_experiment(o));
    if (name == "tum") return both(ev::run_tum_experiment(o));
    if (name == "fusion") return both(ev::run_fusion_experiment(o));
    if (name == "veiling") return both(ev::run_veiling_experiment(o));
    if (name == "pose") return both(ev::run_pose_experiment(o));
    throw crmap::ConfigError("experiment: unknown name '" + name + "' (known: " + joined(ev::experiment_names()) + ")");
}

void run(const ExperimentCommand& cmd) {
    ev::ExperimentOptions o = cmd.options;
    o.data_dir = resolve_data_dir(o.data_dir);
    o.crm.integrator.backend = crmap::backend_from_string(cmd.backend);
    const auto [md, json] = run_named(cmd.name, o);
    std::printf("%s", md.c_str());
    if (!cmd.json_path.empty()) write_file_atomic(cmd.json_path, json.dump(2) + "\n");
}

}  // namespace

Command add_experiment_command(CLI::App& app) {
    auto cmd = std::make_shared<ExperimentCommand>();
    auto* sub = app.add_subcommand("experiment", "Sensor experiments: stereo (Middlebury), tum (Kinect), fusion (analytic), veiling (HKU), pose (Intel log, pose uncertainty)");
    sub->add_option("name", cmd->name, joined(ev::experiment_names()))->required();
    sub->add_option("--data", cmd->options.data_dir, "Folder holding the data sets (default: $CRMAP_DATA, else ../shared/data)");
    sub->add_option("--backend", cmd->backend, "Integration backend")->capture_default_str();
    sub->add_option("--json", cmd->json_path, "Write the results as JSON here")->check(kOutputFile);
    sub->add_option("--prior-mean", cmd->options.crm.map.prior_mean, "Prior mean occupancy of the CRM maps (0: from the mean free path)")->capture_default_str();
    sub->add_option("--frame-evidence-rays", cmd->options.crm.integrator.frame_evidence_rays,
                    "Rays' worth one frame may say about one voxel (0: every ray independent)")->capture_default_str();
    sub->add_flag("!--input-order-batches", cmd->options.crm.integrator.interleave_batches,
                  "Batch each frame's rays in input order instead of interleaved across the frame");
    return {sub, [cmd] {
                run(*cmd);
                return 0;
            }};
}

}  // namespace crmap_cli
