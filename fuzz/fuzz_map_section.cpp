// Fuzzes the belief section of a map file (engine/src/map_io.cpp) behind a fixed, valid OpenVDB part, so
// that every mutation reaches crmap's section reader and its checks of every voxel, which
// fuzz_map_file_parsed seldom does (the check of the OpenVDB part, engine/src/vdb_check.cpp, or OpenVDB fails first).
// The input's first byte picks how the rest is read:
//   even: the section as the file holds it, up to its footer (zstd frames included);
//   odd:  the section's header, then chunks as u32 voxels, u32 histograms, u32 n and n bytes of records
//         uncompressed, which the target compresses: mutations then land in tags and records instead of
//         breaking frames.
// The target appends the footer that points at the section and a valid trailer.
#include <zstd.h>

#include <cstdint>
#include <fstream>
#include <iterator>

#include "crmap/map.h"
#include "fuzz_common.h"
#include "seed_common.h"

namespace {

void put_le(std::string& out, std::uint64_t v, int bytes) {
    for (int i = 0; i < bytes; ++i) out.push_back(char((v >> (8 * i)) & 0xFF));
}

std::uint32_t get_le32(const std::string& b, std::size_t at) {
    std::uint32_t v = 0;
    for (int i = 3; i >= 0; --i) v = (v << 8) | static_cast<unsigned char>(b[at + std::size_t(i)]);
    return v;
}

// The OpenVDB part of the seed map's file: everything before its belief section.
std::string seed_vdb_part(const std::string& path) {
    small_seed_map().save(path);
    std::ifstream in(path, std::ios::binary);
    const std::string file((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
    return file.substr(0, std::size_t(section_offset(file)));
}

// The section of an odd input: its chunks' records compressed as the writer does.
std::string compress_chunks(const std::string& in) {
    std::string out = in.substr(0, 32);
    for (std::size_t at = 32; at + 12 <= in.size();) {
        const std::size_t n = std::min<std::size_t>(get_le32(in, at + 8), in.size() - at - 12);
        const std::string raw = in.substr(at + 12, n);
        std::string frame(ZSTD_compressBound(raw.size()), '\0');
        frame.resize(ZSTD_compress(&frame[0], frame.size(), raw.data(), raw.size(), 1));
        out += in.substr(at, 8);
        put_le(out, frame.size(), 4);
        out += frame;
        at += 12 + n;
    }
    return out;
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
    static const std::string path = scratch_path("mapsection");
    static const std::string vdb = seed_vdb_part(path);
    return fuzz_one(data, size, [](const std::string& input) {
        if (input.empty()) return;
        const std::string rest = input.substr(1);
        std::string body = vdb + ((input[0] & 1) ? compress_chunks(rest) : rest);
        put_le(body, vdb.size(), 8);
        body += "crmapBE4";
        write_file(path, with_map_trailer(body));
        crmap::Map::load(path);
    });
}
