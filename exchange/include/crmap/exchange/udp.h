// UDP transport for map deltas: one self-contained packet per datagram, unicast, broadcast
// or IPv4 multicast, on real sockets. Packets are authenticated by their tag (delta.h), not by the
// socket: anything that arrives is handed on and the receiver decides.
#pragma once

#include <cstddef>
#include <cstdint>
#include <string>
#include <vector>

#include "crmap/exchange/link.h"

namespace crmap {
namespace exchange {

/// Where a datagram goes or came from.
struct UdpEndpoint {
    std::string host = "127.0.0.1";  ///< IPv4 address in dotted form
    std::uint16_t port = 0;
};

/// The endpoint with its host resolved to an IPv4 address in dotted form (a dotted address stays as
/// it is; a name is looked up with getaddrinfo). Throws ConfigError naming the host when it does not
/// resolve to an IPv4 address.
UdpEndpoint resolve_endpoint(const UdpEndpoint& endpoint);

/// A bound IPv4 UDP socket. Throws IoError naming the call and the address when the operating system
/// refuses (bad address, port in use, no such group).
class UdpSocket {
public:
    /// Binds to `bind` (port 0: any free port). `broadcast` allows sends to broadcast addresses. A
    /// non-empty `multicast_group` is joined on `interface_address` (0.0.0.0: the system's choice), with
    /// multicast looped back to this host; a `interface_address` other than 0.0.0.0 is also where this
    /// socket's multicast sends leave (e.g. 127.0.0.1 for tests on loopback).
    explicit UdpSocket(const UdpEndpoint& bind, bool broadcast = false, const std::string& multicast_group = "",
                       const std::string& interface_address = "0.0.0.0");
    ~UdpSocket();
    UdpSocket(const UdpSocket&) = delete;
    UdpSocket& operator=(const UdpSocket&) = delete;

    /// The bound address (the port the system chose for port 0).
    UdpEndpoint local() const;
    /// Asks for a receive buffer of `bytes` (beyond the system's cap where the process may, i.e. with
    /// CAP_NET_ADMIN) so that bursts wait in the kernel rather than being dropped; returns the size the
    /// kernel granted (Linux reports twice the payload room, for its bookkeeping).
    std::size_t set_receive_buffer(std::size_t bytes);
    /// Sends one datagram (at most 65,507 bytes; throws ConfigError beyond, IoError on failure).
    void send_to(const std::vector<std::uint8_t>& packet, const UdpEndpoint& to);
    /// Datagrams that arrive within timeout_ms (0 or less: only those already queued), up to max_packets.
    std::vector<std::vector<std::uint8_t>> receive(int timeout_ms, std::size_t max_packets = 1024);

private:
    int fd_ = -1;
};

/// A UdpSocket as a PacketLink (link.h): each packet sent goes to every destination (unicast, broadcast
/// or multicast group addresses) as one datagram; receive() takes the socket's datagrams.
class UdpLink final : public PacketLink {
public:
    /// Binds a socket as UdpSocket's constructor does (and throws as it does), and resolves every
    /// destination (resolve_endpoint: throws ConfigError for a host that is not IPv4). No destination:
    /// a link that only receives.
    UdpLink(const UdpEndpoint& bind, const std::vector<UdpEndpoint>& destinations, bool broadcast = false,
            const std::string& multicast_group = "", const std::string& interface_address = "0.0.0.0");

    /// UdpSocket::send_to every destination, in order.
    void send(const std::vector<std::uint8_t>& packet) override;
    /// UdpSocket::receive(timeout_ms), up to max_packets datagrams (1024 unless set_max_packets says).
    std::vector<std::vector<std::uint8_t>> receive(int timeout_ms) override;

    /// Bounds what one receive() returns (≥ 1; throws ConfigError for 0).
    void set_max_packets(std::size_t max_packets);
    /// The socket: its bound address, its receive buffer.
    UdpSocket& socket() { return socket_; }
    /// Where sends go, resolved.
    const std::vector<UdpEndpoint>& destinations() const { return destinations_; }

private:
    UdpSocket socket_;
    std::vector<UdpEndpoint> destinations_;
    std::size_t max_packets_ = 1024;
};

}  // namespace exchange
}  // namespace crmap
