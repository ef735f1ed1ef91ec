#include "eval_cmd.h"

#include <algorithm>
#include <filesystem>

#include <CLI/CLI.hpp>
#include <cstdio>
#include <memory>
#include <nlohmann/json.hpp>
#include <string>

#include "common.h"
#include "crmap/errors.h"
#include "crmap/eval/scenario.h"

namespace crmap_cli {

namespace {

namespace ev = crmap::eval;

struct EvalCommand {
    std::string scenario = ev::ScenarioOptions{}.name;  // a scenario name, sweep or real
    CLI::Option* scenario_option = nullptr;             // --scenario, to tell whether it was given
    std::string positional;                             // the same, as the positional argument
    bool json = false;                                  // print the result JSON (files only with --out)
    std::string out_dir;                                // empty: crmap-eval-<scenario> (unless --json)
    bool plot_command = true;                           // print how to draw the plots
    std::string backend = crmap::to_string(ev::ScenarioOptions{}.crm.integrator.backend);
    ev::SweepOptions sweep;    // .scenario: the scenario's options (--voxel-size ... --frame-evidence-rays)
    ev::RealDataOptions real;  // --data, --sets; the CRM settings are the scenario's
    std::vector<CLI::Option*> scenes_only;  // options of the analytic scenes, which real does not take
    std::vector<CLI::Option*> sweep_only;   // --sweep-sigmas
    std::vector<CLI::Option*> real_only;    // --data, --sets
};

// Options given that the scenario does not take: a ConfigError naming them, rather than ignoring them.
void refuse_options(const std::vector<CLI::Option*>& options, const std::string& scenario) {
    std::vector<std::string> given;
    for (const CLI::Option* o : options)
        if (o->count() > 0) given.push_back(o->get_name());
    if (!given.empty()) throw crmap::ConfigError("crmap eval " + scenario + " does not take " + joined(given));
}

// The output folder: --out, else crmap-eval-<scenario> unless --json. Made with its parents where missing,
// before the evaluation runs, so that a folder that cannot be made fails first.
std::string output_folder(const EvalCommand& cmd, const std::string& scenario) {
    const std::string dir = !cmd.out_dir.empty() ? cmd.out_dir : cmd.json ? std::string() : "crmap-eval-" + scenario;
    if (dir.empty()) return dir;
    std::error_code ec;
    std::filesystem::create_directories(dir, ec);
    if (!is_dir(dir)) throw crmap::IoError(dir + ": cannot create the output folder" + (ec ? ": " + ec.message() : std::string()));
    return dir;
}

// `text` quoted for a POSIX shell where it holds anything but plain path characters.
std::string shell_word(const std::string& text) {
    if (!text.empty() && text.find_first_not_of("ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789_./-+=:,") ==
                             std::string::npos)
        return text;
    std::string quoted = "'";
    for (char c : text) quoted += c == '\'' ? std::string("'\\''") : std::string(1, c);
    return quoted + "'";
}

int run_real(const EvalCommand& cmd) {
    refuse_options(cmd.scenes_only, "real");
    refuse_options(cmd.sweep_only, "real");
    ev::RealDataOptions o = cmd.real;
    o.data_dir = resolve_data_dir(o.data_dir);
    o.crm = cmd.sweep.scenario.crm;
    o.validate();  // before the output folder is made
    const std::string out_dir = output_folder(cmd, "real");
    const ev::RealDataResult result = ev::run_real_data(o);
    const nlohmann::json j = ev::to_json(result);
    if (!out_dir.empty()) write_file_atomic(out_dir + "/real.json", j.dump(1) + "\n");
    if (cmd.json)
        std::printf("%s\n", j.dump().c_str());
    else
        std::printf("%s", ev::markdown_table(result).c_str());
    return 0;
}

// What the command runs: the library's scenarios, sweep and real.
std::vector<std::string> scenarios() {
    std::vector<std::string> all = ev::scenario_names();
    all.insert(all.end(), {"sweep", "real"});
    return all;
}

int run(EvalCommand& cmd) {
    if (!cmd.positional.empty()) {
        if (cmd.scenario_option->count() > 0 && cmd.scenario != cmd.positional)
            throw crmap::ConfigError("crmap eval: the scenario is given twice, as " + cmd.positional + " and --scenario " + cmd.scenario);
        cmd.scenario = cmd.positional;
    }
    const std::vector<std::string> known = scenarios();
    if (std::find(known.begin(), known.end(), cmd.scenario) == known.end())
        throw crmap::ConfigError("crmap eval: unknown scenario '" + cmd.scenario + "' (known: " + joined(known) + ")");
    cmd.sweep.scenario.crm.integrator.backend = crmap::backend_from_string(cmd.backend);
    if (cmd.scenario == "real") return run_real(cmd);
    refuse_options(cmd.real_only, cmd.scenario);
    const bool sweep = cmd.scenario == "sweep";
    if (!sweep) refuse_options(cmd.sweep_only, cmd.scenario);
    ev::SweepOptions o = cmd.sweep;
    o.scenario.name = sweep ? "default" : cmd.scenario;
    o.scenario.validate();
    const std::string out_dir = output_folder(cmd, cmd.scenario);
    std::string text;
    nlohmann::json j;
    if (sweep) {
        const ev::SweepResult r = ev::run_sweep(o);
        text = ev::markdown_table(r);
        j = ev::to_json(r);
    } else {
        const ev::ScenarioResult r = ev::run_scenario(o.scenario);
        text = ev::summary_markdown(r);
        j = ev::to_json(r);
    }
    const std::string json_path = out_dir + (sweep ? "/sweep.json" : "/result.json");
    if (!out_dir.empty()) write_file_atomic(json_path, j.dump(1) + "\n");
    if (cmd.json)
        std::printf("%s\n", j.dump().c_str());
    else
        std::printf("%s", text.c_str());
    // The Python package draws the plots (matplotlib), never this tool; with --json the command goes to
    // stderr, so that stdout stays one JSON object.
    if (!out_dir.empty() && cmd.plot_command)
        std::fprintf(cmd.json ? stderr : stdout, "\nPlots (matplotlib, the crmap Python package on PYTHONPATH): python3 -m crmap.plots %s %s\n",
                     shell_word(json_path).c_str(), shell_word(out_dir).c_str());
    return 0;
}

}  // namespace

Command add_eval_command(CLI::App& app) {
    auto cmd = std::make_shared<EvalCommand>();
    ev::ScenarioOptions& so = cmd->sweep.scenario;
    auto* sub = app.add_subcommand("eval", "Evaluation against exact truth: CRM against log-odds maps fed the same rays "
                                           "(scenarios: default, lidar, stereo; sweep: default over noise levels; real: held-out real data)");
    sub->add_option("scenario", cmd->positional, joined(scenarios()));
    cmd->scenario_option = sub->add_option("--scenario", cmd->scenario, "The same as the positional argument")->capture_default_str();
    sub->add_flag("--json", cmd->json, "Print the result as one JSON object on stdout (files only with --out)");
    sub->add_option("--out", cmd->out_dir, "Folder for result.json (sweep.json, real.json) and the plots the printed command draws (default crmap-eval-<scenario>)");
    sub->add_flag("!--no-plots", cmd->plot_command, "Do not print the command that draws the plots (python3 -m crmap.plots; crmap itself draws none)");
    cmd->scenes_only = {
        sub->add_option("--voxel-size", so.voxel_size_m, "Voxel size (m)")->capture_default_str(),
        sub->add_option("--sigma-voxels", so.sigma_voxels, "Sensor noise in voxel sizes")->capture_default_str(),
        sub->add_option("--rounds", so.rounds, "Passes along the 8-pose path")->capture_default_str()->check(kCount),
        sub->add_option("--seed", so.seed, "Sensor noise seed")->capture_default_str()->check(kCount)};
    sub->add_option("--backend", cmd->backend, "CRM integration backend")->capture_default_str();
    sub->add_option("--prior-mean", so.crm.map.prior_mean, "Prior mean occupancy of the CRM map (0: from the mean free path)")->capture_default_str();
    sub->add_option("--frame-evidence-rays", so.crm.integrator.frame_evidence_rays,
                    "Rays' worth one frame may say about one voxel (0: every ray independent)")->capture_default_str();
    sub->add_flag("!--input-order-batches", so.crm.integrator.interleave_batches,
                  "Batch each frame's rays in input order instead of interleaved across the frame");
    cmd->sweep_only = {
        sub->add_option("--sweep-sigmas", cmd->sweep.sigmas_voxels, "Noise levels of the sweep (voxel sizes)")->capture_default_str()};
    cmd->real_only = {
        sub->add_option("--data", cmd->real.data_dir, "real: folder holding the data sets (default: $CRMAP_DATA, else ../shared/data)"),
        sub->add_option("--sets", cmd->real.sets, "real: tum, middlebury, hku")->capture_default_str()};
    return {sub, [cmd] { return run(*cmd); }};
}

}  // namespace crmap_cli
