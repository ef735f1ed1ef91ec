// `crmap experiment <name>`: the sensor experiments of crmap/eval/experiments.h, each printing its
// tables and writing its JSON.
#pragma once

#include <functional>
#include <optional>

namespace CLI {
class App;
}  // namespace CLI

namespace crmap_cli {

/// Registers `crmap experiment` and its options on `app` (their defaults are those of
/// crmap::eval::ExperimentOptions). Returns what runs it once the command line is parsed: the exit code
/// if the command line chose it, else nothing. Errors are thrown, for main to report.
std::function<std::optional<int>()> add_experiment_command(CLI::App& app);

}  // namespace crmap_cli
