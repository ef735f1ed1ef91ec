// DDS transport for map deltas, on Cyclone DDS: each packet is one sample of
// crmap_msgs::msg::dds_::MapDelta_ (exchange/msg/MapDelta.idl; the ROS 2 message crmap_msgs/msg/MapDelta,
// exchange/msg/MapDelta.msg) on the topic rt/<namespace>/map_delta, so a ROS 2 node can subscribe.
//
// QoS: best effort (a lost sample is a lost packet, as on the radio: the delta protocol needs no
// retransmission and a reliable writer would block behind a slow reader), volatile durability, keep
// last 256 samples per reader, XCDR1 data representation (final, keyless: what ROS 2 Humble's
// rmw_cyclonedds_cpp writes). Keep a packet ≤ 1344 bytes on lossy paths: best-effort DDS drops a whole
// sample when one fragment is lost.
#pragma once

#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include "crmap/exchange/link.h"

namespace crmap {
namespace exchange {

/// Whether this build has the DDS transport (Cyclone DDS found at build time).
bool dds_available();

/// A participant with one writer and one reader on rt/<ros_namespace>/map_delta, as a PacketLink
/// (link.h). Throws BackendError when the build has no DDS or Cyclone DDS refuses (naming the call and
/// its return code), ConfigError for a namespace that is not a ROS 2 name ([A-Za-z0-9_/], not empty).
class DdsLink final : public PacketLink {
public:
    explicit DdsLink(const std::string& ros_namespace, std::uint32_t domain_id = 0);
    ~DdsLink() override;
    DdsLink(const DdsLink&) = delete;
    DdsLink& operator=(const DdsLink&) = delete;

    /// The topic name on the wire ("rt/<namespace>/map_delta").
    const std::string& topic() const { return topic_; }
    /// The DDS type name as registered ("crmap_msgs::msg::dds_::MapDelta_").
    std::string type_name() const;
    /// Publishes one packet (best effort).
    void send(const std::vector<std::uint8_t>& packet) override;
    /// Samples from other writers (this link's own are ignored) that arrive within timeout_ms.
    std::vector<std::vector<std::uint8_t>> receive(int timeout_ms) override;

private:
    struct State;
    std::unique_ptr<State> s_;
    std::string topic_;
};

}  // namespace exchange
}  // namespace crmap
