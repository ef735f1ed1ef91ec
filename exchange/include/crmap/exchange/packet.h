// Packets of the map-sharing protocol (docs/exchange-protocol.md): small self-contained authenticated
// byte strings, each a delta (a multiset of (voxel, factor code)) or a planar scan with its pose, under
// a header that says who sent it and when, and a team MAC. Factors commute, so the order of packets
// does not matter to the model; they are not idempotent, so the receiver (receiver.h) applies each
// packet at most once, by its (origin, session, sequence).
#pragma once

#include <array>
#include <cstddef>
#include <cstdint>
#include <string>
#include <vector>

#include "crmap/exchange/codec.h"
#include "crmap/map.h"

namespace crmap {
namespace exchange {

/// A team's shared secret: packets carry a keyed MAC (HMAC-SHA-512-256, libsodium) truncated to
/// tag_bytes.
using TeamKey = std::array<unsigned char, 32>;
/// A key from a passphrase (BLAKE2b of it; for tests and simulations: real teams distribute 32 random
/// bytes).
TeamKey team_key_from_passphrase(const std::string& passphrase);

/// `count` equal quantised factors for one voxel (a bin of its code histogram).
struct DeltaEntry {
    VoxelIndex voxel;
    std::uint32_t code = 0;
    std::uint32_t count = 1;  ///< 1..kMaxEntryCount
};

/// Largest count one entry carries.
constexpr std::uint32_t kMaxEntryCount = 65535;
/// Largest number of factors (the sum of its counts) one packet carries: bounds what a receiver
/// expands a packet into, whoever wrote it.
constexpr std::uint64_t kMaxPacketFactors = std::uint64_t(1) << 20;

/// The packet version this library writes and reads (3: the header carries a sender session). Packets
/// of version 2 (no session) are authenticated but refused as WrongVersion: without a session a
/// receiver cannot tell a restarted sender from a replay (docs/exchange-protocol.md).
constexpr std::uint8_t kPacketVersion = 3;

/// What identifies a packet and how to read it. The resolution tag is the voxel size in tenths of a
/// millimetre: a receiver drops packets of another resolution. A packet is identified by (origin,
/// session, sequence): a sender draws a new session each time it starts, and numbers its packets
/// within the session (serial-number arithmetic, RFC 1982: sequences may wrap from 2^32 − 1 to 0).
struct PacketHeader {
    std::uint16_t origin = 0;
    std::uint32_t session = 0;
    std::uint32_t sequence = 0;
    std::uint16_t resolution_tag = 0;
    CodecOptions codec;
};

/// Identifies one packet.
struct PacketId {
    std::uint16_t origin = 0;
    std::uint32_t sequence = 0;
    std::uint32_t session = 0;
    bool operator==(const PacketId& o) const { return origin == o.origin && session == o.session && sequence == o.sequence; }
    bool operator<(const PacketId& o) const {
        if (origin != o.origin) return origin < o.origin;
        return session != o.session ? session < o.session : sequence < o.sequence;
    }
};

/// The resolution tag of a voxel size (throws ConfigError unless it is a positive whole number of tenth
/// millimetres up to 6.5535 m).
std::uint16_t resolution_tag(double voxel_size_m);

/// Largest |voxel index| a delta carries (keys are 21-bit Morton coordinates): ±2^20 voxels, 104 km at
/// 0.1 m.
constexpr std::int32_t kMaxDeltaIndex = (1 << 20) - 1;

/// Encodes one packet: version, header, the first key absolute, Morton-ordered key deltas,
/// frequency-ranked factor codes and counts, Rice-coded with per-packet parameters, then the tag.
/// Entries are sorted into Morton order and equal (voxel, code) entries merged up to kMaxEntryCount.
/// Throws ConfigError for no entries, an index beyond kMaxDeltaIndex, a code beyond the codec, a count
/// outside [1, kMaxEntryCount], more than kMaxPacketFactors factors in all, or tag_bytes outside [4, 32].
std::vector<std::uint8_t> encode_packet(const PacketHeader& header, std::vector<DeltaEntry> entries, const TeamKey& key,
                                        std::size_t tag_bytes);

/// Why a packet was or was not accepted.
enum class PacketStatus {
    Applied,          ///< decoded and staged (receive) or applied
    Duplicate,        ///< this origin and sequence were seen already
    Stale,            ///< older than the deduplication window: could be a duplicate, so dropped
    BadTag,           ///< too short for a tag, or the MAC does not match: forged or corrupted
    Malformed,        ///< authentic but not a valid packet of this version
    WrongVersion,     ///< authentic but of another packet version (kPacketVersion)
    UnknownOrigin,    ///< not in the team
    OwnOrigin,        ///< our own evidence relayed back to us
    WrongResolution,  ///< a delta packet of another voxel size (scan packets, in metres, fit every map)
    Unsupported,      ///< a scan packet, and the receiver has no scan handler
    Overloaded,       ///< its origin's staged evidence would exceed ReceiverOptions::max_staged_factors
};
/// The status in words ("applied", "bad tag", ...).
std::string to_string(PacketStatus status);

/// A decoded packet.
struct DecodedPacket {
    PacketHeader header;
    std::vector<DeltaEntry> entries;  ///< in Morton order, then code order
};

/// Verifies the tag, then parses; never throws for bad input. Returns Applied with `out` filled, or
/// BadTag / WrongVersion / Malformed.
PacketStatus decode_packet(const std::uint8_t* data, std::size_t size, const TeamKey& key, std::size_t tag_bytes,
                           DecodedPacket& out);

/// A planar range scan with the pose it was taken at (scan mode, the pose-graph idea of exchange.md):
/// beam n points at theta_rad + first_angle_rad + n·angle_step_rad from (x_m, y_m) in the plane z = 0.
/// On the wire: positions to 1 mm, angles to 2π/65536 (θ) and 1e-5 rad (beams), ranges to 1 cm as
/// Rice-coded differences of neighbouring beams.
struct PlanarScan {
    double x_m = 0.0, y_m = 0.0, theta_rad = 0.0;
    double first_angle_rad = 0.0, angle_step_rad = 0.0;
    std::vector<double> ranges_m;  ///< finite, in [0, 655.35]
};

/// Encodes a scan packet (the same header and tag as a delta packet, type 1). Throws ConfigError for no
/// beams, a non-finite pose or a range outside [0, 655.35] m.
std::vector<std::uint8_t> encode_scan_packet(const PacketHeader& header, const PlanarScan& scan, const TeamKey& key,
                                             std::size_t tag_bytes);
/// Verifies and parses a scan packet; never throws for bad input (Applied, BadTag, WrongVersion or
/// Malformed).
PacketStatus decode_scan_packet(const std::uint8_t* data, std::size_t size, const TeamKey& key, std::size_t tag_bytes,
                                PacketHeader& header, PlanarScan& out);
/// Whether an authentic-looking packet is a scan packet (its type field; the tag is not checked).
bool is_scan_packet(const std::uint8_t* data, std::size_t size);

}  // namespace exchange
}  // namespace crmap
