// `crmap eval`: the evaluation scenarios, the noise sweep and the real-data ray consistency of
// crmap/eval/scenario.h; prints their summaries, writes their JSON and prints the command that draws
// the plots (python3 -m crmap.plots).
#pragma once

#include <functional>
#include <optional>

namespace CLI {
class App;
class Validator;
}  // namespace CLI

namespace crmap_cli {

/// Registers `crmap eval` and its options on `app` (their defaults are those of the eval library's
/// ScenarioOptions, SweepOptions and RealDataOptions); `count` checks the options that are counts.
/// Returns what runs it once the command line is parsed: the exit code if the command line chose it,
/// else nothing. Errors are thrown, for main to report.
std::function<std::optional<int>()> add_eval_command(CLI::App& app, const CLI::Validator& count);

}  // namespace crmap_cli
