// Crafted hostile inputs of the readers: small files that wrap a size computation or claim far more
// than they hold. Each must be refused with a typed crmap error before anything large is allocated.
// Shared by tests/cpp/test_hostile_inputs.cpp (which checks the error and a memory bound for each)
// and fuzz/seed_hostile.cpp (which writes them into the fuzzers' seed corpora).
#pragma once

#include <zlib.h>

#include <cstdint>
#include <string>
#include <vector>

namespace crmap_hostile {

enum class Expect { Format, Capacity };

struct Case {
    std::string name;    ///< a file name; its extension picks the decompressor (.xyz.bz2, .log.gz)
    std::string reader;  ///< pcd, png, pfm, graph, bt, xyz, carmen
    std::string fuzz_target;  ///< the fuzz target it seeds
    std::string bytes;
    Expect expect;
    std::string phrase;  ///< part of the error message that says what was claimed
};

inline std::string be32(std::uint32_t v) { return {char(v >> 24), char(v >> 16), char(v >> 8), char(v)}; }

inline std::string le32(std::uint32_t v) { return {char(v), char(v >> 8), char(v >> 16), char(v >> 24)}; }

inline std::string png_chunk(const std::string& type, const std::string& body) {
    const std::string tb = type + body;
    return be32(std::uint32_t(body.size())) + tb +
           be32(std::uint32_t(crc32(0, reinterpret_cast<const Bytef*>(tb.data()), uInt(tb.size()))));
}

inline std::string gzip(const std::string& text) {
    z_stream z{};
    deflateInit2(&z, 9, Z_DEFLATED, 15 + 16, 9, Z_DEFAULT_STRATEGY);
    std::string out(deflateBound(&z, uLong(text.size())), '\0');
    z.next_in = reinterpret_cast<Bytef*>(const_cast<char*>(text.data()));
    z.avail_in = uInt(text.size());
    z.next_out = reinterpret_cast<Bytef*>(&out[0]);
    z.avail_out = uInt(out.size());
    deflate(&z, Z_FINISH);
    out.resize(z.total_out);
    deflateEnd(&z);
    return out;
}

// bzip2 streams made by bzip2 -9 (kept as bytes: no test links libbz2 itself). 45 bytes that inflate
// to 16 MiB of blanks (a ratio of 370,000), and two small point files.
inline std::string bz2_blanks_16mib() {
    return std::string(
        "\x42\x5a\x68\x39\x31\x41\x59\x26\x53\x59\x25\xe4\x1f\xdd\x00\x80\x80\x90\x00\xc0\x00\x00\x08\x20\x00\x30\x80"
        "\x29\x1a\x01\x00\xd2\x01\x00\xe2\xee\x48\xa7\x0a\x12\x04\xbc\x83\xfb\xa0",
        45);
}
/// "1 2 3\n4 5 6\n"
inline std::string bz2_points_a() {
    return std::string(
        "\x42\x5a\x68\x39\x31\x41\x59\x26\x53\x59\x4b\x41\x70\x7a\x00\x00\x03\x58\x00\x00\x10\x40\x00\x3f\x00\x20\x00"
        "\x31\x0c\x08\x1a\x68\xc2\x56\x9c\xb2\x82\x47\x8b\xb9\x22\x9c\x28\x48\x25\xa0\xb8\x3d\x00",
        49);
}
/// "7 8 9\n"
inline std::string bz2_points_b() {
    return std::string(
        "\x42\x5a\x68\x39\x31\x41\x59\x26\x53\x59\xc1\x10\xb9\x71\x00\x00\x01\xd8\x00\x00\x10\x40\x00\x00\xe0\x20\x00"
        "\x21\x83\x41\x9a\x03\x18\x5c\x5d\xc9\x14\xe1\x42\x43\x04\x42\xe5\xc4",
        44);
}

/// A PCD header of fields x y z (float) plus padding fields that make one record 2^24 bytes, so that
/// 2^40 points of it are 2^64 bytes: the product wraps to 0.
inline std::string pcd_wrapping_header(const std::string& data_kind) {
    return "VERSION 0.7\nFIELDS x y z p q r\nSIZE 4 4 4 8 8 4\nTYPE F F F F F F\nCOUNT 1 1 1 1048575 1048575 1\n"
           "WIDTH 1099511627776\nHEIGHT 1\nPOINTS 1099511627776\nDATA " +
           data_kind + "\n";
}

inline std::vector<Case> cases() {
    std::vector<Case> c;
    // PCD: points × record size wraps 64 bits (to 0) for binary and binary_compressed.
    c.push_back({"pcd_binary_wrap.pcd", "pcd", "pcd", pcd_wrapping_header("binary") + std::string(64, '\x01'), Expect::Format,
                 "overflow 64 bits"});
    c.push_back({"pcd_compressed_wrap.pcd", "pcd", "pcd", pcd_wrapping_header("binary_compressed") + std::string(8, '\0') +
                                                              std::string(64, '\x01'),
                 Expect::Format, "overflow 64 bits"});
    // PCD: WIDTH × HEIGHT wraps (2^40 × 2^24 = 2^64), without POINTS.
    c.push_back({"pcd_grid_wrap.pcd", "pcd", "pcd",
                 "FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nWIDTH 1099511627776\nHEIGHT 16777216\nDATA binary\n" + std::string(24, '\0'),
                 Expect::Format, "overflows 64 bits"});
    // PCD: 16 bytes of LZF claiming 4 GiB of raw data.
    c.push_back({"pcd_lzf_claim.pcd", "pcd", "pcd",
                 "FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nWIDTH 357913941\nHEIGHT 1\nPOINTS 357913941\nDATA binary_compressed\n" +
                     le32(16) + le32(4294967292u) + std::string(16, '\0'),
                 Expect::Capacity, "claim to inflate to 4294967292 bytes"});
    // PCD: 2^36 binary points (768 GiB) in 24 bytes.
    c.push_back({"pcd_binary_claim.pcd", "pcd", "pcd",
                 "FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nWIDTH 68719476736\nHEIGHT 1\nDATA binary\n" + std::string(24, '\0'),
                 Expect::Format, "truncated"});
    // PCD: 2^40 ascii points in one line.
    c.push_back({"pcd_ascii_claim.pcd", "pcd", "pcd", "FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nPOINTS 1099511627776\nDATA ascii\n1 2 3\n",
                 Expect::Format, "exceeds what the"});
    // PNG of 68 bytes claiming 65536 × 65536 RGBA at 16 bits (32 GiB of image data).
    {
        const std::string ihdr = be32(65536) + be32(65536) + std::string("\x10\x06\x00\x00\x00", 5);
        const std::string idat = std::string("\x78\x9c\x63\x00\x00\x00\x01\x00\x01", 9) + std::string(2, '\0');
        c.push_back({"png_size_claim.png", "png", "png",
                     std::string("\x89PNG\r\n\x1a\n", 8) + png_chunk("IHDR", ihdr) + png_chunk("IDAT", idat) + png_chunk("IEND", ""),
                     Expect::Format, "65536 x 65536"});
    }
    // PFM claiming 65536 × 65536 floats (16 GiB) in 16 bytes, and one whose header ends at the file's end.
    c.push_back({"pfm_size_claim.pfm", "pfm", "pfm", "Pf\n65536 65536\n-1.0\n" + std::string(16, '\0'), Expect::Format,
                 "65536 x 65536 floats need 17179869184 bytes, the file has 16"});
    c.push_back({"pfm_header_at_end.pfm", "pfm", "pfm", "Pf\n3 2\n-1.0", Expect::Format, "ends without"});
    // ScanGraph claiming 999 nodes (72 bytes each at least) in 4000 bytes.
    c.push_back({"graph_node_claim.graph", "graph", "graph", le32(999) + std::string(3996, '\0'), Expect::Format,
                 "node count 999 needs at least 71928 bytes, the file has 3996"});
    // OctoMap .bt whose root has eight pruned leaves: eight children of 2^45 voxels each (2^48).
    c.push_back({"bt_root_leaves.bt", "bt", "bt", "# Octomap OcTree binary file\nid OcTree\nsize 9\nres 0.1\ndata\n\x55\x55",
                 Expect::Capacity, "expand to 281474976710656 voxels"});
    // bzip2 and gzip bombs: 16 MiB of blanks each (valid, empty inputs) in 45 bytes and 16 KB.
    c.push_back({"xyz_bomb.xyz.bz2", "xyz", "inflate", bz2_blanks_16mib(), Expect::Capacity, "inflate to more than"});
    c.push_back({"carmen_bomb.log.gz", "carmen", "inflate", gzip(std::string(16u << 20, '\n')), Expect::Capacity, "inflate to more than"});
    // A corrupt and a truncated gzip log, and a truncated bzip2 file.
    {
        std::string text;
        for (int k = 0; k < 2000; ++k) text += "ODOM " + std::to_string(k) + " 0 0 0 0 0 " + std::to_string(k * 0.1) + "\n";
        std::string corrupt = gzip(text);
        for (std::size_t k = corrupt.size() / 2; k < corrupt.size() / 2 + 16; ++k) corrupt[k] = char(corrupt[k] ^ 0x5a);
        c.push_back({"carmen_corrupt.log.gz", "carmen", "inflate", corrupt, Expect::Format, "gzip stream is corrupt"});
        const std::string gz = gzip(text);
        c.push_back({"carmen_truncated.log.gz", "carmen", "inflate", gz.substr(0, gz.size() / 2), Expect::Format, "truncated"});
        c.push_back({"xyz_truncated.xyz.bz2", "xyz", "inflate", bz2_points_a().substr(0, 30), Expect::Format, "truncated"});
    }
    return c;
}

}  // namespace crmap_hostile
