// An in-process lossy broadcast link for tests and simulations (exchange.md: this kernel has no netem,
// so loss, bursts, repeats, duplication, reordering and rate limits are emulated in user space).
#pragma once

#include <cstddef>
#include <cstdint>
#include <random>
#include <vector>

#include "crmap/exchange/link.h"

namespace crmap {
namespace exchange {

/// Faults of a link, each drawn from one seeded generator (the same seed replays the same run).
struct ChannelOptions {
    double loss = 0.0;            ///< probability that one copy is lost (independently per copy)
    /// Gilbert–Elliott bursts: the link enters a bad state with this probability per copy and leaves it
    /// with burst_exit (> 0 when burst_enter is); in the bad state every copy is lost. 0 disables bursts.
    double burst_enter = 0.0;
    double burst_exit = 0.5;
    int repeats = 1;              ///< copies the radio sends of each packet (XBee-style repeats), ≥ 1
    double duplicate = 0.0;       ///< probability that a delivered copy is delivered twice (mesh relays)
    double max_delay_s = 0.0;     ///< each copy is delayed uniformly in [0, max_delay_s]: reordering
    double rate_bytes_per_s = 0.0;  ///< 0: unlimited; else copies beyond this rate (1 s bucket) are dropped
    std::uint64_t seed = 1;
    /// Bounds on the copies held back by delays (0: unbounded): a copy that would exceed either is
    /// dropped and counted (ChannelStats::queue_dropped), so a long delay at a high rate cannot grow
    /// the queue without limit.
    std::size_t max_pending_packets = 0;
    std::size_t max_pending_bytes = 0;

    /// Throws ConfigError naming the first invalid field.
    void validate() const;
};

/// Counters of a channel.
struct ChannelStats {
    std::size_t sent = 0;          ///< packets handed to send()
    std::size_t copies = 0;        ///< copies put on the air (sent × repeats)
    std::size_t lost = 0;          ///< copies lost (random or burst)
    std::size_t rate_dropped = 0;  ///< copies dropped by the rate limit
    std::size_t duplicated = 0;    ///< extra deliveries
    std::size_t delivered = 0;     ///< deliveries (a packet may be delivered several times or never)
    std::size_t queue_dropped = 0; ///< deliveries dropped because the delay queue was full
};

/// A one-way link: send() at a time, receive() what has arrived by a time, in arrival order.
class LossyChannel {
public:
    explicit LossyChannel(const ChannelOptions& options);

    /// Puts a packet on the air at now_s (ConfigError if it is not finite).
    void send(const std::vector<std::uint8_t>& packet, double now_s);
    /// Every delivery due by now_s, earliest first (ConfigError if now_s is not finite).
    std::vector<std::vector<std::uint8_t>> receive(double now_s);

    /// Copies sent but not yet delivered (held back by a delay).
    std::size_t pending() const { return in_flight_.size(); }
    /// Bytes of the copies held back.
    std::size_t pending_bytes() const { return pending_bytes_; }

    const ChannelStats& stats() const { return stats_; }

private:
    struct InFlight {
        double due_s;
        std::uint64_t order;
        std::vector<std::uint8_t> bytes;
    };
    ChannelOptions options_;
    std::mt19937_64 rng_;
    bool bad_ = false;
    double tokens_ = 0.0, last_s_ = 0.0;
    bool started_ = false;
    std::uint64_t next_order_ = 0;
    std::vector<InFlight> in_flight_;
    std::size_t pending_bytes_ = 0;
    ChannelStats stats_;
};

/// A LossyChannel as a PacketLink (link.h), on a simulated clock that the caller sets: send() sends at
/// the clock's time; receive(timeout_ms) lets timeout_ms of simulated time pass, then returns every
/// delivery due by then. The clock starts at 0 s and never goes back.
class LossyLink final : public PacketLink {
public:
    explicit LossyLink(const ChannelOptions& options) : channel_(options) {}

    /// Moves the simulated clock to now_s (a time before the clock's is ignored: it never goes back).
    void set_time(double now_s) { now_s_ = now_s > now_s_ ? now_s : now_s_; }
    /// The simulated clock (s).
    double time_s() const { return now_s_; }

    /// LossyChannel::send at time_s().
    void send(const std::vector<std::uint8_t>& packet) override { channel_.send(packet, now_s_); }
    /// Advances the clock by timeout_ms (negative: by nothing), then LossyChannel::receive at time_s().
    std::vector<std::vector<std::uint8_t>> receive(int timeout_ms) override;

    /// The channel underneath: its faults, counters and copies in flight.
    const LossyChannel& channel() const { return channel_; }

private:
    LossyChannel channel_;
    double now_s_ = 0.0;
};

}  // namespace exchange
}  // namespace crmap
