// Voxel traversal (crmap/traversal.h) against brute force: dense sampling of the segment finds no voxel
// the DDA missed, every voxel appears once, in order, and neighbours share a face; and the voxels an
// integrated ray updates are the traversal's, in its order.
#include <gtest/gtest.h>

#include <cmath>
#include <random>
#include <set>
#include <tuple>
#include <vector>

#include "crmap/integrator.h"
#include "crmap/map.h"
#include "crmap/traversal.h"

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
        crmap::traverse_voxels(o, d, extent, s, [&](const crmap::VoxelIndex& v, double r_m) {
            walk.emplace_back(v.i, v.j, v.k);
            dist.push_back(r_m);
        });
        ASSERT_FALSE(walk.empty());
        EXPECT_LE(walk.size(), crmap::max_traversal_steps(extent, s));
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

TEST(Traversal, IsWhatTheIntegratorUpdates) {
    // One no-return ray into an empty map: the factors it applies (reported by the factor sink, in step
    // order) fall on exactly the traversal's voxels, in the traversal's order, and those are the voxels
    // the map then stores.
    std::mt19937_64 rng(5);
    std::uniform_real_distribution<double> u(-1.0, 1.0);
    for (int trial = 0; trial < 50; ++trial) {
        crmap::MapOptions mo;
        mo.voxel_size_m = trial % 2 ? 0.1 : 0.37;
        crmap::Map map(mo);
        crmap::Integrator integ(map);
        std::vector<Key> applied;
        integ.set_factor_sink([&](const crmap::AppliedFactor* f, std::size_t n) {
            for (std::size_t k = 0; k < n; ++k) applied.emplace_back(f[k].voxel.i, f[k].voxel.j, f[k].voxel.k);
        });
        crmap::RayInput ray;
        ray.origin_world = {3 * u(rng), 3 * u(rng), 3 * u(rng)};
        crmap::Vec3 d{u(rng), u(rng), u(rng)};
        const double norm = std::sqrt(d.x * d.x + d.y * d.y + d.z * d.z);
        if (norm < 1e-3) continue;
        ray.direction_world = {d.x / norm, d.y / norm, d.z / norm};
        ray.extent_m = 4.0 * std::fabs(u(rng));
        ray.model.kind = CRM_RAY_NO_RETURN;
        integ.integrate({ray});
        std::vector<Key> walk;
        crmap::traverse_voxels(ray.origin_world, ray.direction_world, ray.extent_m, mo.voxel_size_m,
                               [&](const crmap::VoxelIndex& v, double) { walk.emplace_back(v.i, v.j, v.k); });
        EXPECT_EQ(applied, walk) << "trial " << trial;
        std::set<Key> stored;
        map.for_each_voxel([&](const crmap::VoxelView& v) { stored.emplace(v.index.i, v.index.j, v.index.k); });
        EXPECT_EQ(stored, std::set<Key>(walk.begin(), walk.end())) << "trial " << trial;
    }
}

}  // namespace
