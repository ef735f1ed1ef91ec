// The threading contract (map.h, README): const calls on one map may run concurrently; separate maps
// may be integrated concurrently. Checked for equal results here and for data races under
// ThreadSanitizer (make tsan runs this file's tests in a TSan build).
#include <gtest/gtest.h>
#include <tbb/global_control.h>

#include <thread>
#include <vector>

#include "crmap/integrator.h"
#include "crmap/map.h"
#include "crmap/sensors/lidar.h"
#include "crmap/sensors/scene.h"
#include "test_support.h"

namespace {

using crmap::Map;
using crmap::PointSpan;

Map mapped(std::uint64_t seed) {
    Map map;
    crmap::Integrator integ(map);
    const auto scene = crmap::sensors::Scene::box_room_with_pillar();
    crmap::sensors::SimulatedLidar lidar;
    lidar.rays_azimuth = 90;
    const crmap::Vec3 o{-1.0, 0.5, 1.2};
    const auto pts = lidar.scan(scene, o, seed);
    crmap::sensors::integrate_points(integ, PointSpan(pts.data(), pts.size() / 3), o, crmap::sensors::LidarModel{});
    return map;
}

// TBB (used inside OpenVDB's save and the cpu backend) is not built with ThreadSanitizer, and its
// work stealing between threads' stacks reads as races to it. One TBB worker keeps TBB's tasks on the
// thread that made them, so what TSan checks here is the concurrency of crmap's own calls.
TEST(Concurrency, ConstQueriesOnOneMapRunInParallel) {
    tbb::global_control one_worker(tbb::global_control::max_allowed_parallelism, 1);
    const Map map = mapped(1);
    std::vector<double> probes;
    for (int k = 0; k < 4000; ++k) probes.insert(probes.end(), {-4.0 + 0.002 * k, 0.5 - 0.0007 * k, 1.0 + 0.0003 * k});
    const std::size_t n = probes.size() / 3;
    std::vector<float> mean_ref(n), std_ref(n), belief_ref(n * 50);
    map.mean(PointSpan(probes.data(), n), mean_ref.data());
    map.std(PointSpan(probes.data(), n), std_ref.data());
    map.belief(PointSpan(probes.data(), n), belief_ref.data());
    const auto snap_ref = crmap_test::snapshot(map);
    const std::string dir = crmap_test::temp_dir("concurrent");
    std::vector<std::thread> threads;
    std::vector<int> ok(6, 0);
    for (int t = 0; t < 6; ++t)
        threads.emplace_back([&, t] {
            bool good = true;
            for (int rep = 0; rep < 3; ++rep) {
                std::vector<float> mean(n), sd(n), belief(n * 50);
                std::vector<crmap::VoxelState> st(n);
                map.mean(PointSpan(probes.data(), n), mean.data());
                map.std(PointSpan(probes.data(), n), sd.data());
                map.belief(PointSpan(probes.data(), n), belief.data());
                map.state(PointSpan(probes.data(), n), st.data());
                good = good && mean == mean_ref && sd == std_ref && belief == belief_ref;
                if (t % 3 == 0) good = good && crmap_test::snapshot(map) == snap_ref;
                if (t % 3 == 1) map.save(dir + "/m" + std::to_string(t) + ".vdb");
            }
            ok[std::size_t(t)] = good;
        });
    for (auto& th : threads) th.join();
    for (int t = 0; t < 6; ++t) EXPECT_TRUE(ok[std::size_t(t)]) << "thread " << t;
    EXPECT_TRUE(crmap_test::snapshot(Map::load(dir + "/m1.vdb")) == snap_ref);
}

TEST(Concurrency, SeparateMapsIntegrateInParallel) {
    tbb::global_control one_worker(tbb::global_control::max_allowed_parallelism, 1);
    const auto a_ref = crmap_test::snapshot(mapped(2)), b_ref = crmap_test::snapshot(mapped(3));
    crmap_test::MapSnapshot a, b;
    std::thread ta([&] { a = crmap_test::snapshot(mapped(2)); });
    std::thread tb([&] { b = crmap_test::snapshot(mapped(3)); });
    ta.join();
    tb.join();
    EXPECT_TRUE(a == a_ref);
    EXPECT_TRUE(b == b_ref);
}

}  // namespace
