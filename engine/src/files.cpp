// Atomic file writes (files.h).
#include "crmap/files.h"

#include <fcntl.h>
#include <unistd.h>

#include <atomic>
#include <cerrno>
#include <cstdio>
#include <cstring>

#include "crmap/errors.h"

namespace crmap {

void sync_file(const std::string& file, const std::string& what) {
    const int fd = ::open(file.c_str(), O_RDONLY | O_CLOEXEC);
    if (fd < 0) throw IoError(what + ": cannot open " + file + " to flush it: " + std::strerror(errno));
    const int synced = ::fsync(fd);
    const std::string why = synced != 0 ? std::strerror(errno) : "";
    ::close(fd);
    if (synced != 0) throw IoError(what + ": cannot flush " + file + " to the disk: " + why);
}

std::string temporary_beside(const std::string& path) {
    static std::atomic<unsigned> counter{0};
    return path + ".tmp." + std::to_string(::getpid()) + "." + std::to_string(counter++);
}

void write_file_atomic(const std::string& path, const void* data, std::size_t size, const std::string& what) {
    const std::string tmp = temporary_beside(path);
    const std::string where = what + " " + path + ": ";
    int fd = -1;
    auto fail = [&](const std::string& step) {
        const std::string why = std::strerror(errno);  // before close and remove change errno
        if (fd >= 0) ::close(fd);
        std::remove(tmp.c_str());
        throw IoError(where + step + ": " + why);
    };
    fd = ::open(tmp.c_str(), O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0644);
    if (fd < 0) {
        const std::string why = std::strerror(errno);
        throw IoError(where + "cannot create " + tmp + ": " + why);
    }
    const auto* bytes = static_cast<const unsigned char*>(data);
    std::size_t done = 0;
    while (done < size) {
        const ssize_t n = ::write(fd, bytes + done, size - done);
        if (n < 0 && errno == EINTR) continue;
        if (n <= 0) {
            if (n == 0) errno = ENOSPC;
            fail("cannot write " + tmp);
        }
        done += std::size_t(n);
    }
    if (::fsync(fd) != 0) fail("fsync of " + tmp);
    const int closed = ::close(fd);
    fd = -1;
    if (closed != 0) fail("close of " + tmp);
    if (std::rename(tmp.c_str(), path.c_str()) != 0) fail("cannot rename " + tmp + " over it");
    // The rename itself must reach the disk: fsync the directory (best effort where it cannot be opened).
    const auto slash = path.rfind('/');
    const std::string dir = slash == std::string::npos ? "." : (slash == 0 ? "/" : path.substr(0, slash));
    const int dfd = ::open(dir.c_str(), O_RDONLY | O_DIRECTORY | O_CLOEXEC);
    if (dfd >= 0) {
        const int synced = ::fsync(dfd);
        const std::string why = synced != 0 ? std::strerror(errno) : "";
        ::close(dfd);
        if (synced != 0) throw IoError(where + "fsync of directory " + dir + ": " + why);
    }
}

}  // namespace crmap
