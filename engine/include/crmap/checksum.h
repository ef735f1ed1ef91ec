// The 64-bit checksum of crmap's map files: the trailer that Map::save appends to the OpenVDB data
// holds it, and Map::load verifies it before parsing (docs/storage.md, "Map files"). For a program that
// writes or checks that trailer itself, or that wants the same fast check of other bytes. It detects
// truncation and corruption; it is not a cryptographic hash (it does not resist deliberate forgery).
#pragma once

#include <cstddef>
#include <cstdint>

namespace crmap {

/// Streaming checksum: four independent multiply-rotate lanes over 8-byte little-endian words, so it
/// runs at memory speed; any change of a byte or of the length changes the result with probability
/// 1 − 2^-64 for random corruption. The result depends only on the bytes and their order, not on how
/// they are split between update() calls.
class Checksum64 {
public:
    /// Adds `size` bytes at `data` to the checksum.
    void update(const void* data, std::size_t size);
    /// The checksum of every byte added so far (the object may take more bytes afterwards).
    std::uint64_t finish() const;

private:
    void mix_block(const unsigned char* block32);
    std::uint64_t lane_[4] = {0x243F6A8885A308D3ull, 0x13198A2E03707344ull, 0xA4093822299F31D0ull,
                              0x082EFA98EC4E6C89ull};
    unsigned char tail_[32] = {};
    std::size_t tail_size_ = 0;
    std::uint64_t length_ = 0;
};

}  // namespace crmap
