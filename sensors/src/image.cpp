#include "crmap/sensors/image.h"

#include <png.h>

#include <cctype>
#include <cmath>
#include <csetjmp>
#include <cstdint>
#include <cstdio>
#include <cstring>
#include <vector>

#include "crmap/errors.h"
#include "crmap/sensors/parse.h"
#include "text_parse.h"

namespace crmap {
namespace sensors {

namespace {

[[noreturn]] void fail_at(const std::string& path, std::size_t offset, const std::string& what) {
    throw FormatError(path + ": byte " + std::to_string(offset) + ": " + what);
}

// libpng reads the bytes already in memory; its errors come back through png_on_error, which keeps
// the message and longjmps to parse_png's setjmp (libpng must neither print nor exit).
struct PngSource {
    const std::string* bytes;
    std::size_t pos;
    char error[256];
};

void png_read_bytes(png_structp png, png_bytep out, std::size_t n) {
    auto* src = static_cast<PngSource*>(png_get_io_ptr(png));
    if (n > src->bytes->size() - src->pos) png_error(png, "the file ends inside a chunk (truncated)");
    std::memcpy(out, src->bytes->data() + src->pos, n);
    src->pos += n;
}

[[noreturn]] void png_on_error(png_structp png, png_const_charp message) {
    auto* src = static_cast<PngSource*>(png_get_error_ptr(png));
    std::snprintf(src->error, sizeof src->error, "%s", message);
    png_longjmp(png, 1);
}

// Warnings are what libpng recovers from itself (a damaged ancillary chunk it skips): not errors.
void png_on_warning(png_structp, png_const_charp) {}

struct PngReader {
    png_structp png = nullptr;
    png_infop info = nullptr;
    ~PngReader() {
        if (png) png_destroy_read_struct(&png, info ? &info : nullptr, nullptr);
    }
};

}  // namespace

void FloatImage::validate(const char* what) const {
    if (width <= 0 || height <= 0 || pixels.size() != std::size_t(width) * std::size_t(height))
        throw ConfigError(std::string(what) + ": the image is " + std::to_string(width) + " × " + std::to_string(height) +
                          " pixels but holds " + std::to_string(pixels.size()));
}

PngImage parse_png(const std::string& b, const std::string& name) {
    if (b.size() < 8 || png_sig_cmp(reinterpret_cast<png_const_bytep>(b.data()), 0, 8) != 0)
        fail_at(name, 0, "not a PNG file (bad signature)");
    // Everything with a destructor is constructed before setjmp, to which libpng's errors jump back,
    // so that the jump skips no destructor.
    PngSource src{&b, 0, {}};
    PngReader r;
    PngImage img;
    std::vector<png_byte> row;
    r.png = png_create_read_struct(PNG_LIBPNG_VER_STRING, &src, png_on_error, png_on_warning);
    if (r.png) r.info = png_create_info_struct(r.png);
    if (!r.png || !r.info) throw FormatError(name + ": libpng could not start (out of memory)");
    if (setjmp(png_jmpbuf(r.png))) throw FormatError(name + ": byte " + std::to_string(src.pos) + ": " + src.error);
    png_set_read_fn(r.png, &src, png_read_bytes);
    png_set_user_limits(r.png, 1u << 16, 1u << 16);
    png_read_info(r.png, r.info);
    png_uint_32 w = 0, h = 0;
    int depth = 0, color_type = 0, interlace = 0;
    png_get_IHDR(r.png, r.info, &w, &h, &depth, &color_type, &interlace, nullptr, nullptr);
    if (depth != 8 && depth != 16) fail_at(name, 24, "only bit depths 8 and 16 are supported");
    switch (color_type) {
        case PNG_COLOR_TYPE_GRAY: img.channels = 1; break;
        case PNG_COLOR_TYPE_GRAY_ALPHA: img.channels = 2; break;
        case PNG_COLOR_TYPE_RGB: img.channels = 3; break;
        case PNG_COLOR_TYPE_RGB_ALPHA: img.channels = 4; break;
        default: fail_at(name, 25, "colour type " + std::to_string(color_type) + " (palette) is not supported");
    }
    if (interlace != PNG_INTERLACE_NONE) fail_at(name, 28, "interlaced PNGs are not supported");
    img.width = int(w);
    img.height = int(h);
    img.bit_depth = depth;
    const std::size_t bytes_per_sample = std::size_t(depth / 8);
    const std::size_t row_bytes = std::size_t(w) * std::size_t(img.channels) * bytes_per_sample;  // ≤ 2^19
    // The image data inflates from the file's IDAT chunks, and deflate inflates at most 1032:1: a
    // header claiming more than the file can hold is refused before the image is allocated.
    const std::uint64_t expected = std::uint64_t(h) * (row_bytes + 1);  // a filter byte per row
    const std::uint64_t inflatable = std::uint64_t(b.size()) * 1032;
    if (expected > inflatable)
        throw FormatError(name + ": the header claims " + std::to_string(w) + " x " + std::to_string(h) + " pixels (" +
                          std::to_string(expected) + " bytes of image data), more than the " + std::to_string(b.size()) +
                          " bytes of the file can inflate to (at most " + std::to_string(inflatable) + ")");
    if (png_get_rowbytes(r.png, r.info) != row_bytes) fail_at(name, 8, "libpng's row size differs from the header's");
    row.resize(row_bytes);
    img.samples.resize(std::size_t(w) * std::size_t(h) * std::size_t(img.channels));
    std::uint16_t* out = img.samples.data();
    for (png_uint_32 y = 0; y < h; ++y) {
        png_read_row(r.png, row.data(), nullptr);
        if (bytes_per_sample == 2)
            for (std::size_t i = 0; i < row_bytes; i += 2) *out++ = std::uint16_t((row[i] << 8) | row[i + 1]);  // big-endian
        else
            for (std::size_t i = 0; i < row_bytes; ++i) *out++ = row[i];
    }
    png_read_end(r.png, nullptr);  // the chunks after the image, to IEND, with their CRCs
    return img;
}

FloatImage parse_pfm(const std::string& b, const std::string& name) {
    std::size_t pos = 0;
    auto token = [&](const char* what) {
        while (pos < b.size() && std::isspace(static_cast<unsigned char>(b[pos]))) ++pos;
        const std::size_t start = pos;
        while (pos < b.size() && !std::isspace(static_cast<unsigned char>(b[pos]))) ++pos;
        if (start == pos) fail_at(name, start, std::string("expected ") + what);
        return b.substr(start, pos - start);
    };
    const std::string magic = token("the PFM magic");
    if (magic == "PF") fail_at(name, 0, "colour PFM (PF) is not supported; expected one channel (Pf)");
    if (magic != "Pf") fail_at(name, 0, "not a PFM file (expected Pf)");
    const std::size_t at_w = pos;
    char* end = nullptr;
    const std::string ws = token("the width"), hs = token("the height"), ss = token("the scale");
    const long w = std::strtol(ws.c_str(), &end, 10);
    if (*end || w <= 0 || w > (1 << 16)) fail_at(name, at_w, "invalid width '" + detail::quoted_text(ws) + "'");
    const long h = std::strtol(hs.c_str(), &end, 10);
    if (*end || h <= 0 || h > (1 << 16)) fail_at(name, at_w, "invalid height '" + detail::quoted_text(hs) + "'");
    const double scale = std::strtod(ss.c_str(), &end);
    if (*end || !std::isfinite(scale) || scale == 0.0) fail_at(name, at_w, "invalid scale '" + detail::quoted_text(ss) + "'");
    if (pos >= b.size()) fail_at(name, pos, "the header ends without the whitespace byte before the pixel data");
    ++pos;  // the single whitespace byte that ends the header
    const std::size_t need = std::size_t(w) * std::size_t(h) * 4;  // w, h ≤ 2^16: at most 2^34
    if (b.size() - pos < need)  // checked before anything is allocated
        fail_at(name, pos, "pixel data truncated: " + ws + " x " + hs + " floats need " + std::to_string(need) + " bytes, the file has " +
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

PngImage read_png(const std::string& path) { return parse_png(detail::read_whole_file(path), path); }
FloatImage read_pfm(const std::string& path) { return parse_pfm(detail::read_whole_file(path), path); }

}  // namespace sensors
}  // namespace crmap
