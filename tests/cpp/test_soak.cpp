// A soak run on the real LiDAR data: the same keyframes integrated pass after pass into one map. After
// the first passes the map barely grows, and neither may the process: resident memory beyond the
// map's own growth would be a leak (the sanitizer build checks the same run with LeakSanitizer).
#include <gtest/gtest.h>

#include <cstdlib>
#include <fstream>
#include <string>

#include "crmap/integrator.h"
#include "crmap/map.h"
#include "crmap/sensors/hku.h"
#include "crmap/sensors/lidar.h"
#include "test_support.h"

namespace {

// AddressSanitizer keeps freed blocks resident in its quarantine (up to 256 MiB by default) and pads
// every allocation, so resident memory there measures the sanitizer, not crmap: in that build the
// passes still run (LeakSanitizer checks them at exit) but the RSS bound is not applied.
#if defined(__SANITIZE_ADDRESS__)
constexpr bool kAddressSanitizer = true;
#elif defined(__has_feature)
#if __has_feature(address_sanitizer)
constexpr bool kAddressSanitizer = true;
#else
constexpr bool kAddressSanitizer = false;
#endif
#else
constexpr bool kAddressSanitizer = false;
#endif

std::size_t resident_bytes() {
    std::ifstream in("/proc/self/status");
    std::string line;
    while (std::getline(in, line))
        if (line.rfind("VmRSS:", 0) == 0) return std::strtoull(line.c_str() + 6, nullptr, 10) * 1024;
    return 0;
}

TEST(Soak, RepeatedIntegrationOfRealKeyframesHoldsMemoryFlat) {
    const std::string dir = crmap_test::data_dir() + "/lidar3d_hku1";
    if (!crmap_test::exists(dir)) GTEST_SKIP() << "real data not found at " << dir;
    const auto seq = crmap::sensors::HkuSequence::open(dir);
    std::vector<crmap::sensors::PointCloudXYZ> clouds;
    for (std::size_t i = 0; i < 20; ++i) clouds.push_back(seq.points_world(i));
    crmap::MapOptions o;
    o.voxel_size_m = 0.2;
    o.prior_mean = 0.1;
    crmap::Map map(o);
    crmap::IntegratorOptions io;
    io.backend = crmap::Backend::Cpu;
    crmap::Integrator integ(map, io);
    crmap::sensors::LidarModel lidar;
    std::vector<std::size_t> rss, map_bytes;
    for (int pass = 0; pass < 8; ++pass) {
        for (std::size_t i = 0; i < clouds.size(); ++i)
            crmap::sensors::integrate_points(integ, crmap::PointSpan(clouds[i].xyz.data(), clouds[i].size()), seq[i].origin_world, lidar);
        rss.push_back(resident_bytes());
        map_bytes.push_back(map.memory_bytes());
    }
    if (kAddressSanitizer)
        GTEST_SKIP() << "resident memory under AddressSanitizer includes its quarantine; LeakSanitizer checks this run";
    // From pass 2 on: growth of the process beyond the map's own growth, with 16 MiB of slack for the
    // allocator's pools.
    const double process = double(rss.back()) - double(rss[1]);
    const double own = double(map_bytes.back()) - double(map_bytes[1]);
    EXPECT_LT(process - own, 16.0 * (1 << 20)) << "RSS " << rss[1] << " -> " << rss.back() << ", map " << map_bytes[1] << " -> "
                                               << map_bytes.back();
}

}  // namespace
