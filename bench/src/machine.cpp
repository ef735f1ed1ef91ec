#include "machine.h"

#include <tbb/blocked_range.h>
#include <tbb/parallel_for.h>

#include <algorithm>
#include <chrono>
#include <cstdlib>
#include <fstream>
#if defined(__GLIBC__)
#include <malloc.h>
#endif
#include <memory>
#include <string>

namespace crmap {
namespace bench {
namespace detail {

double rmw_bandwidth_bytes_per_s() {
    using Clock = std::chrono::steady_clock;
    const std::size_t n = (std::size_t(512) << 20) / sizeof(float);
    const std::size_t grain = std::size_t(1) << 16;
    std::unique_ptr<float[]> x(new float[n]);
    tbb::parallel_for(std::size_t(0), n, grain, [&](std::size_t i0) {
        for (std::size_t i = i0; i < std::min(n, i0 + grain); ++i) x[i] = 1.0f;
    });
    double best_s = 1e30;
    for (int rep = 0; rep < 5; ++rep) {
        const auto t = Clock::now();
        tbb::parallel_for(tbb::blocked_range<std::size_t>(0, n, grain), [&](const tbb::blocked_range<std::size_t>& r) {
            for (std::size_t i = r.begin(); i < r.end(); ++i) x[i] = x[i] * 0.999f + 0.001f;
        });
        best_s = std::min(best_s, std::chrono::duration<double>(Clock::now() - t).count());
    }
    volatile float sink = x[n / 2];
    (void)sink;
    return 2.0 * double(n) * sizeof(float) / best_s;
}

namespace {

// A field of /proc/self/status in KiB; 0 if absent.
std::uint64_t status_kib(const char* key) {
    std::ifstream in("/proc/self/status");
    std::string line;
    const std::string k = std::string(key) + ":";
    while (std::getline(in, line))
        if (line.compare(0, k.size(), k) == 0) return std::strtoull(line.c_str() + k.size(), nullptr, 10);
    return 0;
}

}  // namespace

std::uint64_t peak_resident_bytes() { return status_kib("VmHWM") * 1024; }

bool PeakResident::start() {
    earlier_peak_ = std::max(earlier_peak_, peak_resident_bytes());
#if defined(__GLIBC__)
    malloc_trim(0);  // freed heap pages would otherwise be reused without showing in the peak
#endif
    before_ = status_kib("VmRSS") * 1024;
    std::ofstream clear("/proc/self/clear_refs");
    clear << "5";
    clear.flush();
    fresh_ = bool(clear) && before_ > 0 && peak_resident_bytes() <= before_ + (std::uint64_t(1) << 20);
    return fresh_;
}

std::uint64_t PeakResident::added() {
    if (!fresh_) return 0;
    const std::uint64_t peak = peak_resident_bytes();
    return peak > before_ ? peak - before_ : 0;
}

std::uint64_t PeakResident::process_peak() { return std::max(earlier_peak_, peak_resident_bytes()); }

}  // namespace detail
}  // namespace bench
}  // namespace crmap
