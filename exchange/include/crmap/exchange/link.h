// The one shape every link of the map-sharing protocol has: hand a packet to it, take the packets
// that have arrived. A packet is a whole byte string (packet.h): links carry packets unchanged and
// neither order, deduplicate nor authenticate them (the receiver does). Implemented by DdsLink
// (dds.h), UdpLink (udp.h: a socket with the destinations its sends go to) and LossyLink (channel.h:
// the simulated channel on a simulated clock), so a robot's loop is written once for all of them.
#pragma once

#include <cstdint>
#include <vector>

namespace crmap {
namespace exchange {

/// A packet link: best effort, as a radio is (a packet sent may arrive never, late, or more than once).
class PacketLink {
public:
    virtual ~PacketLink() = default;

    /// Hands one packet to the link. Throws what the transport throws (ConfigError for a packet it
    /// cannot carry, IoError or BackendError when the system refuses).
    virtual void send(const std::vector<std::uint8_t>& packet) = 0;
    /// The packets that arrive within timeout_ms (0 or less: those already there), in arrival order; a
    /// link may return as soon as it has some.
    virtual std::vector<std::vector<std::uint8_t>> receive(int timeout_ms) = 0;
};

}  // namespace exchange
}  // namespace crmap
