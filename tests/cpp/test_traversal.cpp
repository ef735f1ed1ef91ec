// Voxel traversal against brute force: dense sampling of the segment finds no voxel the DDA missed,
// every voxel appears once, in order, and neighbours share a face.
#include <gtest/gtest.h>

#include <cmath>
#include <random>
#include <set>
#include <tuple>
#include <vector>

#include "traversal.h"

namespace {

using Key = std::tuple<int, int, int>;

Key key_of(double x, double y, double z, double s) {
    return {int(std::floor(x / s + 0.5)), int(std::floor(y / s + 0.5)), int(std::floor(z / s + 0.5))};
}

TEST(Traversal, CoversTheSegmentOnceInOrder) {
    std::mt19937_64 rng(21);
    std::uniform_real_distribution<double> u(-1.0, 1.0);
    for (int trial = 0; trial < 2000; ++trial) {
        const double s = trial % 2 ? 0.1 : 0.37;
        crmap::Vec3 o{3 * u(rng), 3 * u(rng), 3 * u(rng)};
        crmap::Vec3 d{u(rng), u(rng), u(rng)};
        if (trial % 7 == 0) d.z = 0.0;  // axis-parallel components
        if (trial % 11 == 0) d.y = 0.0;
        const double norm = std::sqrt(d.x * d.x + d.y * d.y + d.z * d.z);
        if (norm < 1e-3) continue;
        d = {d.x / norm, d.y / norm, d.z / norm};
        const double extent = 5.0 * std::fabs(u(rng));
        std::vector<Key> walk;
        std::vector<double> dist;
        crmap::detail::traverse_voxels(o, d, extent, s, [&](const openvdb::Coord& c, double r) {
            walk.emplace_back(c.x(), c.y(), c.z());
            dist.push_back(r);
        });
        ASSERT_FALSE(walk.empty());
        EXPECT_EQ(walk.front(), key_of(o.x, o.y, o.z, s));
        const std::set<Key> unique(walk.begin(), walk.end());
        EXPECT_EQ(unique.size(), walk.size()) << "a voxel appeared twice (crm.md §2)";
        for (std::size_t n = 1; n < walk.size(); ++n) {
            const int step = std::abs(std::get<0>(walk[n]) - std::get<0>(walk[n - 1])) +
                             std::abs(std::get<1>(walk[n]) - std::get<1>(walk[n - 1])) +
                             std::abs(std::get<2>(walk[n]) - std::get<2>(walk[n - 1]));
            EXPECT_EQ(step, 1);
        }
        // Every sample of the segment (away from voxel boundaries by more than float noise) is in the walk.
        for (int k = 0; k <= 4000; ++k) {
            const double t = extent * k / 4000.0;
            const Key c = key_of(o.x + t * d.x, o.y + t * d.y, o.z + t * d.z, s);
            EXPECT_TRUE(unique.count(c)) << "trial " << trial << " missed a voxel at t = " << t;
        }
        // r_l is the projection of each voxel centre on the ray.
        for (std::size_t n = 0; n < walk.size(); ++n) {
            const double cx = std::get<0>(walk[n]) * s, cy = std::get<1>(walk[n]) * s, cz = std::get<2>(walk[n]) * s;
            EXPECT_NEAR(dist[n], (cx - o.x) * d.x + (cy - o.y) * d.y + (cz - o.z) * d.z, 1e-9);
        }
        // The walk ends in the voxel holding the segment's end.
        EXPECT_EQ(walk.back(), key_of(o.x + extent * d.x, o.y + extent * d.y, o.z + extent * d.z, s));
    }
}

}  // namespace
