// Order statistics of the harness's samples (times, deviations).
#pragma once

#include <vector>

namespace crmap {
namespace bench {
namespace detail {

/// The upper median (the element at n/2 once sorted); 0 for no samples.
double median(std::vector<double> samples);

/// The element at floor(q·n) once sorted (clamped to the largest; q = 1: the maximum); 0 for no samples.
double percentile(std::vector<double> samples, double q);

}  // namespace detail
}  // namespace bench
}  // namespace crmap
