// A minimal PNG writer (8-bit RGB, zlib from the system) for the tool's images.
#pragma once

#include <cstdint>
#include <string>
#include <vector>

namespace crmap_cli {

struct RgbImage {
    int width = 0;
    int height = 0;
    std::vector<std::uint8_t> rgb;  // row-major, 3 bytes per pixel, top row first

    RgbImage() = default;
    RgbImage(int w, int h, std::uint8_t fill = 255) : width(w), height(h), rgb(std::size_t(w) * std::size_t(h) * 3, fill) {}
    void set(int x, int y, std::uint8_t r, std::uint8_t g, std::uint8_t b) {
        std::uint8_t* p = &rgb[(std::size_t(y) * std::size_t(width) + std::size_t(x)) * 3];
        p[0] = r;
        p[1] = g;
        p[2] = b;
    }
};

/// Writes `image` as a PNG file, atomically (temporary file + rename). Throws crmap::IoError.
void write_png(const std::string& path, const RgbImage& image);

}  // namespace crmap_cli
