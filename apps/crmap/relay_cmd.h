// crmap exchange-relay: forwards UDP map deltas through the faults of a radio link, so
// robots in separate processes or network namespaces can be tested against loss, bursts, repeats,
// duplication, reordering and rate limits.
#pragma once

#include <cstddef>
#include <cstdint>
#include <string>
#include <vector>

namespace crmap_cli {

struct RelayCommandOptions {
    std::string listen = "127.0.0.1:0";  ///< HOST:PORT; port 0 picks a free one (printed at start)
    std::vector<std::string> to;         ///< HOST:PORT destinations, each with its own faults
    double loss = 0.0;
    double burst_enter = 0.0;
    double burst_exit = 0.5;
    int repeats = 1;
    double duplicate = 0.0;
    double max_delay_s = 0.0;
    double rate_bytes_per_s = 0.0;
    std::uint64_t seed = 1;
    bool broadcast = false;
    /// Bounds on each destination's delay queue (RelayOptions): copies beyond them are dropped and
    /// counted as queue_dropped.
    std::size_t max_queue_packets = 65536;
    std::size_t max_queue_bytes = std::size_t(16) << 20;
    double idle_exit_s = 0.0;  ///< exit once no datagram came for this long after the first (0: never)
    double max_time_s = 0.0;   ///< exit after this long in any case (0: never)
};

/// Prints "listening HOST:PORT" when bound, relays until SIGINT/SIGTERM, the idle or the time limit,
/// then prints the counters as one JSON object.
int run_exchange_relay(const RelayCommandOptions& options);

}  // namespace crmap_cli
