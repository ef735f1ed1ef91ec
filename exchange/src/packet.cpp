// Packets (packet.h): the shared header and MAC, delta packets and scan packets.
#include "crmap/exchange/packet.h"

#include <sodium.h>

#include <algorithm>
#include <cmath>
#include <string>
#include <tuple>
#include <unordered_map>

#include "crmap/errors.h"
#include "crypto.h"
#include "wire.h"

namespace crmap {
namespace exchange {

using namespace wire;  // this file writes and reads the wire format

namespace {

// Versions: 2 keyed delta packets only along the axes their entries vary along; 3 adds the session.
constexpr std::uint8_t kVersion = kPacketVersion;
constexpr std::size_t kFixedHeaderBytes = 15;  // version, type/bits, origin, session, sequence, resolution, last
constexpr std::size_t kLastHeaderByte = kFixedHeaderBytes - 1;

// The MAC of a packet's bytes: HMAC-SHA-512-256, truncated (packet.h).
void packet_tag(const std::uint8_t* data, std::size_t size, const TeamKey& key, unsigned char out[32]) {
    crypto::ensure_sodium();
    static_assert(crypto_auth_hmacsha512256_KEYBYTES == 32, "team keys are 32 bytes");
    crypto_auth_hmacsha512256(out, data, size, key.data());
}

// The fixed header both packet types share, all under the tag: version, type and code bits, origin,
// session, sequence, resolution tag, and a byte the type defines (a delta packet's R in quarter nats).
void put_header(std::vector<std::uint8_t>& out, std::uint8_t type_and_bits, const PacketHeader& h, std::uint8_t last) {
    out.push_back(kVersion);
    out.push_back(type_and_bits);
    put_u16(out, h.origin);
    put_u32(out, h.session);
    put_u32(out, h.sequence);
    put_u16(out, h.resolution_tag);
    out.push_back(last);
}

void append_tag(std::vector<std::uint8_t>& out, const TeamKey& key, std::size_t tag_bytes) {
    unsigned char tag[32];
    packet_tag(out.data(), out.size(), key, tag);
    out.insert(out.end(), tag, tag + tag_bytes);
}

// Checks the tag (BadTag if it fails or the packet is too short for one), the version (WrongVersion)
// and reads the shared header; `body` is the size without the tag. The type-specific bytes 1 and
// kLastHeaderByte are the caller's to check.
PacketStatus open_packet(const std::uint8_t* data, std::size_t size, const TeamKey& key, std::size_t tag_bytes,
                         PacketHeader& h, std::size_t& body) {
    if (tag_bytes < 4 || tag_bytes > 32 || data == nullptr || size <= tag_bytes) return PacketStatus::BadTag;
    body = size - tag_bytes;
    unsigned char tag[32];
    packet_tag(data, body, key, tag);
    if (sodium_memcmp(tag, data + body, tag_bytes) != 0) return PacketStatus::BadTag;
    // Authentic: a team member wrote it. Parse defensively anyway (another version, a bug).
    if (data[0] != kVersion) return PacketStatus::WrongVersion;
    if (body < kFixedHeaderBytes + 4) return PacketStatus::Malformed;
    h.origin = std::uint16_t(data[2] | (data[3] << 8));
    h.session = get_u32(data + 4);
    h.sequence = get_u32(data + 8);
    h.resolution_tag = std::uint16_t(data[12] | (data[13] << 8));
    return h.resolution_tag == 0 ? PacketStatus::Malformed : PacketStatus::Applied;
}

}  // namespace

TeamKey team_key_from_passphrase(const std::string& passphrase) {
    crypto::ensure_sodium();
    TeamKey key{};
    crypto_generichash(key.data(), key.size(), reinterpret_cast<const unsigned char*>(passphrase.data()),
                       passphrase.size(), nullptr, 0);
    return key;
}

std::uint16_t resolution_tag(double voxel_size_m) {
    const double tenths = voxel_size_m * 1e4;
    const double r = std::nearbyint(tenths);
    if (!(r >= 1.0 && r <= 65535.0 && std::fabs(tenths - r) < 1e-6 * r))
        throw ConfigError("voxel size " + std::to_string(voxel_size_m) +
                          " m is not a whole number of tenth millimetres up to 6.5535 m: it has no resolution tag");
    return std::uint16_t(r);
}

std::string to_string(PacketStatus s) {
    switch (s) {
    case PacketStatus::Applied: return "applied";
    case PacketStatus::Duplicate: return "duplicate";
    case PacketStatus::Stale: return "stale";
    case PacketStatus::BadTag: return "bad tag";
    case PacketStatus::Malformed: return "malformed";
    case PacketStatus::WrongVersion: return "wrong version";
    case PacketStatus::UnknownOrigin: return "unknown origin";
    case PacketStatus::OwnOrigin: return "own origin";
    case PacketStatus::WrongResolution: return "wrong resolution";
    case PacketStatus::Unsupported: return "unsupported";
    case PacketStatus::Overloaded: return "overloaded";
    }
    return "?";
}

// ---------------------------------------------------------------------------------------------------
// Delta packets

std::vector<std::uint8_t> encode_packet(const PacketHeader& header, std::vector<DeltaEntry> entries, const TeamKey& key,
                                        std::size_t tag_bytes) {
    const FactorCodec codec(header.codec);
    if (tag_bytes < 4 || tag_bytes > 32) throw ConfigError("packet: tag_bytes must be in [4, 32], got " + std::to_string(tag_bytes));
    if (entries.empty()) throw ConfigError("packet: no entries");
    std::uint64_t total_factors = 0;
    for (const DeltaEntry& e : entries) {
        if (!in_delta_range(e.voxel)) throw ConfigError("packet: a voxel index is beyond the delta range ±2^20");
        if (e.code >= codec.num_codes()) throw ConfigError("packet: code " + std::to_string(e.code) + " is beyond the codec");
        if (e.count == 0 || e.count > kMaxEntryCount) throw ConfigError("packet: an entry's count must be in [1, 65535]");
        total_factors += e.count;
    }
    if (total_factors > kMaxPacketFactors)
        throw ConfigError("packet: " + std::to_string(total_factors) + " factors exceed the packet limit of 2^20");
    // (Morton key, code) → count, merged.
    std::vector<std::pair<std::uint64_t, std::uint32_t>> keyed;
    std::vector<std::uint32_t> counts;
    {
        std::vector<std::tuple<std::uint64_t, std::uint32_t, std::uint32_t>> all(entries.size());
        for (std::size_t n = 0; n < entries.size(); ++n) all[n] = {morton(entries[n].voxel), entries[n].code, entries[n].count};
        std::sort(all.begin(), all.end());
        for (const auto& [m, c, k] : all) {
            if (!keyed.empty() && keyed.back().first == m && keyed.back().second == c &&
                std::uint64_t(counts.back()) + k <= kMaxEntryCount) {
                counts.back() += k;
            } else {
                keyed.push_back({m, c});
                counts.push_back(k);
            }
        }
    }

    std::vector<std::uint8_t> out;
    put_header(out, std::uint8_t(header.codec.code_bits - 4), header, std::uint8_t(std::lround(header.codec.max_abs_log_ratio * 4.0)));
    put_varint(out, keyed.size());
    const VoxelIndex first = from_morton(keyed[0].first);
    for (std::int32_t x : {first.i, first.j, first.k}) put_varint(out, zigzag(x));

    // The axes the entries vary along, then key deltas over those axes, then the codes as ranks in a
    // table of the distinct codes, most frequent first.
    unsigned axes = 0;
    for (const auto& kc : keyed) {
        const VoxelIndex v = from_morton(kc.first);
        axes |= (v.i != first.i ? 1u : 0u) | (v.j != first.j ? 2u : 0u) | (v.k != first.k ? 4u : 0u);
    }
    std::vector<std::uint64_t> deltas;
    for (std::size_t n = 1; n < keyed.size(); ++n)
        deltas.push_back(reduced_key(from_morton(keyed[n].first), axes) - reduced_key(from_morton(keyed[n - 1].first), axes));
    std::unordered_map<std::uint32_t, std::size_t> freq;
    for (const auto& kc : keyed) ++freq[kc.second];
    std::vector<std::pair<std::size_t, std::uint32_t>> by_freq;
    for (const auto& fc : freq) by_freq.push_back({fc.second, fc.first});
    std::sort(by_freq.begin(), by_freq.end(), [](const auto& x, const auto& y) {
        return x.first != y.first ? x.first > y.first : x.second < y.second;
    });
    std::unordered_map<std::uint32_t, std::uint64_t> rank;
    for (std::size_t r = 0; r < by_freq.size(); ++r) rank[by_freq[r].second] = r;
    std::vector<std::uint64_t> ranks;
    for (const auto& kc : keyed) ranks.push_back(rank[kc.second]);

    BitWriter w;
    w.put(axes, 3);
    const int k_keys = best_rice_parameter(deltas, 63);
    w.put(std::uint64_t(k_keys), 6);
    for (std::uint64_t d : deltas) w.rice(d, k_keys);
    const int bits = header.codec.code_bits;
    w.put(std::uint64_t(by_freq.size() - 1), bits);
    for (const auto& fc : by_freq) w.put(fc.second, bits);
    const int k_ranks = best_rice_parameter(ranks, 12);
    w.put(std::uint64_t(k_ranks), 4);
    for (std::uint64_t r : ranks) w.rice(r, k_ranks);
    std::vector<std::uint64_t> extra(counts.size());
    for (std::size_t n = 0; n < counts.size(); ++n) extra[n] = counts[n] - 1;
    const int k_counts = best_rice_parameter(extra, 15);
    w.put(std::uint64_t(k_counts), 4);
    for (std::uint64_t c : extra) w.rice(c, k_counts);
    out.insert(out.end(), w.bytes().begin(), w.bytes().end());
    append_tag(out, key, tag_bytes);
    return out;
}

PacketStatus decode_packet(const std::uint8_t* data, std::size_t size, const TeamKey& key, std::size_t tag_bytes,
                           DecodedPacket& out) {
    DecodedPacket p;
    std::size_t body = 0;
    const PacketStatus opened = open_packet(data, size, key, tag_bytes, p.header, body);
    if (opened != PacketStatus::Applied) return opened;
    if (data[1] > 8 || data[kLastHeaderByte] == 0) return PacketStatus::Malformed;  // type 0, 4..12 bits; R > 0
    p.header.codec.code_bits = int(data[1]) + 4;
    p.header.codec.max_abs_log_ratio = data[kLastHeaderByte] / 4.0;
    std::size_t pos = kFixedHeaderBytes;
    std::uint64_t count;
    if (!get_varint(data, body, pos, count) || count == 0 || count > 8 * body) return PacketStatus::Malformed;
    std::int64_t first[3];
    for (std::int64_t& x : first) {
        std::uint64_t z;
        if (!get_varint(data, body, pos, z)) return PacketStatus::Malformed;
        x = unzigzag(z);
        if (x < -kMaxDeltaIndex || x > kMaxDeltaIndex) return PacketStatus::Malformed;
    }
    const VoxelIndex first_voxel{std::int32_t(first[0]), std::int32_t(first[1]), std::int32_t(first[2])};
    BitReader r(data + pos, body - pos);
    std::uint64_t axes, k_keys;
    if (!r.get(3, axes) || !r.get(6, k_keys)) return PacketStatus::Malformed;
    std::vector<std::uint64_t> keys(static_cast<std::size_t>(count));
    keys[0] = reduced_key(first_voxel, unsigned(axes));
    const std::uint64_t key_limit = std::uint64_t(1) << (21 * axis_count(unsigned(axes)));
    for (std::size_t n = 1; n < keys.size(); ++n) {
        std::uint64_t d;
        if (!r.rice(int(k_keys), d) || d >= key_limit - keys[n - 1]) return PacketStatus::Malformed;
        keys[n] = keys[n - 1] + d;
    }
    const FactorCodec codec(p.header.codec);
    const int bits = p.header.codec.code_bits;
    std::uint64_t table_size;
    if (!r.get(bits, table_size)) return PacketStatus::Malformed;
    ++table_size;
    if (table_size > count) return PacketStatus::Malformed;
    std::vector<std::uint32_t> table(static_cast<std::size_t>(table_size));
    for (std::uint32_t& c : table) {
        std::uint64_t v;
        if (!r.get(bits, v)) return PacketStatus::Malformed;
        c = std::uint32_t(v);
    }
    {
        std::vector<std::uint32_t> sorted = table;
        std::sort(sorted.begin(), sorted.end());
        if (std::adjacent_find(sorted.begin(), sorted.end()) != sorted.end()) return PacketStatus::Malformed;
    }
    std::uint64_t k_ranks;
    if (!r.get(4, k_ranks)) return PacketStatus::Malformed;
    p.entries.resize(std::size_t(count));
    for (std::size_t n = 0; n < keys.size(); ++n) {
        std::uint64_t rank;
        if (!r.rice(int(k_ranks), rank) || rank >= table_size) return PacketStatus::Malformed;
        const VoxelIndex v = from_reduced_key(keys[n], unsigned(axes), first_voxel);
        if (reduced_key(v, unsigned(axes)) != keys[n] || !in_delta_range(v)) return PacketStatus::Malformed;
        p.entries[n] = {v, table[std::size_t(rank)], 1};
        // Entries of one voxel come in code order (the encoder's sort).
        if (n > 0 && keys[n] == keys[n - 1] && p.entries[n].code < p.entries[n - 1].code) return PacketStatus::Malformed;
    }
    std::uint64_t k_counts, total_factors = 0;
    if (!r.get(4, k_counts)) return PacketStatus::Malformed;
    for (DeltaEntry& e : p.entries) {
        std::uint64_t extra;
        if (!r.rice(int(k_counts), extra) || extra >= kMaxEntryCount) return PacketStatus::Malformed;
        e.count = std::uint32_t(extra + 1);
        total_factors += e.count;
    }
    if (total_factors > kMaxPacketFactors) return PacketStatus::Malformed;
    if (!r.at_padded_end()) return PacketStatus::Malformed;
    out = std::move(p);
    return PacketStatus::Applied;
}

// ---------------------------------------------------------------------------------------------------
// Scan packets

namespace {
constexpr std::uint8_t kScanType = 1;  // high nibble of byte 1
constexpr double kTwoPi = 6.283185307179586;
}  // namespace

bool is_scan_packet(const std::uint8_t* data, std::size_t size) {
    return data != nullptr && size > 1 && data[0] == kVersion && (data[1] >> 4) == kScanType;
}

std::vector<std::uint8_t> encode_scan_packet(const PacketHeader& header, const PlanarScan& scan, const TeamKey& key,
                                             std::size_t tag_bytes) {
    if (tag_bytes < 4 || tag_bytes > 32) throw ConfigError("scan packet: tag_bytes must be in [4, 32], got " + std::to_string(tag_bytes));
    if (scan.ranges_m.empty()) throw ConfigError("scan packet: no beams");
    for (double v : {scan.x_m, scan.y_m, scan.theta_rad, scan.first_angle_rad, scan.angle_step_rad})
        if (!std::isfinite(v)) throw ConfigError("scan packet: the pose or beam angles are not finite");
    if (std::fabs(scan.x_m) > 2e6 || std::fabs(scan.y_m) > 2e6) throw ConfigError("scan packet: position beyond ±2000 km");
    if (std::fabs(scan.first_angle_rad) > 3.2 || scan.angle_step_rad < 0.0 || scan.angle_step_rad > 0.6)
        throw ConfigError("scan packet: beam angles outside [-3.2, 3.2] rad, step outside [0, 0.6] rad");
    std::vector<std::uint64_t> cm;
    for (double r : scan.ranges_m) {
        if (!(r >= 0.0 && r <= 655.35)) throw ConfigError("scan packet: a range is outside [0, 655.35] m");
        cm.push_back(std::uint64_t(std::lround(r * 100.0)));
    }
    std::vector<std::uint8_t> out;
    put_header(out, std::uint8_t(kScanType << 4), header, 0);  // no codec
    put_varint(out, zigzag(std::llround(scan.x_m * 1000.0)));
    put_varint(out, zigzag(std::llround(scan.y_m * 1000.0)));
    double theta = std::fmod(scan.theta_rad, kTwoPi);
    if (theta < 0.0) theta += kTwoPi;
    put_u16(out, std::uint16_t(std::lround(theta / kTwoPi * 65536.0) & 0xffff));
    put_varint(out, zigzag(std::llround(scan.first_angle_rad * 1e4)));
    put_varint(out, std::uint64_t(std::llround(scan.angle_step_rad * 1e5)));
    put_varint(out, cm.size());
    std::vector<std::uint64_t> deltas;
    for (std::size_t n = 1; n < cm.size(); ++n) deltas.push_back(zigzag(std::int64_t(cm[n]) - std::int64_t(cm[n - 1])));
    BitWriter w;
    w.put(cm[0], 16);
    const int k = best_rice_parameter(deltas, 16);
    w.put(std::uint64_t(k), 5);
    for (std::uint64_t d : deltas) w.rice(d, k);
    out.insert(out.end(), w.bytes().begin(), w.bytes().end());
    append_tag(out, key, tag_bytes);
    return out;
}

PacketStatus decode_scan_packet(const std::uint8_t* data, std::size_t size, const TeamKey& key, std::size_t tag_bytes,
                                PacketHeader& header, PlanarScan& out) {
    PacketHeader h;
    std::size_t body = 0;
    const PacketStatus opened = open_packet(data, size, key, tag_bytes, h, body);
    if (opened != PacketStatus::Applied) return opened;
    if (data[1] != (kScanType << 4) || data[kLastHeaderByte] != 0) return PacketStatus::Malformed;
    std::size_t pos = kFixedHeaderBytes;
    std::uint64_t zx, zy, za, step, count;
    if (!get_varint(data, body, pos, zx) || !get_varint(data, body, pos, zy) || pos + 2 > body) return PacketStatus::Malformed;
    const std::uint16_t th = std::uint16_t(data[pos] | (data[pos + 1] << 8));
    pos += 2;
    if (!get_varint(data, body, pos, za) || !get_varint(data, body, pos, step) || !get_varint(data, body, pos, count))
        return PacketStatus::Malformed;
    if (zx > 4000000000ULL || zy > 4000000000ULL || za > 64000 || step > 60000 || count == 0 || count > 8 * body)
        return PacketStatus::Malformed;
    const std::int64_t x = unzigzag(zx), y = unzigzag(zy), a = unzigzag(za);
    PlanarScan s;
    s.x_m = double(x) / 1000.0;
    s.y_m = double(y) / 1000.0;
    s.theta_rad = double(th) / 65536.0 * kTwoPi;
    s.first_angle_rad = double(a) / 1e4;
    s.angle_step_rad = double(step) / 1e5;
    BitReader r(data + pos, body - pos);
    std::uint64_t first, k;
    if (!r.get(16, first) || !r.get(5, k) || k > 16) return PacketStatus::Malformed;
    std::int64_t v = std::int64_t(first);
    s.ranges_m.push_back(double(v) / 100.0);
    for (std::uint64_t n = 1; n < count; ++n) {
        std::uint64_t d;
        // A step between 1 cm ranges is at most ±65535 (zigzag ≤ 131071); larger is malformed (and would
        // overflow: found by fuzz_delta).
        if (!r.rice(int(k), d) || d > 131071) return PacketStatus::Malformed;
        v += unzigzag(d);
        if (v < 0 || v > 65535) return PacketStatus::Malformed;
        s.ranges_m.push_back(double(v) / 100.0);
    }
    if (!r.at_padded_end()) return PacketStatus::Malformed;
    header = h;
    out = std::move(s);
    return PacketStatus::Applied;
}

}  // namespace exchange
}  // namespace crmap
