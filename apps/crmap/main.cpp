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

int main(int argc, char** argv) {
    CLI::App app{"crmap: confidence-rich 3D mapping"};
    app.require_subcommand(1);
    // In the order `crmap --help` lists them.
    std::vector<crmap_cli::Command> commands = {crmap_cli::add_demo_command(app), crmap_cli::add_info_command(app)};
    for (crmap_cli::Command& c : crmap_cli::add_bench_commands(app)) commands.push_back(std::move(c));
    commands.push_back(crmap_cli::add_map_command(app));
    commands.push_back(crmap_cli::add_export_command(app));
    commands.push_back(crmap_cli::add_experiment_command(app));
    commands.push_back(crmap_cli::add_eval_command(app));
    commands.push_back(crmap_cli::add_exchange_sim_command(app));
    commands.push_back(crmap_cli::add_exchange_relay_command(app));

    CLI11_PARSE(app, argc, argv);
    try {
        for (const crmap_cli::Command& c : commands)
            if (*c.app) return c.run();
    } catch (const crmap::Error& e) {
        std::fprintf(stderr, "crmap: %s\n", e.what());
        return 1;
    } catch (const std::exception& e) {
        std::fprintf(stderr, "crmap: unexpected error: %s\n", e.what());
        return 2;
    }
    return 0;
}
