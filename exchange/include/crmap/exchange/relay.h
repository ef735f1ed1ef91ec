// A UDP relay with the faults of a radio link (this kernel has no netem, so tests across
// processes and network namespaces put this relay between the robots). It forwards each datagram
// unchanged — a relayed packet keeps its origin, sequence number and tag — through one LossyChannel
// per destination, so every receiver sees its own losses, bursts, repeats, duplicates and delays.
#pragma once

#include <chrono>
#include <cstddef>
#include <memory>
#include <vector>

#include "crmap/exchange/channel.h"
#include "crmap/exchange/udp.h"

namespace crmap {
namespace exchange {

/// Where the relay listens, where it forwards, and the faults of each forwarded link.
struct RelayOptions {
    UdpEndpoint listen{"127.0.0.1", 0};      ///< port 0: any free port (see UdpRelay::local)
    std::vector<UdpEndpoint> forward_to;     ///< at least one; each gets an independent link; names are
                                             ///< resolved (IPv4) when the relay starts
    ChannelOptions faults;                   ///< destination i draws from seed faults.seed + i
    bool broadcast = false;                  ///< allow broadcast destinations (SO_BROADCAST)
    /// Receive buffer asked for (UdpSocket::set_receive_buffer): room for bursts of small packets.
    std::size_t receive_buffer_bytes = std::size_t(4) << 20;
    /// Bounds on the copies each destination's link holds back by delays: beyond either, copies are
    /// dropped and counted (ChannelStats::queue_dropped). The relay then holds at most
    /// forward_to.size() × max_queue_bytes of payload, whatever the delay and the arrival rate.
    std::size_t max_queue_packets = 65536;
    std::size_t max_queue_bytes = std::size_t(16) << 20;

    /// Throws ConfigError naming the first invalid field.
    void validate() const;
};

/// Counters of a relay.
struct RelayStats {
    std::size_t received = 0;      ///< datagrams received
    std::size_t forwarded = 0;     ///< datagrams sent on, over all destinations
    std::size_t send_errors = 0;   ///< sends the operating system refused (counted, never fatal)
    /// Faults applied, per destination (in forward_to order): a link's `delivered` counts the copies its
    /// faults let through, of which `forwarded` counts those the system then sent, `send_errors` the rest.
    std::vector<ChannelStats> links;
};

class UdpRelay {
public:
    /// Resolves every destination and binds the listening socket; throws ConfigError for invalid options
    /// or a destination that does not resolve, IoError when binding fails.
    explicit UdpRelay(const RelayOptions& options);

    /// The bound listening address (the port the system chose for port 0).
    UdpEndpoint local() const;

    /// Waits up to timeout_ms for datagrams, puts each on every destination's link, then forwards
    /// every copy that is due. Returns the number of datagrams received. Times are the relay's own
    /// steady clock, so delays are real delays (resolution: the caller's timeout).
    std::size_t step(int timeout_ms);

    /// Copies still held back by a delay.
    std::size_t pending() const;
    /// Their bytes.
    std::size_t pending_bytes() const;

    /// The counters, with each destination's link statistics.
    RelayStats stats() const;

private:
    double now_s() const;

    RelayOptions options_;  // destinations resolved
    std::unique_ptr<UdpSocket> socket_;
    std::vector<LossyChannel> links_;
    std::chrono::steady_clock::time_point start_;
    RelayStats stats_;
};

}  // namespace exchange
}  // namespace crmap
