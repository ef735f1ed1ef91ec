#include "crmap/sensors/image.h"

#include <zlib.h>

#include <cctype>
#include <cmath>
#include <cstring>

#include "crmap/errors.h"
#include "parsers.h"
#include "text_parse.h"

namespace crmap {
namespace sensors {

namespace {

[[noreturn]] void fail_at(const std::string& path, std::size_t offset, const std::string& what) {
    throw FormatError(path + ": byte " + std::to_string(offset) + ": " + what);
}

std::uint32_t be32(const std::string& b, std::size_t at) {
    return (std::uint32_t(std::uint8_t(b[at])) << 24) | (std::uint32_t(std::uint8_t(b[at + 1])) << 16) |
           (std::uint32_t(std::uint8_t(b[at + 2])) << 8) | std::uint32_t(std::uint8_t(b[at + 3]));
}

int paeth(int a, int b, int c) {
    const int p = a + b - c, pa = std::abs(p - a), pb = std::abs(p - b), pc = std::abs(p - c);
    return (pa <= pb && pa <= pc) ? a : (pb <= pc ? b : c);
}

}  // namespace

PngImage detail::parse_png(const std::string& b, const std::string& path) {
    static const char kSignature[8] = {'\x89', 'P', 'N', 'G', '\r', '\n', '\x1a', '\n'};
    if (b.size() < 8 || std::memcmp(b.data(), kSignature, 8) != 0) fail_at(path, 0, "not a PNG file (bad signature)");
    PngImage img;
    int color_type = -1;
    std::string idat;
    bool ended = false;
    std::size_t pos = 8;
    while (!ended) {
        if (pos + 12 > b.size()) fail_at(path, pos, "truncated chunk header (no IEND chunk)");
        const std::uint32_t length = be32(b, pos);
        if (length > (1u << 31) || pos + 12 + length > b.size()) fail_at(path, pos, "chunk length runs past the end of the file");
        const std::string type = b.substr(pos + 4, 4);
        const auto* data = reinterpret_cast<const Bytef*>(b.data() + pos + 8);
        const std::uint32_t crc = std::uint32_t(crc32(crc32(0L, reinterpret_cast<const Bytef*>(b.data() + pos + 4), 4), data, uInt(length)));
        if (crc != be32(b, pos + 8 + length)) fail_at(path, pos, "CRC mismatch in chunk " + type);
        if (type == "IHDR") {
            if (length != 13) fail_at(path, pos, "IHDR must be 13 bytes");
            img.width = int(be32(b, pos + 8));
            img.height = int(be32(b, pos + 12));
            img.bit_depth = std::uint8_t(b[pos + 16]);
            color_type = std::uint8_t(b[pos + 17]);
            if (img.width <= 0 || img.height <= 0 || img.width > (1 << 16) || img.height > (1 << 16))
                fail_at(path, pos + 8, "image size out of range");
            if (img.bit_depth != 8 && img.bit_depth != 16) fail_at(path, pos + 16, "only bit depths 8 and 16 are supported");
            switch (color_type) {
                case 0: img.channels = 1; break;
                case 4: img.channels = 2; break;
                case 2: img.channels = 3; break;
                case 6: img.channels = 4; break;
                default: fail_at(path, pos + 17, "colour type " + std::to_string(color_type) + " (palette) is not supported");
            }
            if (b[pos + 18] != 0 || b[pos + 19] != 0) fail_at(path, pos + 18, "unknown compression or filter method");
            if (b[pos + 20] != 0) fail_at(path, pos + 20, "interlaced PNGs are not supported");
        } else if (type == "IDAT") {
            if (img.channels == 0) fail_at(path, pos, "IDAT before IHDR");
            idat.append(b, pos + 8, length);
        } else if (type == "IEND") {
            ended = true;
        }
        pos += 12 + length;
    }
    if (img.channels == 0) fail_at(path, 8, "no IHDR chunk");
    const std::size_t bytes_per_sample = std::size_t(img.bit_depth / 8);
    const std::size_t bpp = bytes_per_sample * std::size_t(img.channels);
    const std::size_t row = std::size_t(img.width) * bpp;
    const std::size_t expected = std::size_t(img.height) * (row + 1);  // ≤ 2^16 × (2^19 + 1): no overflow
    // Deflate inflates at most 1032:1, so the IDAT bytes present bound what the header may claim;
    // a claim beyond that is refused before anything is allocated.
    const std::uint64_t inflatable = std::uint64_t(idat.size()) * 1032;
    if (expected > inflatable)
        throw FormatError(path + ": the header claims " + std::to_string(img.width) + " x " + std::to_string(img.height) +
                          " pixels (" + std::to_string(expected) + " bytes of image data), more than the " +
                          std::to_string(idat.size()) + " bytes of IDAT can inflate to (at most " + std::to_string(inflatable) + ")");
    std::vector<unsigned char> raw(expected);
    uLongf got = uLongf(expected);
    const int z = uncompress(raw.data(), &got, reinterpret_cast<const Bytef*>(idat.data()), uLong(idat.size()));
    if (z != Z_OK || got != expected)
        throw FormatError(path + ": image data does not inflate to " + std::to_string(expected) + " bytes (zlib status " +
                          std::to_string(z) + ")");
    // Undo the per-row filters (PNG specification §9) in place.
    for (std::size_t y = 0; y < std::size_t(img.height); ++y) {
        unsigned char* cur = &raw[y * (row + 1) + 1];
        const unsigned char* prev = y ? &raw[(y - 1) * (row + 1) + 1] : nullptr;
        const int filter = raw[y * (row + 1)];
        for (std::size_t i = 0; i < row; ++i) {
            const int a = i >= bpp ? cur[i - bpp] : 0, up = prev ? prev[i] : 0, c = (prev && i >= bpp) ? prev[i - bpp] : 0;
            int add = 0;
            switch (filter) {
                case 0: break;
                case 1: add = a; break;
                case 2: add = up; break;
                case 3: add = (a + up) / 2; break;
                case 4: add = paeth(a, up, c); break;
                default: throw FormatError(path + ": row " + std::to_string(y) + " has unknown filter type " + std::to_string(filter));
            }
            cur[i] = static_cast<unsigned char>(cur[i] + add);
        }
    }
    img.samples.resize(std::size_t(img.width) * std::size_t(img.height) * std::size_t(img.channels));
    std::size_t k = 0;
    for (std::size_t y = 0; y < std::size_t(img.height); ++y) {
        const unsigned char* cur = &raw[y * (row + 1) + 1];
        for (std::size_t i = 0; i < row; i += bytes_per_sample)
            img.samples[k++] = bytes_per_sample == 2 ? std::uint16_t((cur[i] << 8) | cur[i + 1]) : cur[i];
    }
    return img;
}

FloatImage detail::parse_pfm(const std::string& b, const std::string& path) {
    std::size_t pos = 0;
    auto token = [&](const char* what) {
        while (pos < b.size() && std::isspace(static_cast<unsigned char>(b[pos]))) ++pos;
        const std::size_t start = pos;
        while (pos < b.size() && !std::isspace(static_cast<unsigned char>(b[pos]))) ++pos;
        if (start == pos) fail_at(path, start, std::string("expected ") + what);
        return b.substr(start, pos - start);
    };
    const std::string magic = token("the PFM magic");
    if (magic == "PF") fail_at(path, 0, "colour PFM (PF) is not supported; expected one channel (Pf)");
    if (magic != "Pf") fail_at(path, 0, "not a PFM file (expected Pf)");
    const std::size_t at_w = pos;
    char* end = nullptr;
    const std::string ws = token("the width"), hs = token("the height"), ss = token("the scale");
    const long w = std::strtol(ws.c_str(), &end, 10);
    if (*end || w <= 0 || w > (1 << 16)) fail_at(path, at_w, "invalid width '" + ws + "'");
    const long h = std::strtol(hs.c_str(), &end, 10);
    if (*end || h <= 0 || h > (1 << 16)) fail_at(path, at_w, "invalid height '" + hs + "'");
    const double scale = std::strtod(ss.c_str(), &end);
    if (*end || !std::isfinite(scale) || scale == 0.0) fail_at(path, at_w, "invalid scale '" + ss + "'");
    if (pos >= b.size()) fail_at(path, pos, "the header ends without the whitespace byte before the pixel data");
    ++pos;  // the single whitespace byte that ends the header
    const std::size_t need = std::size_t(w) * std::size_t(h) * 4;  // w, h ≤ 2^16: at most 2^34
    if (b.size() - pos < need)  // checked before anything is allocated
        fail_at(path, pos, "pixel data truncated: " + ws + " x " + hs + " floats need " + std::to_string(need) + " bytes, the file has " +
                               std::to_string(b.size() - pos) + " after the header");
    const bool little = scale < 0.0;
    FloatImage img;
    img.width = int(w);
    img.height = int(h);
    img.pixels.resize(std::size_t(w) * std::size_t(h));
    for (long y = 0; y < h; ++y)
        for (long x = 0; x < w; ++x) {
            const std::size_t at = pos + (std::size_t(y) * std::size_t(w) + std::size_t(x)) * 4;
            unsigned char q[4];
            std::memcpy(q, b.data() + at, 4);
            const std::uint32_t bits = little ? (std::uint32_t(q[3]) << 24 | std::uint32_t(q[2]) << 16 | std::uint32_t(q[1]) << 8 | q[0])
                                              : (std::uint32_t(q[0]) << 24 | std::uint32_t(q[1]) << 16 | std::uint32_t(q[2]) << 8 | q[3]);
            float v;
            std::memcpy(&v, &bits, 4);
            img.pixels[std::size_t(h - 1 - y) * std::size_t(w) + std::size_t(x)] = v;  // stored bottom row first
        }
    return img;
}

PngImage read_png(const std::string& path) { return detail::parse_png(detail::read_whole_file(path), path); }
FloatImage read_pfm(const std::string& path) { return detail::parse_pfm(detail::read_whole_file(path), path); }

}  // namespace sensors
}  // namespace crmap
