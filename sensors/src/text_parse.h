// Helpers of the sensors layer's readers: whole-file reads, strict number parsing (internal).
#pragma once

#include <cerrno>
#include <cstdlib>
#include <fstream>
#include <iterator>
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

/// Parses the whole token as a double (accepting nan/inf spellings); false if anything is left over.
inline bool parse_double(const std::string& token, double* out) {
    if (token.empty()) return false;
    char* end = nullptr;
    errno = 0;
    const double v = std::strtod(token.c_str(), &end);
    if (end != token.c_str() + token.size() || errno == ERANGE) return false;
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

/// The whole file as bytes. Throws IoError naming the path.
inline std::string read_whole_file(const std::string& path) {
    std::ifstream in(path, std::ios::binary);
    if (!in) throw IoError(path + ": cannot open for reading");
    std::string bytes((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
    if (in.bad()) throw IoError(path + ": read error");
    return bytes;
}

/// A number as error messages print it (all significant digits).
inline std::string describe(double v) {
    std::ostringstream s;
    s.precision(17);
    s << v;
    return s.str();
}

}  // namespace detail
}  // namespace sensors
}  // namespace crmap
