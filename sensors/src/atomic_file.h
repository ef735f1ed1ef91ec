// Atomic file writes for the sensors layer's writers: a temporary file beside the target, then a rename,
// so a reader sees the old file or the new one, never a part.
#pragma once

#include <string>

namespace crmap {
namespace sensors {
namespace detail {

/// A name beside `path` that no other write of this process uses: path.tmp.<pid>.<counter>.
std::string temporary_beside(const std::string& path);

/// Writes `bytes` to a temporary file beside `path`, flushes it to the disk and renames it over `path`.
/// Throws IoError naming `what` and the path; the temporary file is removed on failure.
void write_bytes_atomic(const std::string& path, const std::string& bytes, const char* what);

/// Flushes a written file to the disk (fsync), so a rename over the target never publishes a file whose
/// data a full disk or a crash lost. Throws IoError naming `what`, the file and the reason.
void sync_file(const std::string& file, const char* what);

}  // namespace detail
}  // namespace sensors
}  // namespace crmap
