// The fault-injecting UDP relay (relay.h).
#include "crmap/exchange/relay.h"

#include <arpa/inet.h>
#include <ifaddrs.h>
#include <net/if.h>
#include <netinet/in.h>

#include <string>

#include "crmap/errors.h"

namespace crmap {
namespace exchange {

void RelayOptions::validate() const {
    if (forward_to.empty()) throw ConfigError("relay: forward_to needs at least one destination");
    for (const UdpEndpoint& e : forward_to)
        if (e.port == 0) throw ConfigError("relay: destination " + e.host + " has port 0");
    if (receive_buffer_bytes == 0) throw ConfigError("relay: receive_buffer_bytes must be > 0");
    if (max_queue_packets == 0 || max_queue_bytes == 0)
        throw ConfigError("relay: max_queue_packets and max_queue_bytes must be > 0 (the delay queue is bounded)");
    faults.validate();
}

namespace {
// Whether datagrams sent to a dotted IPv4 address reach this machine: one of its interfaces' addresses
// (loopback included), 0.0.0.0 (Linux delivers it locally), the limited broadcast 255.255.255.255 or an
// interface's broadcast address.
bool reaches_this_machine(const std::string& host) {
    in_addr a{};
    if (::inet_pton(AF_INET, host.c_str(), &a) != 1) return false;
    const std::uint32_t h = ntohl(a.s_addr);
    if ((h >> 24) == 127 || h == 0 || h == 0xFFFFFFFFu) return true;
    ifaddrs* list = nullptr;
    if (::getifaddrs(&list) != 0) return false;
    bool own = false;
    auto same = [&](const sockaddr* s) {
        return s && s->sa_family == AF_INET && reinterpret_cast<const sockaddr_in*>(s)->sin_addr.s_addr == a.s_addr;
    };
    for (const ifaddrs* i = list; i && !own; i = i->ifa_next)
        own = same(i->ifa_addr) || ((i->ifa_flags & IFF_BROADCAST) && same(i->ifa_broadaddr));
    ::freeifaddrs(list);
    return own;
}
// Whether a dotted IPv4 address is a broadcast address: the limited broadcast or an interface's.
bool is_broadcast(const std::string& host) {
    in_addr a{};
    if (::inet_pton(AF_INET, host.c_str(), &a) != 1) return false;
    if (ntohl(a.s_addr) == 0xFFFFFFFFu) return true;
    ifaddrs* list = nullptr;
    if (::getifaddrs(&list) != 0) return false;
    bool broadcast = false;
    for (const ifaddrs* i = list; i && !broadcast; i = i->ifa_next)
        broadcast = (i->ifa_flags & IFF_BROADCAST) && i->ifa_broadaddr && i->ifa_broadaddr->sa_family == AF_INET &&
                    reinterpret_cast<const sockaddr_in*>(i->ifa_broadaddr)->sin_addr.s_addr == a.s_addr;
    ::freeifaddrs(list);
    return broadcast;
}
}  // namespace

UdpRelay::UdpRelay(const RelayOptions& options) : options_(options), start_(std::chrono::steady_clock::now()) {
    options_.validate();
    // Resolve now: a destination that cannot be reached by name fails at start, not at the first packet.
    for (UdpEndpoint& e : options_.forward_to) e = resolve_endpoint(e);
    options_.listen = resolve_endpoint(options_.listen);
    // Without broadcast allowed the system refuses every send to a broadcast address: say so at start.
    if (!options_.broadcast)
        for (const UdpEndpoint& e : options_.forward_to)
            if (is_broadcast(e.host))
                throw ConfigError("relay: destination " + e.host + ":" + std::to_string(e.port) +
                                  " is a broadcast address; allow broadcast (RelayOptions::broadcast, --broadcast) to send there");
    socket_ = std::make_unique<UdpSocket>(options_.listen, options_.broadcast);
    socket_->set_receive_buffer(options_.receive_buffer_bytes);
    // A destination that is the relay's own socket would send every datagram back to it, forever.
    const UdpEndpoint self = socket_->local();
    for (const UdpEndpoint& e : options_.forward_to)
        if (e.port == self.port && (e.host == self.host || e.host == "0.0.0.0" || (self.host == "0.0.0.0" && reaches_this_machine(e.host))))
            throw ConfigError("relay: destination " + e.host + ":" + std::to_string(e.port) +
                              " is the relay's own listening socket; every datagram would come back to it");
    for (std::size_t i = 0; i < options_.forward_to.size(); ++i) {
        ChannelOptions link = options_.faults;
        link.seed = options_.faults.seed + i;
        link.max_pending_packets = options_.max_queue_packets;
        link.max_pending_bytes = options_.max_queue_bytes;
        links_.emplace_back(link);
    }
}

UdpEndpoint UdpRelay::local() const { return socket_->local(); }

double UdpRelay::now_s() const { return std::chrono::duration<double>(std::chrono::steady_clock::now() - start_).count(); }

std::size_t UdpRelay::step(int timeout_ms) {
    const auto arrived = socket_->receive(timeout_ms);
    stats_.received += arrived.size();
    const double now = now_s();
    for (std::size_t i = 0; i < links_.size(); ++i) {
        for (const auto& datagram : arrived) links_[i].send(datagram, now);
        for (const auto& copy : links_[i].receive(now)) {
            try {
                socket_->send_to(copy, options_.forward_to[i]);
                ++stats_.forwarded;
            } catch (const IoError&) {
                ++stats_.send_errors;  // e.g. no route: a relay outlives a receiver that went away
            }
        }
    }
    return arrived.size();
}

RelayStats UdpRelay::stats() const {
    RelayStats s = stats_;
    for (const LossyChannel& l : links_) s.links.push_back(l.stats());
    return s;
}

std::size_t UdpRelay::pending_bytes() const {
    std::size_t n = 0;
    for (const LossyChannel& l : links_) n += l.pending_bytes();
    return n;
}

std::size_t UdpRelay::pending() const {
    std::size_t n = 0;
    for (const LossyChannel& l : links_) n += l.pending();
    return n;
}

}  // namespace exchange
}  // namespace crmap
