// A fast 64-bit checksum for detecting truncated or corrupted files (not a cryptographic hash).
#pragma once

#include <cstddef>
#include <cstdint>

namespace crmap {
namespace detail {

/// Streaming checksum: four independent multiply-rotate lanes over 8-byte little-endian words, so it
/// runs at memory speed; any change of a byte or of the length changes the result with probability
/// 1 − 2^-64 for random corruption.
class Checksum64 {
public:
    void update(const void* data, std::size_t size);
    std::uint64_t finish() const;

private:
    void mix_block(const unsigned char* block32);
    std::uint64_t lane_[4] = {0x243F6A8885A308D3ull, 0x13198A2E03707344ull, 0xA4093822299F31D0ull,
                              0x082EFA98EC4E6C89ull};
    unsigned char tail_[32] = {};
    std::size_t tail_size_ = 0;
    std::uint64_t length_ = 0;
};

}  // namespace detail
}  // namespace crmap
