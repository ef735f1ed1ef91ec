// UDP sockets for map deltas (udp.h), POSIX.
#include "crmap/exchange/udp.h"

#include <arpa/inet.h>
#include <netdb.h>
#include <netinet/in.h>
#include <poll.h>
#include <sys/socket.h>
#include <unistd.h>

#include <cerrno>
#include <cstring>

#include "crmap/errors.h"

namespace crmap {
namespace exchange {

namespace {

sockaddr_in address_of(const UdpEndpoint& e) {
    sockaddr_in a{};
    a.sin_family = AF_INET;
    a.sin_port = htons(e.port);
    if (inet_pton(AF_INET, e.host.c_str(), &a.sin_addr) != 1)
        throw ConfigError("udp: '" + e.host + "' is not an IPv4 address in dotted form");
    return a;
}

std::string describe(const UdpEndpoint& e) { return e.host + ":" + std::to_string(e.port); }

[[noreturn]] void fail(const std::string& what) { throw IoError("udp: " + what + ": " + std::strerror(errno)); }

}  // namespace

UdpEndpoint resolve_endpoint(const UdpEndpoint& e) {
    in_addr dotted{};
    if (inet_pton(AF_INET, e.host.c_str(), &dotted) == 1) return e;
    addrinfo hints{};
    hints.ai_family = AF_INET;
    hints.ai_socktype = SOCK_DGRAM;
    addrinfo* found = nullptr;
    const int r = e.host.empty() ? EAI_NONAME : ::getaddrinfo(e.host.c_str(), nullptr, &hints, &found);
    if (r != 0 || found == nullptr)
        throw ConfigError("udp: host '" + e.host + "' does not resolve to an IPv4 address: " + (r != 0 ? gai_strerror(r) : "no address"));
    char host[INET_ADDRSTRLEN] = {};
    inet_ntop(AF_INET, &reinterpret_cast<const sockaddr_in*>(found->ai_addr)->sin_addr, host, sizeof host);
    ::freeaddrinfo(found);
    return {host, e.port};
}

UdpSocket::UdpSocket(const UdpEndpoint& bind_to, bool broadcast, const std::string& multicast_group,
                     const std::string& interface_address) {
    const sockaddr_in a = address_of(bind_to);
    const sockaddr_in iface = address_of({interface_address, 0});
    fd_ = ::socket(AF_INET, SOCK_DGRAM | SOCK_CLOEXEC, 0);
    if (fd_ < 0) fail("socket");
    try {
        const int one = 1;
        if (::setsockopt(fd_, SOL_SOCKET, SO_REUSEADDR, &one, sizeof one) != 0) fail("SO_REUSEADDR");
        if (broadcast && ::setsockopt(fd_, SOL_SOCKET, SO_BROADCAST, &one, sizeof one) != 0) fail("SO_BROADCAST");
        if (::bind(fd_, reinterpret_cast<const sockaddr*>(&a), sizeof a) != 0) fail("bind " + describe(bind_to));
        if (iface.sin_addr.s_addr != htonl(INADDR_ANY) &&
            ::setsockopt(fd_, IPPROTO_IP, IP_MULTICAST_IF, &iface.sin_addr, sizeof iface.sin_addr) != 0)
            fail("IP_MULTICAST_IF " + interface_address);
        if (!multicast_group.empty()) {
            ip_mreq m{};
            if (inet_pton(AF_INET, multicast_group.c_str(), &m.imr_multiaddr) != 1)
                throw ConfigError("udp: '" + multicast_group + "' is not an IPv4 multicast group");
            m.imr_interface = iface.sin_addr;
            if (::setsockopt(fd_, IPPROTO_IP, IP_ADD_MEMBERSHIP, &m, sizeof m) != 0) fail("join " + multicast_group);
            const unsigned char loop = 1;
            if (::setsockopt(fd_, IPPROTO_IP, IP_MULTICAST_LOOP, &loop, sizeof loop) != 0) fail("IP_MULTICAST_LOOP");
        }
    } catch (...) {
        ::close(fd_);
        throw;
    }
}

UdpSocket::~UdpSocket() {
    if (fd_ >= 0) ::close(fd_);
}

UdpEndpoint UdpSocket::local() const {
    sockaddr_in a{};
    socklen_t n = sizeof a;
    if (::getsockname(fd_, reinterpret_cast<sockaddr*>(&a), &n) != 0) fail("getsockname");
    char host[INET_ADDRSTRLEN] = {};
    inet_ntop(AF_INET, &a.sin_addr, host, sizeof host);
    return {host, ntohs(a.sin_port)};
}

std::size_t UdpSocket::set_receive_buffer(std::size_t bytes) {
    if (bytes == 0 || bytes > (std::size_t(1) << 30)) throw ConfigError("udp: receive buffer must be in 1 B..1 GiB, got " + std::to_string(bytes));
    const int n = int(bytes);
    // SO_RCVBUFFORCE ignores net.core.rmem_max but needs privilege; SO_RCVBUF is capped by it.
    if (::setsockopt(fd_, SOL_SOCKET, SO_RCVBUFFORCE, &n, sizeof n) != 0 && ::setsockopt(fd_, SOL_SOCKET, SO_RCVBUF, &n, sizeof n) != 0)
        fail("SO_RCVBUF");
    int granted = 0;
    socklen_t len = sizeof granted;
    if (::getsockopt(fd_, SOL_SOCKET, SO_RCVBUF, &granted, &len) != 0) fail("getsockopt SO_RCVBUF");
    return std::size_t(granted);
}

void UdpSocket::send_to(const std::vector<std::uint8_t>& packet, const UdpEndpoint& to) {
    if (packet.size() > 65507) throw ConfigError("udp: a datagram holds at most 65,507 bytes, got " + std::to_string(packet.size()));
    const sockaddr_in a = address_of(to);
    const ssize_t n = ::sendto(fd_, packet.data(), packet.size(), 0, reinterpret_cast<const sockaddr*>(&a), sizeof a);
    if (n < 0 || std::size_t(n) != packet.size()) fail("sendto " + describe(to));
}

std::vector<std::vector<std::uint8_t>> UdpSocket::receive(int timeout_ms, std::size_t max_packets) {
    std::vector<std::vector<std::uint8_t>> out;
    std::vector<std::uint8_t> buf(65536);
    int wait = timeout_ms > 0 ? timeout_ms : 0;  // a negative timeout is no wait, as on every link (poll() would block)
    while (out.size() < max_packets) {
        pollfd p{fd_, POLLIN, 0};
        const int r = ::poll(&p, 1, wait);
        if (r < 0) {
            if (errno == EINTR) continue;
            fail("poll");
        }
        if (r == 0) break;
        const ssize_t n = ::recv(fd_, buf.data(), buf.size(), MSG_DONTWAIT);
        if (n < 0) {
            if (errno == EAGAIN || errno == EWOULDBLOCK || errno == EINTR) continue;
            fail("recv");
        }
        out.emplace_back(buf.begin(), buf.begin() + n);
        wait = 0;  // take what else is queued without waiting again
    }
    return out;
}

UdpLink::UdpLink(const UdpEndpoint& bind, const std::vector<UdpEndpoint>& destinations, bool broadcast,
                 const std::string& multicast_group, const std::string& interface_address)
    : socket_(bind, broadcast, multicast_group, interface_address) {
    for (const UdpEndpoint& d : destinations) destinations_.push_back(resolve_endpoint(d));
}

void UdpLink::send(const std::vector<std::uint8_t>& packet) {
    for (const UdpEndpoint& d : destinations_) socket_.send_to(packet, d);
}

std::vector<std::vector<std::uint8_t>> UdpLink::receive(int timeout_ms) { return socket_.receive(timeout_ms, max_packets_); }

void UdpLink::set_max_packets(std::size_t max_packets) {
    if (max_packets == 0) throw ConfigError("udp: a link's max_packets must be at least 1");
    max_packets_ = max_packets;
}

}  // namespace exchange
}  // namespace crmap
