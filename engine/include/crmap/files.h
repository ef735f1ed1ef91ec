// Atomic file writes for every layer's writers (map-sharing state, images, tables, the tool's JSON): a
// temporary file beside the target, flushed to the disk, renamed over it, and the rename flushed, so a
// reader, a crash or a full disk leaves the old file or the new one, never a part.
#pragma once

#include <string>

namespace crmap {

/// Writes `size` bytes to `path` atomically: a temporary file in the same directory (path.tmp.<pid>.<n>),
/// fsync, rename over `path`, fsync of the directory. Throws IoError "<what> <path>: <step>: <reason>"
/// naming the failed step and the system's reason; `path` then still holds its previous content and
/// the temporary file is removed.
void write_file_atomic(const std::string& path, const void* data, std::size_t size, const std::string& what);

/// write_file_atomic of a string's bytes.
inline void write_file_atomic(const std::string& path, const std::string& bytes, const std::string& what) {
    write_file_atomic(path, bytes.data(), bytes.size(), what);
}

/// A name beside `path` that no other write of this process uses (path.tmp.<pid>.<n>): where a writer
/// that must write a file itself (a library's writer) puts it before sync_file and a rename.
std::string temporary_beside(const std::string& path);

/// Flushes a file already written to the disk (fsync), before a caller renames it over another.
/// Throws IoError "<what>: <step> <file>: <reason>".
void sync_file(const std::string& file, const std::string& what);

}  // namespace crmap
