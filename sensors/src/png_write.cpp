// PNG encoding through libpng into memory, then one atomic write.
#include <png.h>

#include <csetjmp>
#include <cstdio>
#include <cstring>

#include "crmap/errors.h"
#include "crmap/files.h"
#include "crmap/sensors/image.h"

namespace crmap {
namespace sensors {

namespace {

// libpng appends the encoded bytes here; its errors longjmp back to write_png's setjmp with the message
// kept (libpng must neither print nor exit).
struct PngSink {
    std::string bytes;
    std::string error;
};

void png_append(png_structp png, png_bytep data, std::size_t n) {
    static_cast<PngSink*>(png_get_io_ptr(png))->bytes.append(reinterpret_cast<const char*>(data), n);
}
void png_flush_nothing(png_structp) {}
[[noreturn]] void png_write_error(png_structp png, png_const_charp message) {
    static_cast<PngSink*>(png_get_error_ptr(png))->error = message ? message : "unknown libpng error";
    png_longjmp(png, 1);
}
void png_write_warning(png_structp, png_const_charp) {}

}  // namespace

void write_png(const std::string& path, const RgbImage& image) {
    if (image.width <= 0 || image.height <= 0 ||
        image.rgb.size() != std::size_t(image.width) * std::size_t(image.height) * 3)
        throw ConfigError("write_png " + path + ": the image is " + std::to_string(image.width) + " x " +
                          std::to_string(image.height) + " pixels with " + std::to_string(image.rgb.size()) +
                          " bytes; it needs a positive size and 3 bytes per pixel");
    PngSink sink;
    png_structp png = png_create_write_struct(PNG_LIBPNG_VER_STRING, &sink, png_write_error, png_write_warning);
    if (!png) throw IoError("write_png " + path + ": libpng could not start");
    png_infop info = png_create_info_struct(png);
    if (!info) {
        png_destroy_write_struct(&png, nullptr);
        throw IoError("write_png " + path + ": libpng could not start");
    }
    if (setjmp(png_jmpbuf(png))) {
        png_destroy_write_struct(&png, &info);
        throw IoError("write_png " + path + ": " + sink.error);
    }
    png_set_write_fn(png, &sink, png_append, png_flush_nothing);
    png_set_IHDR(png, info, png_uint_32(image.width), png_uint_32(image.height), 8, PNG_COLOR_TYPE_RGB, PNG_INTERLACE_NONE,
                 PNG_COMPRESSION_TYPE_DEFAULT, PNG_FILTER_TYPE_DEFAULT);
    png_write_info(png, info);
    for (int y = 0; y < image.height; ++y)
        png_write_row(png, const_cast<png_bytep>(&image.rgb[std::size_t(y) * std::size_t(image.width) * 3]));
    png_write_end(png, nullptr);
    png_destroy_write_struct(&png, &info);
    write_file_atomic(path, sink.bytes, "write_png");
}

}  // namespace sensors
}  // namespace crmap
