// Private helpers of the evaluation library's formatters: printf into a string, fixed decimals.
#pragma once

#include <cstdarg>
#include <cstdio>
#include <string>

namespace crmap {
namespace eval {
namespace text {

/// printf's formatting into a std::string.
#if defined(__GNUC__)
__attribute__((format(printf, 1, 2)))
#endif
inline std::string printf_string(const char* format, ...) {
    va_list args;
    va_start(args, format);
    va_list copy;
    va_copy(copy, args);
    const int n = std::vsnprintf(nullptr, 0, format, copy);
    va_end(copy);
    std::string out(n > 0 ? std::size_t(n) : 0, '\0');
    if (n > 0) std::vsnprintf(&out[0], std::size_t(n) + 1, format, args);
    va_end(args);
    return out;
}

/// v with 3 and with 4 decimals.
inline std::string f3(double v) { return printf_string("%.3f", v); }
inline std::string f4(double v) { return printf_string("%.4f", v); }

}  // namespace text
}  // namespace eval
}  // namespace crmap
