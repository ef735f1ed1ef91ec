// Caps of the readers on work that an input claims rather than holds (docs/hostile-inputs.md lists
// every reader's bound). A file may declare a size or inflate to far more bytes than it contains; the
// readers check each declared size against the bytes present before allocating, and a compressed
// input may inflate only up to the allowance below.
#pragma once

#include <algorithm>
#include <cstdint>

namespace crmap {
namespace sensors {

/// How far a compressed input (gzip, bzip2, the LZF of PCD binary_compressed) may inflate. A file
/// that would inflate past its allowance is refused with a CapacityError naming the file, the
/// compressed size and the allowance; nothing is returned.
struct InflateLimits {
    /// Inflated bytes allowed per compressed byte. Real text logs and point files compress 3–5×
    /// (the data sets of ../shared/data: 2.9×–4.6×); a bomb compresses 1000× (gzip) to millions×
    /// (bzip2).
    std::uint64_t max_ratio = 64;
    /// Allowed whatever the ratio, so that small files are never refused for their ratio.
    std::uint64_t min_allowance_bytes = std::uint64_t(1) << 20;  // 1 MiB
    /// Absolute cap on the inflated bytes of one input.
    std::uint64_t max_bytes = std::uint64_t(1) << 32;  // 4 GiB

    /// The inflated bytes allowed for `compressed_bytes` of input.
    std::uint64_t allowance(std::uint64_t compressed_bytes) const {
        std::uint64_t by_ratio = 0;
        if (__builtin_mul_overflow(compressed_bytes, max_ratio, &by_ratio)) by_ratio = UINT64_MAX;
        return std::min(max_bytes, std::max(min_allowance_bytes, by_ratio));
    }
};

}  // namespace sensors
}  // namespace crmap
