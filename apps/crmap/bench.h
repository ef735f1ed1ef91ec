// `crmap bench` (throughput against OctoMap on the HKU keyframes) and `crmap divergence` (batched
// against sequential CRM on the same data): the command line of crmap_bench's run_throughput and
// run_divergence.
#pragma once

#include <vector>

#include "common.h"

namespace crmap_cli {

/// Registers the `bench` and `divergence` subcommands on `app`, their options bound to option structs
/// the commands own. Each runs its command (printing progress and tables, writing --json / --markdown)
/// and throws what the runs throw (crmap::IoError when the HKU folder is missing).
std::vector<Command> add_bench_commands(CLI::App& app);

}  // namespace crmap_cli
