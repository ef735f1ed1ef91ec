// Number formatting of the harness's tables and the tool's summaries.
#pragma once

#include <cstdint>
#include <string>

namespace crmap {
namespace bench {

/// What printf would print, as a string: printf_string("%.2f s", seconds).
std::string printf_string(const char* format, ...) __attribute__((format(printf, 1, 2)));

/// 1.50 KiB, 37.44 MiB ... (binary units, two decimals; whole bytes below 1 KiB).
std::string human_bytes(double bytes);

/// 172,502: thousands separated by commas.
std::string grouped(std::uint64_t value);

}  // namespace bench
}  // namespace crmap
