// crmap exchange-relay: forwards UDP map deltas through the faults of a radio link, so
// robots in separate processes or network namespaces can be tested against loss, bursts, repeats,
// duplication, reordering and rate limits.
#pragma once

#include "common.h"

#include <cstddef>
#include <cstdint>
#include <string>
#include <vector>

#include "crmap/exchange/relay.h"

namespace crmap_cli {

struct RelayCommandOptions {
    std::string listen = "127.0.0.1:0";  ///< HOST:PORT; port 0 picks a free one (printed at start)
    std::vector<std::string> to;         ///< HOST:PORT destinations, each with its own faults
    /// The relay's faults and queue bounds (copies beyond the bounds are dropped and counted as
    /// queue_dropped), with the library's defaults; its endpoints are filled from listen and to.
    crmap::exchange::RelayOptions relay;
    double idle_exit_s = 0.0;  ///< exit once no datagram came for this long after the first (0: never)
    double max_time_s = 0.0;   ///< exit after this long in any case (0: never)
};

/// Prints "listening HOST:PORT" when bound, relays until SIGINT/SIGTERM, the idle or the time limit,
/// then prints the counters as one JSON object.
int run_exchange_relay(const RelayCommandOptions& options);

/// Registers `crmap exchange-relay` on `app`.
Command add_exchange_relay_command(CLI::App& app);

}  // namespace crmap_cli
