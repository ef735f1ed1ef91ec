// Factor codes, packets, sender and receiver (delta.h, exchange.md).
#include "crmap/exchange/delta.h"

#include <fcntl.h>
#include <sodium.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <limits>
#include <mutex>
#include <sstream>

#include "crmap/errors.h"

namespace crmap {
namespace exchange {

namespace {

// Versions: 2 keyed delta packets only along the axes their entries vary along; 3 adds the session.
constexpr std::uint8_t kVersion = kPacketVersion;
constexpr std::size_t kFixedHeaderBytes = 15;  // version, type/bits, origin, session, sequence, resolution, last
constexpr std::size_t kLastHeaderByte = kFixedHeaderBytes - 1;
constexpr int kRiceEscape = 32;                // unary quotients of 32 or more switch to a length-prefixed value

void ensure_sodium() {
    static std::once_flag once;
    std::call_once(once, [] {
        if (sodium_init() < 0) throw BackendError("libsodium failed to initialise");
    });
}

// The MAC of a packet's bytes: HMAC-SHA-512-256, truncated (delta.h).
void packet_tag(const std::uint8_t* data, std::size_t size, const TeamKey& key, unsigned char out[32]) {
    ensure_sodium();
    static_assert(crypto_auth_hmacsha512256_KEYBYTES == 32, "team keys are 32 bytes");
    crypto_auth_hmacsha512256(out, data, size, key.data());
}

class BitWriter {
public:
    void put(std::uint64_t value, int bits) {
        for (int b = bits - 1; b >= 0; --b) put_bit(int((value >> b) & 1u));
    }
    void put_bit(int bit) {
        if (used_ == 0) bytes_.push_back(0);
        if (bit) bytes_.back() = std::uint8_t(bytes_.back() | (0x80u >> used_));
        used_ = (used_ + 1) & 7;
    }
    // Rice code with parameter k: the quotient in unary, then k low bits; quotients of kRiceEscape or
    // more are written as kRiceEscape ones, a 6-bit length and the value itself.
    void rice(std::uint64_t v, int k) {
        const std::uint64_t q = v >> k;
        if (q < std::uint64_t(kRiceEscape)) {
            for (std::uint64_t n = 0; n < q; ++n) put_bit(1);
            put_bit(0);
            put(v, k);
        } else {
            for (int n = 0; n < kRiceEscape; ++n) put_bit(1);
            int len = 1;
            while (len < 64 && (v >> len) != 0) ++len;
            put(std::uint64_t(len - 1), 6);
            put(v, len);
        }
    }
    std::vector<std::uint8_t>& bytes() { return bytes_; }

private:
    std::vector<std::uint8_t> bytes_;
    int used_ = 0;
};

std::size_t rice_bits(std::uint64_t v, int k) {
    const std::uint64_t q = v >> k;
    if (q < std::uint64_t(kRiceEscape)) return std::size_t(q) + 1 + std::size_t(k);
    int len = 1;
    while (len < 64 && (v >> len) != 0) ++len;
    return std::size_t(kRiceEscape) + 6 + std::size_t(len);
}

int best_rice_parameter(const std::vector<std::uint64_t>& values, int max_k) {
    int best = 0;
    std::size_t best_bits = std::numeric_limits<std::size_t>::max();
    for (int k = 0; k <= max_k; ++k) {
        std::size_t bits = 0;
        for (std::uint64_t v : values) bits += rice_bits(v, k);
        if (bits < best_bits) {
            best_bits = bits;
            best = k;
        }
    }
    return best;
}

class BitReader {
public:
    BitReader(const std::uint8_t* data, std::size_t size) : data_(data), size_(size) {}
    bool get_bit(int& bit) {
        if (pos_ >= 8 * size_) return false;
        bit = (data_[pos_ >> 3] >> (7 - (pos_ & 7))) & 1;
        ++pos_;
        return true;
    }
    bool get(int bits, std::uint64_t& value) {
        value = 0;
        for (int b = 0; b < bits; ++b) {
            int bit;
            if (!get_bit(bit)) return false;
            value = (value << 1) | std::uint64_t(bit);
        }
        return true;
    }
    bool rice(int k, std::uint64_t& value) {
        std::uint64_t q = 0;
        int bit = 1;
        while (q < std::uint64_t(kRiceEscape)) {
            if (!get_bit(bit)) return false;
            if (!bit) break;
            ++q;
        }
        if (q < std::uint64_t(kRiceEscape)) {
            std::uint64_t low;
            if (!get(k, low)) return false;
            if (k > 0 && (q >> (64 - k)) != 0) return false;
            value = (q << k) | low;
            return true;
        }
        std::uint64_t len;
        if (!get(6, len) || !get(int(len) + 1, value)) return false;
        return (value >> len) == 1;  // the shortest length: its top bit is set, so every value has one form
    }
    // The rest of the last byte must be zero padding.
    bool at_padded_end() const {
        if ((pos_ + 7) / 8 != size_) return false;
        for (std::size_t p = pos_; p < 8 * size_; ++p)
            if ((data_[p >> 3] >> (7 - (p & 7))) & 1) return false;
        return true;
    }

private:
    const std::uint8_t* data_;
    std::size_t size_;
    std::size_t pos_ = 0;
};

void put_u16(std::vector<std::uint8_t>& out, std::uint16_t v) {
    out.push_back(std::uint8_t(v & 0xff));
    out.push_back(std::uint8_t(v >> 8));
}
void put_u32(std::vector<std::uint8_t>& out, std::uint32_t v) {
    for (int b = 0; b < 4; ++b) out.push_back(std::uint8_t((v >> (8 * b)) & 0xff));
}
void put_varint(std::vector<std::uint8_t>& out, std::uint64_t v) {
    while (v >= 0x80) {
        out.push_back(std::uint8_t(v | 0x80));
        v >>= 7;
    }
    out.push_back(std::uint8_t(v));
}
bool get_varint(const std::uint8_t* data, std::size_t size, std::size_t& pos, std::uint64_t& v) {
    v = 0;
    for (int shift = 0; shift < 64; shift += 7) {
        if (pos >= size) return false;
        const std::uint8_t byte = data[pos++];
        v |= std::uint64_t(byte & 0x7f) << shift;
        if (!(byte & 0x80)) return shift == 0 || byte != 0;  // the shortest form only
    }
    return false;
}
std::uint64_t zigzag(std::int64_t v) { return (std::uint64_t(v) << 1) ^ std::uint64_t(v >> 63); }
std::int64_t unzigzag(std::uint64_t v) { return std::int64_t(v >> 1) ^ -std::int64_t(v & 1); }

// 21 bits per axis, interleaved (x lowest): neighbouring voxels get nearby codes, so sorted keys have
// small deltas.
std::uint64_t spread3(std::uint64_t v) {
    v &= 0x1fffff;
    v = (v | (v << 32)) & 0x1f00000000ffffULL;
    v = (v | (v << 16)) & 0x1f0000ff0000ffULL;
    v = (v | (v << 8)) & 0x100f00f00f00f00fULL;
    v = (v | (v << 4)) & 0x10c30c30c30c30c3ULL;
    v = (v | (v << 2)) & 0x1249249249249249ULL;
    return v;
}
std::uint64_t compact3(std::uint64_t v) {
    v &= 0x1249249249249249ULL;
    v = (v | (v >> 2)) & 0x10c30c30c30c30c3ULL;
    v = (v | (v >> 4)) & 0x100f00f00f00f00fULL;
    v = (v | (v >> 8)) & 0x1f0000ff0000ffULL;
    v = (v | (v >> 16)) & 0x1f00000000ffffULL;
    v = (v | (v >> 32)) & 0x1fffff;
    return v;
}
std::uint64_t morton(const VoxelIndex& v) {
    const std::uint64_t o = std::uint64_t(kMaxDeltaIndex) + 1;
    return spread3(std::uint64_t(std::int64_t(v.i) + std::int64_t(o))) |
           (spread3(std::uint64_t(std::int64_t(v.j) + std::int64_t(o))) << 1) |
           (spread3(std::uint64_t(std::int64_t(v.k) + std::int64_t(o))) << 2);
}
VoxelIndex from_morton(std::uint64_t m) {
    const std::int64_t o = std::int64_t(kMaxDeltaIndex) + 1;
    return {std::int32_t(std::int64_t(compact3(m)) - o), std::int32_t(std::int64_t(compact3(m >> 1)) - o),
            std::int32_t(std::int64_t(compact3(m >> 2)) - o)};
}
// Keys over the axes a packet varies along (bit 0: i, 1: j, 2: k): an axis on which every entry has
// the first entry's coordinate (the plane z = 0 of a 2-D LiDAR map) is left out of the interleave, so
// key deltas lose the bits that axis would spread between the others. Dropping a constant axis keeps
// the Morton order, so entries sorted by full keys are sorted by reduced keys too.
std::uint64_t spread2(std::uint64_t v) {
    v &= 0x1fffff;
    v = (v | (v << 16)) & 0x0000ffff0000ffffULL;
    v = (v | (v << 8)) & 0x00ff00ff00ff00ffULL;
    v = (v | (v << 4)) & 0x0f0f0f0f0f0f0f0fULL;
    v = (v | (v << 2)) & 0x3333333333333333ULL;
    v = (v | (v << 1)) & 0x5555555555555555ULL;
    return v;
}
std::uint64_t compact2(std::uint64_t v) {
    v &= 0x5555555555555555ULL;
    v = (v | (v >> 1)) & 0x3333333333333333ULL;
    v = (v | (v >> 2)) & 0x0f0f0f0f0f0f0f0fULL;
    v = (v | (v >> 4)) & 0x00ff00ff00ff00ffULL;
    v = (v | (v >> 8)) & 0x0000ffff0000ffffULL;
    v = (v | (v >> 16)) & 0x00000000ffffffffULL;
    return v;
}
int axis_count(unsigned axes) { return int(axes & 1u) + int((axes >> 1) & 1u) + int((axes >> 2) & 1u); }
std::uint64_t reduced_key(const VoxelIndex& v, unsigned axes) {
    if (axes == 7u) return morton(v);
    const std::int64_t o = std::int64_t(kMaxDeltaIndex) + 1;
    const std::int32_t c[3] = {v.i, v.j, v.k};
    std::uint64_t kept[3] = {0, 0, 0};
    int n = 0;
    for (int a = 0; a < 3; ++a)
        if ((axes >> a) & 1u) kept[n++] = std::uint64_t(std::int64_t(c[a]) + o);
    return n == 2 ? spread2(kept[0]) | (spread2(kept[1]) << 1) : kept[0];  // n = 0: every key is 0
}
VoxelIndex from_reduced_key(std::uint64_t m, unsigned axes, const VoxelIndex& first) {
    if (axes == 7u) return from_morton(m);
    const std::int64_t o = std::int64_t(kMaxDeltaIndex) + 1;
    std::int32_t c[3] = {first.i, first.j, first.k};
    const int n = axis_count(axes);
    const std::uint64_t kept[2] = {n == 2 ? compact2(m) : m, n == 2 ? compact2(m >> 1) : 0};
    int used = 0;
    for (int a = 0; a < 3; ++a)
        if ((axes >> a) & 1u) c[a] = std::int32_t(std::int64_t(kept[used++]) - o);
    return {c[0], c[1], c[2]};
}

bool in_delta_range(const VoxelIndex& v) {
    for (std::int32_t x : {v.i, v.j, v.k})
        if (x < -kMaxDeltaIndex || x > kMaxDeltaIndex) return false;
    return true;
}

std::uint64_t pack_key(const VoxelIndex& v) { return morton(v); }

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

std::uint32_t get_u32(const std::uint8_t* p) {
    return std::uint32_t(p[0]) | (std::uint32_t(p[1]) << 8) | (std::uint32_t(p[2]) << 16) | (std::uint32_t(p[3]) << 24);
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

// ---------------------------------------------------------------------------------------------------
// Codes

void CodecOptions::validate() const {
    if (code_bits < 4 || code_bits > 12)
        throw ConfigError("codec: code_bits must be in [4, 12], got " + std::to_string(code_bits));
    const double quarters = max_abs_log_ratio * 4.0;
    if (!(quarters >= 1.0 && quarters <= 255.0 && quarters == std::floor(quarters)))
        throw ConfigError("codec: max_abs_log_ratio must be a multiple of 0.25 in [0.25, 63.75], got " +
                          std::to_string(max_abs_log_ratio));
}

FactorCodec::FactorCodec(const CodecOptions& options) : options_(options) {
    options_.validate();
    step_ = options_.max_abs_log_ratio / double((1u << (options_.code_bits - 1)) - 2);
}

std::uint32_t FactorCodec::encode(const crm_factor& f) const {
    const double a = f.a, b = f.b;
    if (!(std::isfinite(a) && std::isfinite(b) && b >= 0.0 && a + b >= 0.0 && (a + b > 0.0 || b > 0.0)))
        throw ConfigError("codec: (a = " + std::to_string(a) + ", b = " + std::to_string(b) +
                          ") is not a linear factor with a + b >= 0, b >= 0");
    if (b == 0.0) return infinite_code();
    if (a + b == 0.0) return 0;
    const double log_l = std::log((a + b) / b);
    const double q = std::nearbyint(log_l / step_) + double(unit_code());
    return std::uint32_t(std::clamp(q, 1.0, double(infinite_code() - 1)));
}

double FactorCodec::log_ratio(std::uint32_t code) const {
    if (code >= num_codes()) throw FormatError("codec: code " + std::to_string(code) + " is beyond " + std::to_string(bits()) + " bits");
    if (code == 0) return -std::numeric_limits<double>::infinity();
    if (code == infinite_code()) return std::numeric_limits<double>::infinity();
    return (double(code) - double(unit_code())) * step_;
}

crm_factor FactorCodec::decode(std::uint32_t code) const {
    const double log_l = log_ratio(code);
    if (code == 0) return {-1.0f, 1.0f};              // 1 − m
    if (code == infinite_code()) return {1.0f, 0.0f};  // m
    // f(m) ∝ 1 + (L − 1) m, scaled so its larger end is 1 (crm_scale_factor's convention).
    if (log_l >= 0.0) {
        const double inv_l = std::exp(-log_l);
        return {float(1.0 - inv_l), float(inv_l)};
    }
    return {float(std::exp(log_l) - 1.0), 1.0f};
}

TeamKey team_key_from_passphrase(const std::string& passphrase) {
    ensure_sodium();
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
// Packets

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

// ---------------------------------------------------------------------------------------------------
// Sender

void SenderOptions::validate() const {
    codec.validate();
    resolution_tag(voxel_size_m);
    if (tag_bytes < 4 || tag_bytes > 32) throw ConfigError("sender: tag_bytes must be in [4, 32], got " + std::to_string(tag_bytes));
    if (payload_bytes != 0 && payload_bytes < 40)
        throw ConfigError("sender: payload_bytes must be 0 (unbounded) or at least 40, got " + std::to_string(payload_bytes));
    if (!(budget_bytes_per_s >= 0.0 && std::isfinite(budget_bytes_per_s)))
        throw ConfigError("sender: budget_bytes_per_s must be finite and >= 0");
    if (!(ageing_s > 0.0 && std::isfinite(ageing_s))) throw ConfigError("sender: ageing_s must be finite and > 0");
    if (session_packets < 1 || session_packets > (std::uint32_t(1) << 31))
        throw ConfigError("sender: session_packets must be in [1, 2^31], got " + std::to_string(session_packets));
}

namespace {
// A random non-zero session (0 means "draw one" in SenderOptions).
std::uint32_t random_session() {
    ensure_sodium();
    std::uint32_t s = 0;
    while (s == 0) s = randombytes_random();
    return s;
}
}  // namespace

DeltaSender::DeltaSender(const SenderOptions& options, const TeamKey& key)
    : options_(options), key_(key), codec_((options.validate(), options.codec)), resolution_(resolution_tag(options.voxel_size_m)),
      session_(options.session != 0 ? options.session : random_session()), next_sequence_(options.first_sequence) {}

PacketHeader DeltaSender::next_header() const {
    PacketHeader h;
    h.origin = options_.origin;
    h.session = session_;
    h.sequence = next_sequence_;
    h.resolution_tag = resolution_;
    h.codec = options_.codec;
    return h;
}

void DeltaSender::packet_sent() {
    ++next_sequence_;  // wraps from 2^32 − 1 to 0: receivers compare sequences in serial-number arithmetic
    if (++session_sent_ >= options_.session_packets) {
        // A new session before the sequences of this one span 2^31 (SenderOptions::session_packets).
        std::uint32_t next = random_session();
        while (next == session_) next = random_session();
        session_ = next;
        session_sent_ = 0;
    }
}

void DeltaSender::add(const AppliedFactor* factors, std::size_t count, double now_s) {
    // Validate everything first, so a bad factor changes nothing.
    std::vector<std::uint32_t> codes(count);
    for (std::size_t n = 0; n < count; ++n) {
        if (!in_delta_range(factors[n].voxel)) throw ConfigError("sender: a voxel index is beyond the delta range ±2^20");
        codes[n] = codec_.encode(factors[n].factor);
    }
    for (std::size_t n = 0; n < count; ++n) {
        if (codes[n] == codec_.unit_code()) continue;  // L = 1 changes nothing
        const std::uint64_t key = pack_key(factors[n].voxel);
        auto [bit, fresh_block] = blocks_.try_emplace(key >> kBlockShift);
        Block& b = bit->second;
        if (fresh_block) b.since_s = now_s;
        auto& histogram = b.voxels[key];
        auto h = std::find_if(histogram.begin(), histogram.end(), [&](const auto& e) { return e.first == codes[n]; });
        if (h == histogram.end() || h->second == kMaxEntryCount) {
            histogram.push_back({codes[n], 1});  // a full bin starts another (sent as its own entry)
            ++b.bins;
        } else {
            ++h->second;
        }
        b.weight += weight_of(codes[n]);
        ++b.factors;
        ++pending_count_;
    }
    stats_.factors_added += count;
}

double DeltaSender::weight_of(std::uint32_t code) const {
    return std::min(std::fabs(codec_.log_ratio(code)), options_.codec.max_abs_log_ratio);
}

std::size_t DeltaSender::scan_packet_bytes(const PlanarScan& scan) const {
    return encode_scan_packet(next_header(), scan, key_, options_.tag_bytes).size();
}

void DeltaSender::add_scan(const PlanarScan& scan) {
    const std::size_t bytes = scan_packet_bytes(scan);
    if (options_.payload_bytes != 0 && bytes > options_.payload_bytes)
        throw ConfigError("sender: a scan packet of " + std::to_string(bytes) + " bytes does not fit payload_bytes " +
                          std::to_string(options_.payload_bytes));
    scans_.push_back(scan);
}

std::size_t DeltaSender::voxel_packet_bytes(const AppliedFactor* factors, std::size_t count) const {
    SenderOptions o = options_;
    o.session = session_;  // sizes do not depend on it; no random draw
    DeltaSender probe(o, key_);
    probe.options_.budget_bytes_per_s = 0.0;
    probe.options_.session_packets = std::uint32_t(1) << 31;
    probe.add(factors, count, 0.0);
    probe.poll(0.0);
    return probe.stats_.bytes_sent;
}

std::vector<std::uint8_t> DeltaSender::make_packet(const std::vector<DeltaEntry>& entries) {
    return encode_packet(next_header(), entries, key_, options_.tag_bytes);
}

std::vector<std::vector<std::uint8_t>> DeltaSender::poll(double now_s) {
    std::vector<std::vector<std::uint8_t>> packets;
    const bool limited = options_.budget_bytes_per_s > 0.0;
    if (limited) {
        if (polled_) tokens_ += options_.budget_bytes_per_s * std::max(0.0, now_s - last_poll_s_);
        // One second deep, and never too shallow for one packet.
        tokens_ = std::min(tokens_, std::max(options_.budget_bytes_per_s, double(options_.payload_bytes)));
        polled_ = true;
        last_poll_s_ = now_s;
    }
    // Queued scans first, oldest first: each one packet.
    std::size_t scans_done = 0;
    for (; scans_done < scans_.size(); ++scans_done) {
        auto packet = encode_scan_packet(next_header(), scans_[scans_done], key_, options_.tag_bytes);
        if (limited && double(packet.size()) > tokens_) break;
        if (limited) tokens_ -= double(packet.size());
        packet_sent();
        ++stats_.packets_sent;
        ++stats_.scans_sent;
        stats_.bytes_sent += packet.size();
        packets.push_back(std::move(packet));
    }
    scans_.erase(scans_.begin(), scans_.begin() + long(scans_done));
    if (!scans_.empty() || blocks_.empty()) return packets;
    // Most (aged) evidence per entry first, block by block (a block's voxels in Morton order, so a
    // packet's keys are close together); with a budget, only as many blocks as its packets could hold.
    std::vector<std::pair<double, std::uint64_t>> order;
    order.reserve(blocks_.size());
    for (const auto& kv : blocks_) {
        const Block& b = kv.second;
        const double age = 1.0 + std::max(0.0, now_s - b.since_s) / options_.ageing_s;
        order.push_back({-b.weight / double(b.bins) * age, kv.first});
    }
    std::sort(order.begin(), order.end());
    // An entry takes at least 2 bits (a key delta and a rank of one bit each).
    const std::size_t entry_cap =
        limited ? std::size_t(std::max(tokens_, 0.0) * 4.0) + 1 : std::numeric_limits<std::size_t>::max();
    std::vector<DeltaEntry> queue;
    for (const auto& o : order) {
        if (queue.size() >= entry_cap) break;
        for (const auto& kv : blocks_[o.second].voxels)
            for (const auto& hc : kv.second) queue.push_back({from_morton(kv.first), hc.first, hc.second});
    }

    std::size_t done = 0;
    while (done < queue.size()) {
        // The longest run of the queue that fits the payload: grow by doubling, then bisect.
        // At most kMaxPacketFactors factors per packet (counts add up in aggregated evidence).
        std::size_t fit = 0;
        for (std::uint64_t factors_in = 0; done + fit < queue.size(); ++fit) {
            factors_in += queue[done + fit].count;
            if (factors_in > kMaxPacketFactors) break;
        }
        std::vector<std::uint8_t> packet;
        if (options_.payload_bytes != 0) {
            auto size_of = [&](std::size_t n) {
                return make_packet(std::vector<DeltaEntry>(queue.begin() + long(done), queue.begin() + long(done + n))).size();
            };
            std::size_t lo = 1, hi = 1;
            if (size_of(1) > options_.payload_bytes)
                throw ConfigError("sender: payload_bytes " + std::to_string(options_.payload_bytes) + " cannot hold one entry");
            while (hi < fit && size_of(std::min(fit, 2 * hi)) <= options_.payload_bytes) hi = std::min(fit, 2 * hi);
            lo = hi;
            hi = std::min(fit, 2 * hi);
            while (lo < hi) {  // largest n in [lo, hi] that fits
                const std::size_t mid = (lo + hi + 1) / 2;
                if (size_of(mid) <= options_.payload_bytes)
                    lo = mid;
                else
                    hi = mid - 1;
            }
            fit = lo;
        }
        packet = make_packet(std::vector<DeltaEntry>(queue.begin() + long(done), queue.begin() + long(done + fit)));
        if (limited && double(packet.size()) > tokens_) break;
        if (limited) tokens_ -= double(packet.size());
        std::size_t factors = 0;
        for (std::size_t n = done; n < done + fit; ++n) {
            // Remove the sent bin from its voxel's histogram.
            const std::uint64_t key = pack_key(queue[n].voxel);
            Block& b = blocks_[key >> kBlockShift];
            auto& histogram = b.voxels[key];
            auto h = std::find_if(histogram.begin(), histogram.end(),
                                  [&](const auto& e) { return e.first == queue[n].code && e.second == queue[n].count; });
            histogram.erase(h);
            --b.bins;
            if (histogram.empty()) b.voxels.erase(key);
            b.weight -= double(queue[n].count) * weight_of(queue[n].code);
            b.factors -= queue[n].count;
            if (b.factors == 0) blocks_.erase(key >> kBlockShift);
            pending_count_ -= queue[n].count;
            factors += queue[n].count;
        }
        done += fit;
        packet_sent();
        ++stats_.packets_sent;
        stats_.bytes_sent += packet.size();
        stats_.factors_sent += factors;
        packets.push_back(std::move(packet));
    }
    return packets;
}

// ---------------------------------------------------------------------------------------------------
// Receiver

void ReceiverOptions::validate() const {
    if (tag_bytes < 4 || tag_bytes > 32) throw ConfigError("receiver: tag_bytes must be in [4, 32], got " + std::to_string(tag_bytes));
    if (window < 64 || window > kMaxWindow || (window & (window - 1)) != 0)
        throw ConfigError("receiver: window must be a power of two in [64, 2^20], got " + std::to_string(window));
    if (max_staged_factors == 0) throw ConfigError("receiver: max_staged_factors must be > 0");
    if (max_staged_packets == 0) throw ConfigError("receiver: max_staged_packets must be > 0");
    if (apply_chunk_factors == 0) throw ConfigError("receiver: apply_chunk_factors must be > 0");
    if (retired_sessions < 1 || retired_sessions > 65535)
        throw ConfigError("receiver: retired_sessions must be in [1, 65535], got " + std::to_string(retired_sessions));
}

DeltaReceiver::DeltaReceiver(Integrator& integrator, const ReceiverOptions& options, const TeamKey& key)
    : integrator_(integrator), options_(options), key_(key), resolution_(resolution_tag(integrator.map().voxel_size_m())) {
    options_.validate();
}

// Serial-number arithmetic (RFC 1982) on 32-bit sequences: d = seq − highest mod 2^32 is "ahead" for
// 0 < d < 2^31; anything else is behind by highest − seq mod 2^32 (d = 2^31, undefined in RFC 1982, is
// taken as behind: never ahead, so never a reason to move the window). The window is a power of two,
// so sequence mod window is continuous across the wrap from 2^32 − 1 to 0.
DeltaReceiver::Seen DeltaReceiver::classify(const Window& w, std::uint32_t session, std::uint32_t seq) const {
    if (!w.any) return Seen::NewSession;
    if (session != w.session)
        return std::find(w.retired.begin(), w.retired.end(), session) != w.retired.end() ? Seen::Stale : Seen::NewSession;
    const std::uint32_t ahead = seq - w.highest;
    if (ahead != 0 && ahead < (std::uint32_t(1) << 31)) return Seen::Fresh;
    const std::uint32_t behind = w.highest - seq;
    if (behind >= options_.window) return Seen::Stale;
    const std::uint32_t b = seq & (options_.window - 1);
    return (w.seen[b / 64] >> (b % 64)) & 1u ? Seen::Duplicate : Seen::Fresh;
}

void DeltaReceiver::mark(Window& w, Seen how, std::uint32_t session, std::uint32_t seq) const {
    const std::uint32_t n = options_.window;
    auto set = [&](std::uint32_t s) { w.seen[(s & (n - 1)) / 64] |= std::uint64_t(1) << ((s & (n - 1)) % 64); };
    auto clear = [&](std::uint32_t s) { w.seen[(s & (n - 1)) / 64] &= ~(std::uint64_t(1) << ((s & (n - 1)) % 64)); };
    if (how == Seen::NewSession) {
        // A newer session of this origin (it restarted): the old one is retired, its late packets Stale.
        if (w.any) {
            w.retired.push_back(w.session);
            if (w.retired.size() > options_.retired_sessions)
                w.retired.erase(w.retired.begin(), w.retired.begin() + long(w.retired.size() - options_.retired_sessions));
        }
        w.any = true;
        w.session = session;
        w.highest = seq;
        w.seen.assign(n / 64, 0);
        set(seq);
        return;
    }
    const std::uint32_t ahead = seq - w.highest;
    if (ahead != 0 && ahead < (std::uint32_t(1) << 31)) {
        // Forget the sequences that leave the window.
        if (ahead >= n)
            std::fill(w.seen.begin(), w.seen.end(), 0);
        else
            for (std::uint32_t s = w.highest + 1; s != seq; ++s) clear(s);
        w.highest = seq;
    }
    set(seq);
}

std::size_t DeltaReceiver::staged_factors(std::uint16_t origin) const {
    const auto it = windows_.find(origin);
    return it == windows_.end() ? 0 : it->second.staged;
}

PacketStatus DeltaReceiver::receive(const std::uint8_t* data, std::size_t size) {
    ++stats_.packets;
    DecodedPacket p;
    PlanarScan scan;
    const bool is_scan = is_scan_packet(data, size);
    PacketStatus s = is_scan ? decode_scan_packet(data, size, key_, options_.tag_bytes, p.header, scan)
                             : decode_packet(data, size, key_, options_.tag_bytes, p);
    if (s == PacketStatus::Applied && is_scan && !scan_handler_) s = PacketStatus::Unsupported;
    if (s == PacketStatus::Applied) {
        const std::uint16_t origin = p.header.origin;
        if (origin == options_.own_origin)
            s = PacketStatus::OwnOrigin;
        else if (std::find(options_.team.begin(), options_.team.end(), origin) == options_.team.end())
            s = PacketStatus::UnknownOrigin;
        else if (p.header.resolution_tag != resolution_)
            s = PacketStatus::WrongResolution;
        else {
            Window& w = windows_[origin];  // team members only: bounded by the team
            const Seen seen = classify(w, p.header.session, p.header.sequence);
            // What the packet expands into: factors (the decoder bounds each packet at kMaxPacketFactors),
            // or beams for a scan.
            std::size_t units = 0;
            if (is_scan)
                units = scan.ranges_m.size();
            else
                for (const DeltaEntry& e : p.entries) units += e.count;
            if (seen == Seen::Duplicate)
                s = PacketStatus::Duplicate;
            else if (seen == Seen::Stale)
                s = PacketStatus::Stale;
            else if (units > options_.max_staged_factors - std::min(w.staged, options_.max_staged_factors) ||
                     w.staged_packets >= options_.max_staged_packets)
                s = PacketStatus::Overloaded;  // not marked as seen: a later copy may still be applied
            else {
                if (seen == Seen::NewSession) ++stats_.sessions_started;
                mark(w, seen, p.header.session, p.header.sequence);
                w.staged += units;
                ++w.staged_packets;
                const PacketId id{origin, p.header.sequence, p.header.session};
                staged_.push_back({id, std::move(p), is_scan, std::move(scan), units});
            }
        }
    }
    switch (s) {
    case PacketStatus::Applied: break;
    case PacketStatus::Duplicate: ++stats_.duplicate; break;
    case PacketStatus::Stale: ++stats_.stale; break;
    case PacketStatus::BadTag: ++stats_.bad_tag; break;
    case PacketStatus::Malformed: ++stats_.malformed; break;
    case PacketStatus::WrongVersion: ++stats_.wrong_version; break;
    case PacketStatus::UnknownOrigin: ++stats_.unknown_origin; break;
    case PacketStatus::OwnOrigin: ++stats_.own_origin; break;
    case PacketStatus::WrongResolution: ++stats_.wrong_resolution; break;
    case PacketStatus::Unsupported: ++stats_.unsupported; break;
    case PacketStatus::Overloaded: ++stats_.overloaded; break;
    }
    return s;
}

IntegrationStats DeltaReceiver::apply() {
    // Taken out first: if the map refuses (its voxel budget) or a scan handler throws, nothing stays
    // staged to be applied a second time.
    std::vector<Staged> staged;
    staged.swap(staged_);
    for (auto& kv : windows_) kv.second.staged = kv.second.staged_packets = 0;
    std::sort(staged.begin(), staged.end(), [](const Staged& x, const Staged& y) { return x.id < y.id; });
    IntegrationStats total;
    // One chunk of factors at a time: apply() never holds more than apply_chunk_factors expanded
    // factors, whatever the packets' counts. The cuts fall at fixed positions of the sorted order.
    std::vector<AppliedFactor> factors;
    factors.reserve(std::min<std::size_t>(options_.apply_chunk_factors, 4096));
    auto flush = [&] {
        if (factors.empty()) return;
        total += integrator_.apply_factors(factors.data(), factors.size());
        stats_.factors_applied += factors.size();
        ++stats_.chunks_applied;
        factors.clear();
    };
    last_applied_.clear();
    for (const Staged& sp : staged) {
        if (sp.is_scan) {
            flush();
            scan_handler_(sp.id.origin, sp.scan);
            ++stats_.scans_applied;
        } else {
            const FactorCodec codec(sp.delta.header.codec);
            for (const DeltaEntry& e : sp.delta.entries) {
                const crm_factor f = codec.decode(e.code);
                for (std::uint32_t c = 0; c < e.count; ++c) {
                    factors.push_back({e.voxel, f});
                    if (factors.size() == options_.apply_chunk_factors) flush();
                }
            }
        }
        last_applied_.push_back(sp.id);
        ++stats_.applied;
    }
    flush();
    return total;
}

// ---------------------------------------------------------------------------------------------------
// Receiver state

namespace {

constexpr char kStateMagic[8] = {'C', 'R', 'M', 'R', 'X', 'W', 'I', 'N'};
constexpr std::uint32_t kStateVersion = 1;
constexpr std::size_t kStateCheckBytes = 32;  // BLAKE2b-256 of everything before it

void put_u64(std::vector<std::uint8_t>& out, std::uint64_t v) {
    for (int b = 0; b < 8; ++b) out.push_back(std::uint8_t((v >> (8 * b)) & 0xff));
}

// Reads little-endian fields, throwing FormatError with the offset when the bytes run out.
class StateReader {
public:
    StateReader(const std::uint8_t* data, std::size_t size) : data_(data), size_(size) {}
    std::size_t offset() const { return pos_; }
    std::size_t left() const { return size_ - pos_; }
    std::uint64_t get(int bytes, const char* what) {
        if (left() < std::size_t(bytes))
            throw FormatError("receiver state: " + std::string(what) + " at offset " + std::to_string(pos_) + " runs past the end (" +
                              std::to_string(size_) + " bytes)");
        std::uint64_t v = 0;
        for (int b = 0; b < bytes; ++b) v |= std::uint64_t(data_[pos_ + std::size_t(b)]) << (8 * b);
        pos_ += std::size_t(bytes);
        return v;
    }
    // Fails unless `count` items of `each` bytes are still there (checked, before anything is allocated).
    void need(std::uint64_t count, std::size_t each, const char* what) const {
        if (count > left() / each)
            throw FormatError("receiver state: " + std::string(what) + " at offset " + std::to_string(pos_) + " claims " +
                              std::to_string(count) + " items of " + std::to_string(each) + " bytes, only " +
                              std::to_string(left()) + " bytes are left");
    }

private:
    const std::uint8_t* data_;
    std::size_t size_;
    std::size_t pos_ = 0;
};

}  // namespace

// Layout (little-endian): magic "CRMRXWIN", u32 version, u32 window, u32 origins, then per origin in
// ascending order: u16 origin, u32 session, u32 highest, u16 retired count, u32 × retired (oldest
// first), u64 × window/64 bits of the window; then the BLAKE2b-256 of all that.
std::vector<std::uint8_t> DeltaReceiver::save_state() const {
    // Staged packets are not applied yet: leave them out, so that a copy received after a restore is
    // applied (their bits cleared; a session they started stays, with an empty window).
    std::map<std::uint16_t, Window> windows;
    for (const auto& kv : windows_)
        if (kv.second.any) windows.emplace(kv.first, kv.second);
    for (const Staged& sp : staged_) {
        Window& w = windows.at(sp.id.origin);
        if (w.session != sp.id.session) continue;  // superseded since: its packets are Stale anyway
        const std::uint32_t b = sp.id.sequence & (options_.window - 1);
        if (w.highest - sp.id.sequence < options_.window) w.seen[b / 64] &= ~(std::uint64_t(1) << (b % 64));
    }
    std::vector<std::uint8_t> out(kStateMagic, kStateMagic + sizeof kStateMagic);
    put_u32(out, kStateVersion);
    put_u32(out, options_.window);
    put_u32(out, std::uint32_t(windows.size()));
    for (const auto& [origin, w] : windows) {
        put_u16(out, origin);
        put_u32(out, w.session);
        put_u32(out, w.highest);
        put_u16(out, std::uint16_t(w.retired.size()));  // retired_sessions of them at most
        for (std::uint32_t r : w.retired) put_u32(out, r);
        for (std::uint64_t word : w.seen) put_u64(out, word);
    }
    unsigned char check[kStateCheckBytes];
    ensure_sodium();
    crypto_generichash(check, sizeof check, out.data(), out.size(), nullptr, 0);
    out.insert(out.end(), check, check + sizeof check);
    return out;
}

void DeltaReceiver::restore_state(const std::uint8_t* data, std::size_t size) {
    if (!staged_.empty())
        throw ConfigError("receiver: restore_state with " + std::to_string(staged_.size()) +
                          " packets staged; restore before receiving");
    const std::size_t fixed = sizeof kStateMagic + 12;
    if (data == nullptr || size < fixed + kStateCheckBytes)
        throw FormatError("receiver state: " + std::to_string(size) + " bytes, fewer than the " +
                          std::to_string(fixed + kStateCheckBytes) + " of an empty state");
    if (std::memcmp(data, kStateMagic, sizeof kStateMagic) != 0)
        throw FormatError("receiver state: offset 0 does not hold the magic CRMRXWIN: not a receiver state");
    const std::size_t body = size - kStateCheckBytes;
    unsigned char check[kStateCheckBytes];
    ensure_sodium();
    crypto_generichash(check, sizeof check, data, body, nullptr, 0);
    if (sodium_memcmp(check, data + body, kStateCheckBytes) != 0)
        throw FormatError("receiver state: the BLAKE2b check at offset " + std::to_string(body) +
                          " does not match the content: corrupted or truncated");
    StateReader r(data, body);
    r.get(8, "magic");
    const std::uint64_t version = r.get(4, "version");
    if (version != kStateVersion)
        throw FormatError("receiver state: version " + std::to_string(version) + " at offset 8, this library reads version " +
                          std::to_string(kStateVersion));
    const std::uint64_t window = r.get(4, "window");
    if (window != options_.window)
        throw ConfigError("receiver state: saved with a window of " + std::to_string(window) + ", this receiver's is " +
                          std::to_string(options_.window));
    const std::uint64_t origins = r.get(4, "origin count");
    const std::size_t words = options_.window / 64;
    const std::size_t least_per_origin = 12 + 8 * words;
    r.need(origins, least_per_origin, "origin count");
    std::unordered_map<std::uint16_t, Window> windows;
    long previous = -1;
    for (std::uint64_t n = 0; n < origins; ++n) {
        const std::size_t at = r.offset();
        const auto origin = std::uint16_t(r.get(2, "origin"));
        if (long(origin) <= previous)
            throw FormatError("receiver state: origin " + std::to_string(origin) + " at offset " + std::to_string(at) +
                              " is not above the one before (origins are stored once each, ascending)");
        previous = origin;
        Window w;
        w.any = true;
        w.session = std::uint32_t(r.get(4, "session"));
        w.highest = std::uint32_t(r.get(4, "highest sequence"));
        const std::uint64_t retired = r.get(2, "retired session count");
        r.need(retired, 4, "retired session count");
        w.retired.resize(std::size_t(retired));
        for (std::uint32_t& s : w.retired) s = std::uint32_t(r.get(4, "retired session"));
        if (w.retired.size() > options_.retired_sessions)  // keep the newest, as receive() would
            w.retired.erase(w.retired.begin(), w.retired.begin() + long(w.retired.size() - options_.retired_sessions));
        r.need(words, 8, "window bits");
        w.seen.resize(words);
        for (std::uint64_t& word : w.seen) word = r.get(8, "window bits");
        windows.emplace(origin, std::move(w));
    }
    if (r.left() != 0)
        throw FormatError("receiver state: " + std::to_string(r.left()) + " bytes after the last origin at offset " +
                          std::to_string(r.offset()));
    windows_ = std::move(windows);
}

// ---------------------------------------------------------------------------------------------------
// Receiver state files

void write_receiver_state(const std::string& path, const std::vector<std::uint8_t>& bytes) {
    const std::string tmp = path + ".tmp." + std::to_string(::getpid());
    auto fail = [&](const std::string& step) {
        const std::string why = std::strerror(errno);
        std::remove(tmp.c_str());
        throw IoError("receiver state " + path + ": " + step + ": " + why);
    };
    const int fd = ::open(tmp.c_str(), O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0644);
    if (fd < 0) {
        const std::string why = std::strerror(errno);
        throw IoError("receiver state " + path + ": cannot create " + tmp + ": " + why);
    }
    std::size_t done = 0;
    while (done < bytes.size()) {
        const ssize_t n = ::write(fd, bytes.data() + done, bytes.size() - done);
        if (n < 0 && errno == EINTR) continue;
        if (n <= 0) {
            ::close(fd);
            fail("cannot write " + tmp);
        }
        done += std::size_t(n);
    }
    if (::fsync(fd) != 0) {
        ::close(fd);
        fail("fsync of " + tmp);
    }
    if (::close(fd) != 0) fail("close of " + tmp);
    if (std::rename(tmp.c_str(), path.c_str()) != 0) fail("cannot rename " + tmp + " over it");
    // The rename itself must reach the disk: fsync the directory (best effort where it cannot be opened).
    const auto slash = path.rfind('/');
    const std::string dir = slash == std::string::npos ? "." : (slash == 0 ? "/" : path.substr(0, slash));
    const int dfd = ::open(dir.c_str(), O_RDONLY | O_DIRECTORY | O_CLOEXEC);
    if (dfd >= 0) {
        const int synced = ::fsync(dfd);
        const std::string why = synced != 0 ? std::strerror(errno) : "";
        ::close(dfd);
        if (synced != 0) throw IoError("receiver state " + path + ": fsync of directory " + dir + ": " + why);
    }
}

std::vector<std::uint8_t> read_receiver_state(const std::string& path) {
    std::FILE* f = std::fopen(path.c_str(), "rb");
    if (f == nullptr) throw IoError("receiver state " + path + ": cannot open: " + std::strerror(errno));
    std::vector<std::uint8_t> out;
    unsigned char buf[65536];
    for (;;) {
        const std::size_t n = std::fread(buf, 1, sizeof buf, f);
        out.insert(out.end(), buf, buf + n);
        if (n < sizeof buf) break;
    }
    const bool failed = std::ferror(f) != 0;
    std::fclose(f);
    if (failed) throw IoError("receiver state " + path + ": read failed");
    return out;
}

}  // namespace exchange
}  // namespace crmap
