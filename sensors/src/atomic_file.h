// Atomic file writes for the sensors layer's writers: a temporary file beside the target, then a rename,
// so a reader sees the old file or the new one, never a part.
#pragma once

#include <string>

namespace crmap {
namespace sensors {
namespace detail {

/// A name beside `path` that no other write of this process uses: path.tmp.<pid>.<counter>.
std::string temporary_beside(const std::string& path);

/// crmap::write_file_atomic (crmap/files.h) of `bytes`, its errors naming `what`.
void write_bytes_atomic(const std::string& path, const std::string& bytes, const char* what);

}  // namespace detail
}  // namespace sensors
}  // namespace crmap
