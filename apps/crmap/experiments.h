// `crmap experiment <name>`: the sensor experiments of crmap/eval/experiments.h, each printing its
// tables and writing its JSON.
#pragma once

#include "common.h"

namespace crmap_cli {

/// Registers `crmap experiment` and its options on `app` (their defaults are those of
/// crmap::eval::ExperimentOptions). Errors are thrown, for main to report.
Command add_experiment_command(CLI::App& app);

}  // namespace crmap_cli
