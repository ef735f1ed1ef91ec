// Wire coding shared by the packet and receiver-state formats (private to crmap_exchange): an MSB-first
// bit writer and reader with Rice codes, little-endian integers, LEB128 varints, zigzag signs, and the
// Morton keys that order a packet's voxels. Nothing here knows what a packet means (packet.cpp does).
#pragma once

#include <cstddef>
#include <cstdint>
#include <limits>
#include <vector>

#include "crmap/exchange/packet.h"  // kMaxDeltaIndex: the range of a Morton key's axes
#include "crmap/map.h"

namespace crmap {
namespace exchange {
namespace wire {

constexpr int kRiceEscape = 32;  // unary quotients of 32 or more switch to a length-prefixed value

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

// The bits BitWriter::rice(v, k) writes.
inline std::size_t rice_bits(std::uint64_t v, int k) {
    const std::uint64_t q = v >> k;
    if (q < std::uint64_t(kRiceEscape)) return std::size_t(q) + 1 + std::size_t(k);
    int len = 1;
    while (len < 64 && (v >> len) != 0) ++len;
    return std::size_t(kRiceEscape) + 6 + std::size_t(len);
}

// The Rice parameter in [0, max_k] that codes `values` in the fewest bits (the smallest on ties).
inline int best_rice_parameter(const std::vector<std::uint64_t>& values, int max_k) {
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

// Reads what BitWriter wrote; every read returns false when the bytes run out, or when a Rice code is
// not in its one canonical form.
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

// Little-endian integers.
inline void put_u16(std::vector<std::uint8_t>& out, std::uint16_t v) {
    out.push_back(std::uint8_t(v & 0xff));
    out.push_back(std::uint8_t(v >> 8));
}
inline void put_u32(std::vector<std::uint8_t>& out, std::uint32_t v) {
    for (int b = 0; b < 4; ++b) out.push_back(std::uint8_t((v >> (8 * b)) & 0xff));
}
inline void put_u64(std::vector<std::uint8_t>& out, std::uint64_t v) {
    for (int b = 0; b < 8; ++b) out.push_back(std::uint8_t((v >> (8 * b)) & 0xff));
}
inline std::uint32_t get_u32(const std::uint8_t* p) {
    return std::uint32_t(p[0]) | (std::uint32_t(p[1]) << 8) | (std::uint32_t(p[2]) << 16) | (std::uint32_t(p[3]) << 24);
}

// LEB128 varints; the reader accepts the shortest form only, so every value has one encoding.
inline void put_varint(std::vector<std::uint8_t>& out, std::uint64_t v) {
    while (v >= 0x80) {
        out.push_back(std::uint8_t(v | 0x80));
        v >>= 7;
    }
    out.push_back(std::uint8_t(v));
}
inline bool get_varint(const std::uint8_t* data, std::size_t size, std::size_t& pos, std::uint64_t& v) {
    v = 0;
    for (int shift = 0; shift < 64; shift += 7) {
        if (pos >= size) return false;
        const std::uint8_t byte = data[pos++];
        v |= std::uint64_t(byte & 0x7f) << shift;
        if (!(byte & 0x80)) return shift == 0 || byte != 0;  // the shortest form only
    }
    return false;
}
inline std::uint64_t zigzag(std::int64_t v) { return (std::uint64_t(v) << 1) ^ std::uint64_t(v >> 63); }
inline std::int64_t unzigzag(std::uint64_t v) { return std::int64_t(v >> 1) ^ -std::int64_t(v & 1); }

// 21 bits per axis, interleaved (x lowest): neighbouring voxels get nearby codes, so sorted keys have
// small deltas.
inline std::uint64_t spread3(std::uint64_t v) {
    v &= 0x1fffff;
    v = (v | (v << 32)) & 0x1f00000000ffffULL;
    v = (v | (v << 16)) & 0x1f0000ff0000ffULL;
    v = (v | (v << 8)) & 0x100f00f00f00f00fULL;
    v = (v | (v << 4)) & 0x10c30c30c30c30c3ULL;
    v = (v | (v << 2)) & 0x1249249249249249ULL;
    return v;
}
inline std::uint64_t compact3(std::uint64_t v) {
    v &= 0x1249249249249249ULL;
    v = (v | (v >> 2)) & 0x10c30c30c30c30c3ULL;
    v = (v | (v >> 4)) & 0x100f00f00f00f00fULL;
    v = (v | (v >> 8)) & 0x1f0000ff0000ffULL;
    v = (v | (v >> 16)) & 0x1f00000000ffffULL;
    v = (v | (v >> 32)) & 0x1fffff;
    return v;
}
// The Morton key of a voxel within ±kMaxDeltaIndex, and back.
inline std::uint64_t morton(const VoxelIndex& v) {
    const std::uint64_t o = std::uint64_t(kMaxDeltaIndex) + 1;
    return spread3(std::uint64_t(std::int64_t(v.i) + std::int64_t(o))) |
           (spread3(std::uint64_t(std::int64_t(v.j) + std::int64_t(o))) << 1) |
           (spread3(std::uint64_t(std::int64_t(v.k) + std::int64_t(o))) << 2);
}
inline VoxelIndex from_morton(std::uint64_t m) {
    const std::int64_t o = std::int64_t(kMaxDeltaIndex) + 1;
    return {std::int32_t(std::int64_t(compact3(m)) - o), std::int32_t(std::int64_t(compact3(m >> 1)) - o),
            std::int32_t(std::int64_t(compact3(m >> 2)) - o)};
}
// Keys over the axes a packet varies along (bit 0: i, 1: j, 2: k): an axis on which every entry has
// the first entry's coordinate (the plane z = 0 of a 2-D LiDAR map) is left out of the interleave, so
// key deltas lose the bits that axis would spread between the others. Dropping a constant axis keeps
// the Morton order, so entries sorted by full keys are sorted by reduced keys too.
inline std::uint64_t spread2(std::uint64_t v) {
    v &= 0x1fffff;
    v = (v | (v << 16)) & 0x0000ffff0000ffffULL;
    v = (v | (v << 8)) & 0x00ff00ff00ff00ffULL;
    v = (v | (v << 4)) & 0x0f0f0f0f0f0f0f0fULL;
    v = (v | (v << 2)) & 0x3333333333333333ULL;
    v = (v | (v << 1)) & 0x5555555555555555ULL;
    return v;
}
inline std::uint64_t compact2(std::uint64_t v) {
    v &= 0x5555555555555555ULL;
    v = (v | (v >> 1)) & 0x3333333333333333ULL;
    v = (v | (v >> 2)) & 0x0f0f0f0f0f0f0f0fULL;
    v = (v | (v >> 4)) & 0x00ff00ff00ff00ffULL;
    v = (v | (v >> 8)) & 0x0000ffff0000ffffULL;
    v = (v | (v >> 16)) & 0x00000000ffffffffULL;
    return v;
}
inline int axis_count(unsigned axes) { return int(axes & 1u) + int((axes >> 1) & 1u) + int((axes >> 2) & 1u); }
inline std::uint64_t reduced_key(const VoxelIndex& v, unsigned axes) {
    if (axes == 7u) return morton(v);
    const std::int64_t o = std::int64_t(kMaxDeltaIndex) + 1;
    const std::int32_t c[3] = {v.i, v.j, v.k};
    std::uint64_t kept[3] = {0, 0, 0};
    int n = 0;
    for (int a = 0; a < 3; ++a)
        if ((axes >> a) & 1u) kept[n++] = std::uint64_t(std::int64_t(c[a]) + o);
    return n == 2 ? spread2(kept[0]) | (spread2(kept[1]) << 1) : kept[0];  // n = 0: every key is 0
}
inline VoxelIndex from_reduced_key(std::uint64_t m, unsigned axes, const VoxelIndex& first) {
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

// Whether every index of a voxel is within ±kMaxDeltaIndex (what a Morton key can hold).
inline bool in_delta_range(const VoxelIndex& v) {
    for (std::int32_t x : {v.i, v.j, v.k})
        if (x < -kMaxDeltaIndex || x > kMaxDeltaIndex) return false;
    return true;
}

}  // namespace wire
}  // namespace exchange
}  // namespace crmap
