// Sequential integration on an analytic scene with exact ground truth, and bad input handling.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <map>
#include <set>
#include <tuple>

#include "crmap/errors.h"
#include "crmap/integrator.h"
#include "crmap/map.h"
#include "crmap/sensors/lidar.h"
#include "crmap/sensors/scene.h"
#include "test_support.h"

namespace {

using crmap::Map;
using crmap::PointSpan;
using crmap::Vec3;
using crmap::VoxelState;
using crmap::sensors::LidarModel;
using crmap::sensors::Scene;
using crmap::sensors::SimulatedLidar;

struct Scanned {
    Map map;
    std::vector<Vec3> origins;
    std::vector<std::vector<double>> scans;
};

const std::vector<Vec3> kOrigins = {{-3.0, -2.0, 1.2}, {0.0, 2.5, 1.5}, {3.5, -2.5, 1.0}, {-3.5, 2.5, 1.8},
                                    {3.0, 2.0, 1.3},   {-1.0, -3.0, 1.6}};

SimulatedLidar dense_lidar() {
    SimulatedLidar lidar;
    lidar.rays_azimuth = 720;
    lidar.rays_elevation = 48;
    lidar.elevation_min_rad = -0.9;
    lidar.elevation_max_rad = 0.9;
    lidar.range_sigma_m = 0.02;
    return lidar;
}

// n_scans sweeps of the analytic room from the origins above in turn, integrated with a LiDAR model
// whose σ matches the simulated noise.
Scanned scan_room(std::size_t n_scans, SimulatedLidar lidar = dense_lidar()) {
    Scanned s{Map(crmap::MapOptions{}), {}, {}};
    crmap::Integrator integ(s.map);
    const Scene scene = Scene::box_room_with_pillar();
    LidarModel model;
    model.sigma_m = lidar.range_sigma_m;
    for (std::size_t k = 0; k < n_scans; ++k) {
        const Vec3 o = kOrigins[k % kOrigins.size()];
        auto pts = lidar.scan(scene, o, 100 + k);
        crmap::sensors::integrate_points(integ, PointSpan(pts.data(), pts.size() / 3), o, model);
        s.origins.push_back(o);
        s.scans.push_back(std::move(pts));
    }
    return s;
}

const Scanned& many_scans() {
    static const Scanned s = scan_room(24);
    return s;
}

// No solid within `margin` of c along the axes and diagonals.
bool clearly_free(const Scene& scene, const Vec3& c, double margin) {
    for (double dx : {-margin, 0.0, margin})
        for (double dy : {-margin, 0.0, margin})
            for (double dz : {-margin, 0.0, margin})
                if (scene.occupied({c.x + dx, c.y + dy, c.z + dz})) return false;
    return true;
}

TEST(AnalyticRoom, WallsOccupiedInteriorFreeUnseenUnknown) {
    // The scene's faces lie on voxel faces, so every voxel is entirely solid or entirely free.
    const Scanned& s = many_scans();
    const Map& map = s.map;
    const Scene scene = Scene::box_room_with_pillar();

    // Returns per solid voxel over all scans.
    std::map<std::tuple<int, int, int>, int> hits;
    for (const auto& pts : s.scans)
        for (std::size_t n = 0; n < pts.size() / 3; ++n) {
            const auto v = map.index_of({pts[3 * n], pts[3 * n + 1], pts[3 * n + 2]});
            if (scene.occupied(map.center_of(v))) ++hits[{v.i, v.j, v.k}];
        }
    // CRM needs repeated evidence: a return is explained equally well by the last free voxel and the
    // first solid one (their centres are equidistant from a face), and returns from beyond ~15 voxels
    // of still-unknown space are mostly attributed to spurious causes (crm.md §2–3), which leaves a few
    // voxels seen only that way (under the ceiling, beyond the sensors' elevation) near the prior.
    // And a solid voxel behind the first layer that only a few noisy returns reach is crossed by the
    // tails of many rays whose cause lies before it, which may lean it towards free (measured: one of
    // ~30,000 solid voxels, with 4 returns). So: of the solid voxels with 32 returns or more at least
    // 99 % are occupied, and no solid voxel with 8 returns or more is free.
    std::vector<double> well_hit, some_hits;
    for (const auto& [k, count] : hits) {
        const auto c = map.center_of({std::get<0>(k), std::get<1>(k), std::get<2>(k)});
        if (count >= 32) well_hit.insert(well_hit.end(), {c.x, c.y, c.z});
        if (count >= 8) some_hits.insert(some_hits.end(), {c.x, c.y, c.z});
    }
    ASSERT_GT(well_hit.size() / 3, 1000u);
    std::vector<VoxelState> st(well_hit.size() / 3);
    map.state(PointSpan(well_hit.data(), st.size()), st.data());
    EXPECT_GE(double(std::count(st.begin(), st.end(), VoxelState::Occupied)), 0.99 * double(st.size()));
    st.resize(some_hits.size() / 3);
    map.state(PointSpan(some_hits.data(), st.size()), st.data());
    EXPECT_EQ(std::count(st.begin(), st.end(), VoxelState::Free), 0);

    // Interior: every stored voxel two voxels or more from any solid, once confident (σ below half
    // the prior's), is free.
    std::size_t interior = 0, interior_free = 0;
    map.for_each_voxel([&](const crmap::VoxelView& v) {
        const Vec3 c = map.center_of(v.index);
        if (clearly_free(scene, c, 2.0 * map.voxel_size_m()) && v.std < 0.5f * map.prior_std()) {
            ++interior;
            interior_free += map.classify(v.belief, v.std, map.options().state) == VoxelState::Free;
        }
    });
    ASSERT_GT(interior, 50000u);
    EXPECT_EQ(interior_free, interior);

    // Unseen: inside the pillar and the crate, and beyond the walls.
    const double probes[] = {1.5, 0.0, 1.5, -2.7, 1.5, 0.3, 7.0, 0.0, 1.5, 0.0, 6.0, 1.0, 0.0, 0.0, 4.5};
    VoxelState unseen_state[5];
    map.state(PointSpan(probes, 5), unseen_state);
    for (VoxelState v : unseen_state) EXPECT_EQ(v, VoxelState::Unknown);
}

TEST(AnalyticRoom, StdFallsWhereEvidenceAccumulates) {
    const Scanned one = scan_room(1);
    const Scanned& many = many_scans();
    // Every voxel the first scan stored, before and after 23 more scans.
    std::vector<double> pts;
    one.map.for_each_voxel([&](const crmap::VoxelView& v) {
        const Vec3 c = one.map.center_of(v.index);
        pts.insert(pts.end(), {c.x, c.y, c.z});
    });
    const std::size_t n = pts.size() / 3;
    std::vector<float> s1(n), s24(n);
    one.map.std(PointSpan(pts.data(), n), s1.data());
    many.map.std(PointSpan(pts.data(), n), s24.data());
    std::size_t fell = 0;
    double sum1 = 0, sum24 = 0;
    for (std::size_t k = 0; k < n; ++k) {
        fell += s24[k] <= s1[k];
        sum1 += s1[k];
        sum24 += s24[k];
    }
    // (No voxel-by-voxel bound by the prior's σ: under a prior with a small mean, a hit moves a belief
    // towards the middle of [0, 1] and so widens it, which is the model, not an error.)
    EXPECT_LT(sum24, 0.8 * sum1);
    EXPECT_GT(double(fell) / double(n), 0.9);
}

TEST(Integration, ScanInSensorFrameEqualsPointsInWorldFrame) {
    const Scene scene = Scene::box_room_with_pillar();
    SimulatedLidar lidar;
    lidar.rays_azimuth = 90;
    const Vec3 o{0.5, -1.0, 1.2};
    const auto world = lidar.scan(scene, o, 1);
    // A pose rotated 90° about z: p_world = R p_sensor + t, so p_sensor = Rᵀ (p_world − t).
    crmap::Pose T;
    T.R = {0, -1, 0, 1, 0, 0, 0, 0, 1};
    T.t = o;
    std::vector<double> sensor(world.size());
    for (std::size_t n = 0; n < world.size() / 3; ++n) {
        const double x = world[3 * n] - o.x, y = world[3 * n + 1] - o.y, z = world[3 * n + 2] - o.z;
        sensor[3 * n] = y;
        sensor[3 * n + 1] = -x;
        sensor[3 * n + 2] = z;
    }
    Map a, b;
    crmap::Integrator ia(a), ib(b);
    LidarModel model;
    crmap::sensors::integrate_points(ia, PointSpan(world.data(), world.size() / 3), o, model);
    crmap::sensors::integrate_scan(ib, PointSpan(sensor.data(), sensor.size() / 3), T, model);
    // The rotation is exact in binary (entries 0, ±1), so the maps agree bit for bit.
    EXPECT_TRUE(crmap_test::snapshot(a) == crmap_test::snapshot(b));
}

TEST(Integration, NonFinitePointsAreSkippedAndCounted) {
    Map map;
    crmap::Integrator integ(map);
    const double nan = std::nan(""), inf = std::numeric_limits<double>::infinity();
    const double pts[] = {1, 0, 0, nan, 0, 0, 0, inf, 0, 0, 0, 0 /* at the origin */, 0, 2, 0};
    const auto stats = crmap::sensors::integrate_points(integ, PointSpan(pts, 5), {0, 0, 0}, LidarModel{});
    EXPECT_EQ(stats.points_skipped, 3u);
    EXPECT_EQ(stats.rays, 2u);
    EXPECT_EQ(stats.returns, 2u);
    // A finite point whose distance overflows names an origin far outside any map: an error, nothing changed.
    const auto before = crmap_test::snapshot(map);
    EXPECT_THROW(crmap::sensors::integrate_points(integ, PointSpan(pts, 1), {0, 0, 1e200}, LidarModel{}), crmap::ConfigError);
    EXPECT_TRUE(crmap_test::snapshot(map) == before);
}

TEST(Integration, PointsBeyondRangeCarveFreeSpaceToMaxRange) {
    crmap::MapOptions uniform;
    uniform.prior_mean = 0.5;  // the papers' uniform prior, whose product with (1 − m) is known in closed form
    Map map(uniform);
    crmap::Integrator integ(map);
    LidarModel model;
    model.max_range_m = 5.0;
    const double pts[] = {100.0, 0.0, 0.0};
    const auto stats = crmap::sensors::integrate_points(integ, PointSpan(pts, 1), {0, 0, 0}, model);
    EXPECT_EQ(stats.no_returns, 1u);
    // Voxels 0 .. 50 along +x, each once, each with the factor (1 − m).
    EXPECT_EQ(map.num_voxels(), 51u);
    EXPECT_TRUE(map.contains({50, 0, 0}));
    EXPECT_FALSE(map.contains({51, 0, 0}));
    const double probe[] = {2.0, 0.0, 0.0};
    float mean;
    map.mean(PointSpan(probe, 1), &mean);
    // Uniform prior times (1 − m) is a discretised Beta(1, 2): mean Σ m(1 − m) / Σ (1 − m).
    double num = 0, den = 0;
    for (int j = 0; j < 50; ++j) {
        const double m = j / 49.0;
        num += m * (1 - m);
        den += 1 - m;
    }
    EXPECT_NEAR(mean, num / den, 1e-6);
}

TEST(Integration, BadInputThrowsAndLeavesTheMapUnchanged) {
    SimulatedLidar sparse;
    sparse.rays_azimuth = 90;
    Scanned s = scan_room(1, sparse);
    const auto before = crmap_test::snapshot(s.map);
    crmap::Integrator integ(s.map);
    const double pts[] = {1.0, 0.0, 1.0, 2.0, 0.5, 1.0};
    LidarModel bad_model;
    bad_model.sigma_m = -1.0;
    EXPECT_THROW(crmap::sensors::integrate_points(integ, PointSpan(pts, 2), {0, 0, 1}, bad_model), crmap::ConfigError);
    EXPECT_EQ(crmap::sensors::integrate_points(integ, PointSpan(pts, 0), {0, 0, 1}, LidarModel{}).rays, 0u);  // nothing seen
    EXPECT_THROW(crmap::sensors::integrate_points(integ, PointSpan(pts, 2), {std::nan(""), 0, 1}, LidarModel{}),
                 crmap::ConfigError);
    crmap::Pose T;
    T.R[0] = 2.0;  // not a rotation
    EXPECT_THROW(crmap::sensors::integrate_scan(integ, PointSpan(pts, 2), T, LidarModel{}), crmap::ConfigError);
    T = crmap::Pose{};
    T.t.y = std::numeric_limits<double>::infinity();
    EXPECT_THROW(crmap::sensors::integrate_scan(integ, PointSpan(pts, 2), T, LidarModel{}), crmap::ConfigError);
    // A ray with a bad model in the middle of a valid batch: nothing of the batch is applied.
    std::vector<crmap::RayInput> rays(3);
    for (auto& r : rays) {
        r.direction_world = {1, 0, 0};
        r.extent_m = 1.0;
        r.model = LidarModel{}.return_model(0.5, 0.1);
    }
    rays[1].model.spurious = 0.0;
    EXPECT_THROW(integ.integrate(rays), crmap::ConfigError);
    rays[1].model.spurious = 1e-3;
    rays[2].direction_world = {1, 1, 0};
    EXPECT_THROW(integ.integrate(rays), crmap::ConfigError);
    rays[2].direction_world = {1, 0, 0};
    // Pose samples whose weights are not a distribution.
    for (auto& r : rays) {
        r.group = 7;
        r.weight = 0.6;
    }
    EXPECT_THROW(integ.integrate(rays), crmap::ConfigError);
    EXPECT_TRUE(crmap_test::snapshot(s.map) == before);
    rays[0].weight = rays[1].weight = 0.25;
    rays[2].weight = 0.5;
    integ.integrate(rays);  // now they are
    // Options that are no enumerator.
    crmap::IntegratorOptions o;
    o.backend = crmap::Backend(9);
    EXPECT_THROW(crmap::Integrator(s.map, o), crmap::ConfigError);
    o = crmap::IntegratorOptions{};
    o.pose_samples = crmap::SampleCombination(9);
    EXPECT_THROW(crmap::Integrator(s.map, o), crmap::ConfigError);
}

TEST(Integration, AVoxelBudgetStopsTheCallBeforeItChangesAnything) {
    crmap::MapOptions o;
    o.max_voxels = 60;
    Map map(o);
    crmap::Integrator integ(map);
    LidarModel model;
    model.max_range_m = 5.0;
    const double first[] = {2.0, 0.0, 0.0};  // about 21 + 4σ voxels along +x
    crmap::sensors::integrate_points(integ, PointSpan(first, 1), {0, 0, 0}, model);
    const std::size_t stored = map.num_voxels();
    ASSERT_LE(stored, 60u);
    const auto before = crmap_test::snapshot(map);
    const double many[] = {0.0, 4.0, 0.0, 0.0, -4.0, 0.0, 0.0, 0.0, 4.0};
    try {
        crmap::sensors::integrate_points(integ, PointSpan(many, 3), {0, 0, 0}, model);
        ADD_FAILURE() << "the budget was not enforced";
    } catch (const crmap::CapacityError& e) {
        EXPECT_NE(std::string(e.what()).find("max_voxels = 60"), std::string::npos) << e.what();
    }
    EXPECT_TRUE(crmap_test::snapshot(map) == before);
    // Rays through voxels the map already holds need no budget.
    crmap::sensors::integrate_points(integ, PointSpan(first, 1), {0, 0, 0}, model);
    EXPECT_EQ(map.num_voxels(), stored);
    // The budget is part of the map and survives a save.
    const std::string dir = crmap_test::temp_dir("budget");
    map.save(dir + "/m.vdb");
    EXPECT_EQ(Map::load(dir + "/m.vdb").options().max_voxels, 60u);
}

// A no-return ray from origin_world along direction_world (a unit vector) to extent_m.
crmap::RayInput no_return_ray(const crmap::Vec3& origin_world, const crmap::Vec3& direction_world, double extent_m) {
    crmap::RayInput ray;
    ray.origin_world = origin_world;
    ray.direction_world = direction_world;
    ray.extent_m = extent_m;
    ray.model.kind = CRM_RAY_NO_RETURN;
    ray.model.spurious = 1e-3;
    return ray;
}

// The budget's own check costs at most the budget: a ray of 10^7 voxels, whose traversal took 75 s and
// 5.5 GB before the budget refused it, is refused from its extent alone, and many shorter rays are counted only
// until their new voxels pass the room left. Both before the map changes, on the host backends (the
// opencl backend's calls take the same check on the host first).
TEST(Integration, AVoxelBudgetRefusesLongRaysWithoutTraversingThem) {
    for (crmap::Backend backend : {crmap::Backend::Sequential, crmap::Backend::Cpu}) {
        crmap::MapOptions o;
        o.max_voxels = 1000;
        Map map(o);
        crmap::IntegratorOptions io;
        io.backend = backend;
        crmap::Integrator integ(map, io);
        const crmap::RayInput ray = no_return_ray({0.0, 0.0, 0.0}, {1.0, 0.0, 0.0}, 1e6);  // 10^7 voxels of 0.1 m
        try {
            integ.integrate({ray});
            ADD_FAILURE() << "the budget was not enforced";
        } catch (const crmap::CapacityError& e) {
            EXPECT_NE(std::string(e.what()).find("rays[0] alone"), std::string::npos) << e.what();
        }
        // 600 rays of 3 m (30 to 60 voxels each, none shared: each at its own height), far more than 1,000
        // new voxels together: the count stops past 1,000.
        std::vector<crmap::RayInput> rays;
        for (int k = 0; k < 600; ++k) {
            crmap::RayInput r = ray;
            const double a = 2.0 * 3.14159265358979 * k / 600.0;
            r.origin_world = {0.0, 0.0, 0.1 * k};
            r.direction_world = {std::cos(a), std::sin(a), 0.0};
            r.extent_m = 3.0;
            rays.push_back(r);
        }
        try {
            integ.integrate(rays);
            ADD_FAILURE() << "the budget was not enforced";
        } catch (const crmap::CapacityError& e) {
            EXPECT_NE(std::string(e.what()).find("would add more than 1000"), std::string::npos) << e.what();
        }
        EXPECT_EQ(map.num_voxels(), 0u);
    }
}

// Without a budget, a ray whose traversal could take more than 2^32 steps is refused before any memory is
// taken, by a message that says the ray itself is too long (no batch size can help it).
TEST(Integration, ARayBeyondTwoToThe32StepsIsRefusedAsTooLong) {
    Map map;
    crmap::IntegratorOptions io;
    io.backend = crmap::Backend::Cpu;
    crmap::Integrator integ(map, io);
    // Corner to corner, within the index range (±2^30 voxels).
    const double d = 1.0 / std::sqrt(3.0);
    const crmap::RayInput ray = no_return_ray({-1e8, -1e8, -1e8}, {d, d, d}, 2e8 * std::sqrt(3.0));
    try {
        integ.integrate({ray});
        ADD_FAILURE() << "the ray was taken";
    } catch (const crmap::ConfigError& e) {
        EXPECT_NE(std::string(e.what()).find("shorten the rays"), std::string::npos) << e.what();
        EXPECT_EQ(std::string(e.what()).find("max_rays_per_batch"), std::string::npos) << e.what();
    }
    EXPECT_EQ(map.num_voxels(), 0u);
}

}  // namespace
