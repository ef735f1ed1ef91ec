// Positional reads of a map file, shared by its readers (never installed).
#pragma once

#include <sys/types.h>
#include <unistd.h>

#include <cerrno>
#include <cstddef>

namespace crmap {
namespace detail {

/// Reads exactly `size` bytes at `offset` of `fd` (retrying interrupted reads); false on a short read
/// or an error.
inline bool read_at(int fd, void* buf, std::size_t size, off_t offset) {
    auto* p = static_cast<char*>(buf);
    while (size > 0) {
        const ssize_t got = ::pread(fd, p, size, offset);
        if (got <= 0) {
            if (got < 0 && errno == EINTR) continue;
            return false;
        }
        p += got;
        size -= std::size_t(got);
        offset += got;
    }
    return true;
}

}  // namespace detail
}  // namespace crmap
