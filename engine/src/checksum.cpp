#include "crmap/checksum.h"

#include <cstring>

namespace crmap {
namespace {

constexpr std::uint64_t kMul1 = 0x9E3779B97F4A7C15ull;
constexpr std::uint64_t kMul2 = 0xC2B2AE3D27D4EB4Full;

std::uint64_t rotl(std::uint64_t x, int r) { return (x << r) | (x >> (64 - r)); }

std::uint64_t load_le64(const unsigned char* p) {
    std::uint64_t v = 0;
    for (int i = 7; i >= 0; --i) v = (v << 8) | p[i];
    return v;
}

std::uint64_t avalanche(std::uint64_t h) {
    h ^= h >> 33;
    h *= kMul2;
    h ^= h >> 29;
    h *= kMul1;
    h ^= h >> 32;
    return h;
}

}  // namespace

void Checksum64::mix_block(const unsigned char* block) {
    for (int l = 0; l < 4; ++l) lane_[l] = rotl(lane_[l] + load_le64(block + 8 * l) * kMul2, 31) * kMul1;
}

void Checksum64::update(const void* data, std::size_t size) {
    const auto* p = static_cast<const unsigned char*>(data);
    length_ += size;
    if (tail_size_ > 0) {
        const std::size_t take = size < 32 - tail_size_ ? size : 32 - tail_size_;
        std::memcpy(tail_ + tail_size_, p, take);
        tail_size_ += take;
        p += take;
        size -= take;
        if (tail_size_ < 32) return;
        mix_block(tail_);
        tail_size_ = 0;
    }
    while (size >= 32) {
        mix_block(p);
        p += 32;
        size -= 32;
    }
    std::memcpy(tail_, p, size);
    tail_size_ = size;
}

std::uint64_t Checksum64::finish() const {
    std::uint64_t h = rotl(lane_[0], 1) + rotl(lane_[1], 7) + rotl(lane_[2], 12) + rotl(lane_[3], 18);
    for (std::size_t i = 0; i < tail_size_; ++i) h = rotl(h ^ (std::uint64_t(tail_[i]) * kMul1), 11) * kMul2;
    return avalanche(h ^ length_);
}

}  // namespace crmap
