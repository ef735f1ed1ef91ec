// `crmap eval`: the evaluation scenarios, the noise sweep and the real-data ray consistency of
// crmap/eval/scenario.h; prints their summaries, writes their JSON and prints the command that draws
// the plots (python3 -m crmap.plots).
#pragma once

#include "common.h"

namespace crmap_cli {

/// Registers `crmap eval` and its options on `app` (their defaults are those of the eval library's
/// ScenarioOptions, SweepOptions and RealDataOptions). Errors are thrown, for main to report.
Command add_eval_command(CLI::App& app);

}  // namespace crmap_cli
