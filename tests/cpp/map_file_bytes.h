// The bytes of a saved map file, for the tests and the fuzzers that craft or take apart map files
// (engine/src/map_io.cpp has the format). Needs only the library's checksum: no test framework.
#pragma once

#include <cstddef>
#include <cstdint>
#include <string>

#include "crmap/checksum.h"

namespace crmap_test {

/// The little-endian unsigned integer of `width` bytes at byte `at` of `bytes` (map-file fields).
inline std::uint64_t little_endian(const std::string& bytes, std::size_t at, int width) {
    std::uint64_t v = 0;
    for (int i = width - 1; i >= 0; --i) v = (v << 8) | static_cast<unsigned char>(bytes[at + std::size_t(i)]);
    return v;
}

/// A string as OpenVDB writes it into a file: its uint32 length, little-endian, then its bytes (names,
/// type names and descriptors, to find fields in a saved map's OpenVDB part).
inline std::string vdb_string(const std::string& s) {
    std::string out;
    for (int i = 0; i < 4; ++i) out.push_back(char((s.size() >> (8 * i)) & 0xFF));
    return out + s;
}

/// Where the belief section of a saved map file starts: the offset its footer (the 16 bytes before the
/// 24-byte trailer) records, the length of the OpenVDB part before it.
inline std::uint64_t section_offset(const std::string& file) { return little_endian(file, file.size() - 24 - 16, 8); }

/// `body` followed by the 24-byte trailer Map::load verifies (the magic "crmapCK1", the body's length and
/// its Checksum64, little-endian): a map file crafted on purpose, with only crmap's own checks between it
/// and a map.
inline std::string with_map_trailer(const std::string& body) {
    crmap::Checksum64 sum;
    sum.update(body.data(), body.size());
    std::string bytes = body + "crmapCK1";
    for (std::uint64_t v : {std::uint64_t(body.size()), sum.finish()})
        for (int i = 0; i < 8; ++i) bytes.push_back(char((v >> (8 * i)) & 0xFF));
    return bytes;
}

}  // namespace crmap_test
