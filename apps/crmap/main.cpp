// crmap: the command-line tool. Parses arguments, calls the library, prints; errors become a message
// and a non-zero exit code.
#include <CLI/CLI.hpp>

#include <cstdio>
#include <vector>

#include "crmap/errors.h"
#include "bench.h"
#include "demo.h"
#include "eval_cmd.h"
#include "exchange_cmd.h"
#include "export.h"
#include "experiments.h"
#include "map_cmd.h"
#include "relay_cmd.h"

using crmap_cli::kCount;

int main(int argc, char** argv) {
    CLI::App app{"crmap: confidence-rich 3D mapping"};
    app.require_subcommand(1);
    // In the order `crmap --help` lists them.
    std::vector<crmap_cli::Command> commands = {crmap_cli::add_demo_command(app), crmap_cli::add_info_command(app)};
    for (crmap_cli::Command& c : crmap_cli::add_bench_commands(app)) commands.push_back(std::move(c));
    commands.push_back(crmap_cli::add_map_command(app));
    commands.push_back(crmap_cli::add_export_command(app));
    commands.push_back(crmap_cli::add_exchange_sim_command(app));
    commands.push_back(crmap_cli::add_exchange_relay_command(app));

    crmap_cli::ExperimentOptions exp;
    auto* exp_cmd = app.add_subcommand("experiment", "Sensor experiments: stereo (Middlebury), tum (Kinect), fusion (analytic), veiling (HKU), pose (Intel log, pose uncertainty)");
    exp_cmd->add_option("name", exp.name, "stereo, tum, fusion or veiling")->required();
    exp_cmd->add_option("--data", exp.data_dir, "Folder holding the data sets (default: $CRMAP_DATA, else ../shared/data)");
    exp_cmd->add_option("--backend", exp.backend, "Integration backend")->capture_default_str();
    exp_cmd->add_option("--json", exp.json_path, "Write the results as JSON here");
    exp_cmd->add_option("--prior-mean", exp.prior_mean, "Prior mean occupancy of the CRM maps (0: from the mean free path)")->capture_default_str();
    exp_cmd->add_option("--frame-evidence-rays", exp.frame_evidence_rays,
                        "Rays' worth one frame may say about one voxel (0: every ray independent)")->capture_default_str();

    crmap_cli::EvalOptions ev;
    std::string eval_positional;
    auto* eval_cmd = app.add_subcommand("eval", "Evaluation against exact truth: CRM against log-odds maps fed the same rays "
                                                "(scenarios: default, lidar, stereo; sweep: default over noise levels; real: held-out real data)");
    eval_cmd->add_option("scenario", eval_positional, "default, lidar, stereo, sweep or real");
    eval_cmd->add_option("--scenario", ev.scenario, "The same as the positional argument")->capture_default_str();
    eval_cmd->add_flag("--json", ev.json, "Print the result as one JSON object on stdout (files only with --out)");
    eval_cmd->add_option("--out", ev.out_dir, "Folder for result.json (sweep.json) and the PNG plots (default crmap-eval-<scenario>)");
    eval_cmd->add_flag("!--no-plots", ev.plots, "Write no plots (they need Python with matplotlib)");
    eval_cmd->add_option("--voxel-size", ev.voxel_size_m, "Voxel size (m)")->capture_default_str();
    eval_cmd->add_option("--sigma-voxels", ev.sigma_voxels, "Sensor noise in voxel sizes")->capture_default_str();
    eval_cmd->add_option("--rounds", ev.rounds, "Passes along the 8-pose path")->capture_default_str()->check(kCount);
    eval_cmd->add_option("--seed", ev.seed, "Sensor noise seed")->capture_default_str()->check(kCount);
    eval_cmd->add_option("--backend", ev.backend, "CRM integration backend")->capture_default_str();
    eval_cmd->add_option("--prior-mean", ev.prior_mean, "Prior mean occupancy of the CRM map (0: from the mean free path)")->capture_default_str();
    eval_cmd->add_option("--frame-evidence-rays", ev.frame_evidence_rays,
                         "Rays' worth one frame may say about one voxel (0: every ray independent)")->capture_default_str();
    eval_cmd->add_option("--sweep-sigmas", ev.sweep_sigmas, "Noise levels of the sweep (voxel sizes)")->capture_default_str();
    eval_cmd->add_option("--data", ev.data_dir, "real: folder holding the data sets (default: $CRMAP_DATA, else ../shared/data)");
    eval_cmd->add_option("--sets", ev.real_sets, "real: tum, middlebury, hku")->capture_default_str();

    CLI11_PARSE(app, argc, argv);
    if (!eval_positional.empty()) ev.scenario = eval_positional;
    try {
        for (const crmap_cli::Command& c : commands)
            if (*c.app) return c.run();
        if (*exp_cmd) return crmap_cli::run_experiment(exp);
        if (*eval_cmd) return crmap_cli::run_eval(ev);
    } catch (const crmap::Error& e) {
        std::fprintf(stderr, "crmap: %s\n", e.what());
        return 1;
    } catch (const std::exception& e) {
        std::fprintf(stderr, "crmap: unexpected error: %s\n", e.what());
        return 2;
    }
    return 0;
}
