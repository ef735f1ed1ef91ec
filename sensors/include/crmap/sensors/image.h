// Images as the readers deliver them: PNG (8- or 16-bit grey, grey+alpha, RGB, RGBA) and PFM (float);
// 8-bit RGB pictures written as PNG.
#pragma once

#include <cstdint>
#include <string>
#include <vector>

namespace crmap {
namespace sensors {

/// Integer samples of a PNG, row-major, channels interleaved, top row first.
struct PngImage {
    int width = 0;
    int height = 0;
    int channels = 0;   ///< 1 grey, 2 grey + alpha, 3 RGB, 4 RGBA
    int bit_depth = 0;  ///< 8 or 16
    std::vector<std::uint16_t> samples;
    std::uint16_t at(int x, int y, int c = 0) const {
        return samples[(std::size_t(y) * std::size_t(width) + std::size_t(x)) * std::size_t(channels) + std::size_t(c)];
    }
};

/// One float channel, row-major, top row first.
struct FloatImage {
    int width = 0;
    int height = 0;
    std::vector<float> pixels;
    float at(int x, int y) const { return pixels[std::size_t(y) * std::size_t(width) + std::size_t(x)]; }
    float& at(int x, int y) { return pixels[std::size_t(y) * std::size_t(width) + std::size_t(x)]; }
    /// Throws ConfigError, naming the image as `what`, unless it has a positive size and width × height
    /// pixels.
    void validate(const char* what) const;
};

/// An 8-bit RGB picture, row-major, 3 bytes per pixel, top row first (what write_png writes).
struct RgbImage {
    int width = 0;
    int height = 0;
    std::vector<std::uint8_t> rgb;

    RgbImage() = default;
    RgbImage(int w, int h, std::uint8_t fill = 255) : width(w), height(h), rgb(std::size_t(w) * std::size_t(h) * 3, fill) {}
    void set(int x, int y, std::uint8_t r, std::uint8_t g, std::uint8_t b) {
        std::uint8_t* p = &rgb[(std::size_t(y) * std::size_t(width) + std::size_t(x)) * 3];
        p[0] = r;
        p[1] = g;
        p[2] = b;
    }
};

/// Writes `image` as an 8-bit RGB PNG through libpng, atomically (a temporary file beside `path`, then a
/// rename), so readers see the old file or the new one. Throws ConfigError if the image is empty or its
/// pixel buffer does not match its size, IoError if the file cannot be written.
void write_png(const std::string& path, const RgbImage& image);

/// Reads a non-interlaced PNG of bit depth 8 or 16 and colour type grey, grey + alpha, RGB or RGBA
/// (palette and interlaced files are rejected), checking every chunk's CRC. Throws IoError if the file
/// cannot be read, FormatError naming the file and byte offset otherwise.
PngImage read_png(const std::string& path);

/// Reads a one-channel PFM ("Pf"; a negative scale means little-endian; rows stored bottom to top),
/// returning rows top to bottom. Throws IoError / FormatError with the byte offset.
FloatImage read_pfm(const std::string& path);

}  // namespace sensors
}  // namespace crmap
