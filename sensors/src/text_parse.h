// Helpers of the sensors layer's readers: whole-file reads, checked size arithmetic, strict number
// parsing (internal).
#pragma once

#include <fcntl.h>
#include <sys/stat.h>
#include <unistd.h>

#include <cerrno>
#include <cmath>
#include <cstdint>
#include <cstdlib>
#include <cstring>
#include <sstream>
#include <string>
#include <vector>

#include "crmap/errors.h"

namespace crmap {
namespace sensors {
namespace detail {

/// Splits on spaces and tabs, dropping a trailing '\r'.
inline std::vector<std::string> split_ws(const std::string& line) {
    std::vector<std::string> out;
    std::size_t i = 0;
    const std::size_t n = (!line.empty() && line.back() == '\r') ? line.size() - 1 : line.size();
    while (i < n) {
        while (i < n && (line[i] == ' ' || line[i] == '\t')) ++i;
        const std::size_t start = i;
        while (i < n && line[i] != ' ' && line[i] != '\t') ++i;
        if (i > start) out.push_back(line.substr(start, i - start));
    }
    return out;
}

/// Parses the whole token as a double (accepting nan/inf spellings); false if anything is left over or
/// it overflows a double.
inline bool parse_double(const std::string& token, double* out) {
    if (token.empty()) return false;
    char* end = nullptr;
    errno = 0;
    const double v = std::strtod(token.c_str(), &end);
    // ERANGE also reports an underflow (1e-310 gives a subnormal or 0, a fine value); only an overflow fails.
    if (end != token.c_str() + token.size() || (errno == ERANGE && std::isinf(v))) return false;
    *out = v;
    return true;
}

/// Parses the whole token as a non-negative integer no larger than `max`.
inline bool parse_count(const std::string& token, unsigned long long max, unsigned long long* out) {
    if (token.empty() || token[0] == '-' || token[0] == '+') return false;
    char* end = nullptr;
    errno = 0;
    const unsigned long long v = std::strtoull(token.c_str(), &end, 10);
    if (end != token.c_str() + token.size() || errno == ERANGE || v > max) return false;
    *out = v;
    return true;
}

/// a × b in 64 bits; false (and *out untouched) when the product overflows.
inline bool mul_u64(std::uint64_t a, std::uint64_t b, std::uint64_t* out) {
    std::uint64_t r;
    if (__builtin_mul_overflow(a, b, &r)) return false;
    *out = r;
    return true;
}

/// An open file descriptor, closed on every path out.
struct FdCloser {
    int fd;
    ~FdCloser() {
        if (fd >= 0) ::close(fd);
    }
};

/// The whole file as bytes. Throws IoError naming the path and what is wrong (no such file,
/// permission denied, a directory, a read error and after how many bytes). A file that is not a
/// regular one (a pipe, a device) is read up to `max_stream_bytes`, past which it is a CapacityError.
inline std::string read_whole_file(const std::string& path, std::uint64_t max_stream_bytes = std::uint64_t(1) << 32) {
    FdCloser f{::open(path.c_str(), O_RDONLY | O_CLOEXEC)};
    if (f.fd < 0) throw IoError(path + ": cannot open for reading: " + std::strerror(errno));
    struct stat st;
    if (::fstat(f.fd, &st) != 0) throw IoError(path + ": cannot stat: " + std::strerror(errno));
    if (S_ISDIR(st.st_mode)) throw IoError(path + ": is a directory, not a file");
    const bool regular = S_ISREG(st.st_mode);
    std::string bytes;
    if (regular) bytes.reserve(std::size_t(st.st_size));
    char buf[1 << 16];
    for (;;) {
        const ssize_t n = ::read(f.fd, buf, sizeof buf);
        if (n == 0) break;
        if (n < 0) {
            if (errno == EINTR) continue;
            throw IoError(path + ": read error after " + std::to_string(bytes.size()) + " bytes: " + std::strerror(errno));
        }
        if (!regular && bytes.size() + std::size_t(n) > max_stream_bytes)
            throw CapacityError(path + ": more than " + std::to_string(max_stream_bytes) +
                                " bytes from a file that is not a regular file; refused");
        bytes.append(buf, std::size_t(n));
    }
    return bytes;
}

/// A number as error messages print it (all significant digits).
inline std::string describe(double v) {
    std::ostringstream s;
    s.precision(17);
    s << v;
    return s.str();
}

/// Text from a file as every reader's error message quotes it: printable ASCII as it is, every other byte
/// as \xNN (a binary file's header is not printed raw), at most 64 bytes of it and then "...".
inline std::string quoted_text(const std::string& text) {
    static const char kHex[] = "0123456789abcdef";
    std::string out;
    for (std::size_t i = 0; i < text.size() && i < 64; ++i) {
        const auto c = static_cast<unsigned char>(text[i]);
        if (c >= 0x20 && c < 0x7f) {
            out += char(c);
        } else {
            out += "\\x";
            out += kHex[c >> 4];
            out += kHex[c & 15];
        }
    }
    return text.size() > 64 ? out + "..." : out;
}

/// A FormatError "path:line: what" (the line counted from 1).
[[noreturn]] inline void fail_line(const std::string& path, std::size_t line, const std::string& what) {
    throw FormatError(path + ":" + std::to_string(line) + ": " + what);
}

}  // namespace detail
}  // namespace sensors
}  // namespace crmap
