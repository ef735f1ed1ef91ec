// crmap exchange-sim: K virtual robots share map deltas over simulated lossy radio links
// (crmap::bench::run_exchange_sim); this registers the command and prints its results.
#pragma once

#include <functional>

namespace CLI {
class App;
class Validator;
}  // namespace CLI

namespace crmap_cli {

/// A command registered on the tool's command line: the subcommand (true once the command line chose
/// it) and what runs it, returning the exit code (errors are thrown, for main to report).
struct RegisteredCommand {
    CLI::App* subcommand = nullptr;
    std::function<int()> run;
};

/// Registers `crmap exchange-sim` and its options on `app`; `count` checks the options that are
/// counts (never negative). Its options' defaults are those of crmap::bench::ExchangeSimOptions.
RegisteredCommand add_exchange_sim_command(CLI::App& app, const CLI::Validator& count);

}  // namespace crmap_cli
