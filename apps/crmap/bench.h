// `crmap bench` (throughput against OctoMap on the HKU keyframes) and `crmap divergence` (batched
// against sequential CRM on the same data): the command line of crmap_bench's run_throughput and
// run_divergence.
#pragma once

#include <functional>
#include <optional>

namespace CLI {
class App;
class Validator;
}  // namespace CLI

namespace crmap_cli {

/// Registers the `bench` and `divergence` subcommands on `app`, their options bound to option structs
/// the returned function owns; `count` checks the options that count things. Once the command line is
/// parsed, the returned function runs whichever of the two it chose (printing progress and tables,
/// writing --json / --markdown) and gives its exit code; nothing if it chose neither. Throws what the
/// runs throw (crmap::IoError when the HKU folder is missing).
std::function<std::optional<int>()> add_bench_commands(CLI::App& app, const CLI::Validator& count);

}  // namespace crmap_cli
