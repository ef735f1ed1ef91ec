// The lean tier (compact records for voxels whose evidence is simple): the compact belief against an
// independent brute-force product of the same factors, its error bound, promotion, every backend and
// storage bit for bit, save/load, factor replay, and agreement with exact CRM on real data.
#include <gtest/gtest.h>
#include <openvdb/openvdb.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <fstream>
#include <functional>
#include <iterator>
#include <random>
#include <stdexcept>

#include <zlib.h>

#include "crmap/errors.h"
#include "crmap/integrator.h"
#include "crmap/kernels/crm_math.h"
#include "crmap/map.h"
#include "crmap/sensors/camera.h"
#include "crmap/sensors/datasets.h"
#include "crmap/sensors/hku.h"
#include "crmap/sensors/lidar.h"
#include "crmap/sensors/scene.h"
#include "test_support.h"

namespace {

using crmap::Backend;
using crmap::Map;
using crmap::MapOptions;
using crmap::PointSpan;
using crmap::Vec3;

MapOptions tiered_options(double tolerance = 1e-3, crmap::BeliefStorage storage = crmap::BeliefStorage::Float32) {
    MapOptions o;
    o.prior_mean = 0.1;
    o.compact_tolerance = tolerance;
    o.storage = storage;
    return o;
}

// `count` no-return rays from the origin along +x, `extent_m` long.
std::vector<crmap::RayInput> no_returns_along_x(int count, double extent_m) {
    std::vector<crmap::RayInput> rays;
    for (int k = 0; k < count; ++k) {
        crmap::RayInput r;
        r.origin_world = {0.0, 0.0, 0.0};
        r.direction_world = {1.0, 0.0, 0.0};
        r.extent_m = extent_m;
        r.model.kind = CRM_RAY_NO_RETURN;
        rays.push_back(r);
    }
    return rays;
}

// Random simple factors at tolerance tau, scaled as the ray pass scales them (max(f(0), f(1)) = 1).
std::vector<crm_factor> random_simple_factors(std::mt19937_64& rng, double tau, int count, double pass_share) {
    std::uniform_real_distribution<double> u(0.0, 1.0);
    std::vector<crm_factor> out;
    for (int k = 0; k < count; ++k) {
        if (u(rng) < pass_share) {
            // (1 − m) + δ m: b = 1, a = δ − 1; a third of them exact (a no-return).
            const double delta = u(rng) < 0.33 ? 0.0 : tau * u(rng);
            out.push_back({float(delta - 1.0), 1.0f});
        } else {
            const double x = tau * (2.0 * u(rng) - 1.0);
            const double scale = std::max(1.0, 1.0 + x);
            out.push_back({float(x / scale), float(1.0 / scale)});
        }
    }
    return out;
}

// Random factors a line holds at tolerance tau, scaled as the ray pass scales them: half of them partial
// passes (1 − m) + δ·m with tau < δ < 1, half the evidence of a stop 1 + x·m with x from tau to 1e5
// (log-uniform), scaled to f(1) = 1.
std::vector<crm_factor> random_line_factors(std::mt19937_64& rng, double tau, int count) {
    std::uniform_real_distribution<double> u(0.0, 1.0);
    std::vector<crm_factor> out;
    for (int k = 0; k < count; ++k) {
        if (u(rng) < 0.5) {
            const double delta = tau + (1.0 - 2.0 * tau) * u(rng);
            out.push_back({float(delta - 1.0), 1.0f});
        } else {
            const double x = tau * std::pow(1e5 / tau, u(rng)) * 1.001;
            out.push_back({float(x / (1.0 + x)), float(1.0 / (1.0 + x))});
        }
    }
    return out;
}


// The belief p times the factors, one at a time in double, normalised after each (no series, no float
// exp): the independent reference for a compact record.
std::vector<double> times_factors(std::vector<double> p, const std::vector<crm_factor>& factors) {
    const std::size_t n = p.size();
    for (const crm_factor& f : factors) {
        double sum = 0.0;
        for (std::size_t j = 0; j < n; ++j) sum += (p[j] *= std::max(0.0, double(f.a) * double(j) / double(n - 1) + double(f.b)));
        for (double& x : p) x /= sum;
    }
    return p;
}

// The exact product of factors applied to the discretised prior as the map holds it (its own masses, so
// the comparison isolates the factors).
std::vector<double> brute_force_belief(const Map& map, const std::vector<crm_factor>& factors) {
    const auto& prior = map.prior_belief();
    return times_factors(std::vector<double>(prior.begin(), prior.end()), factors);
}

double total_variation(const std::vector<double>& p, const std::vector<double>& q) {
    double tv = 0.0;
    for (std::size_t j = 0; j < p.size(); ++j) tv += std::fabs(p[j] - q[j]);
    return tv;
}

TEST(Tier, CompactBeliefMatchesTheBruteForceProductWithinItsBound) {
    // Over randomised counts and mixes of pass-throughs and near-identities, with up to a record's lines
    // of other factors among them, the record takes the factors it can (a prefix) and its belief is
    // within its own total-variation bound of the exact product of that prefix (plus float rounding of
    // the masses: 2e-5 over 50 levels), and mean and variance follow. The bound's series part holds for
    // every level, so it still holds after more evidence (returns, partial passes) multiplies both
    // beliefs: within e^(2S) − 1 of the exact product then, for records whose m = 1 mass is exactly 0
    // (an exact pass) or that hold no pass.
    std::mt19937_64 rng(11);
    for (double tau : {1e-3, 1e-2, 3e-2}) {
        Map map(tiered_options(tau));
        const int n = map.levels();
        for (int trial = 0; trial < 400; ++trial) {
            const int count = 1 + int(rng() % 400);
            const double pass_share = double(rng() % 5) / 4.0;
            auto factors = random_simple_factors(rng, tau, count, pass_share);
            for (const crm_factor& f : random_line_factors(rng, tau, int(rng() % (CRM_COMPACT_LINES + 1))))
                factors.insert(factors.begin() + std::ptrdiff_t(rng() % (factors.size() + 1)), f);
            crm_compact c{};
            std::vector<crm_u32> order(factors.size());
            for (std::size_t k = 0; k < order.size(); ++k) order[k] = crm_u32(k);
            int skipped = 0;
            const int taken = crm_compact_absorb(&c, factors.data(), order.data(), int(order.size()), tau, map.tier_table().data(), map.level_values().data(), map.levels(), &skipped);
            ASSERT_GE(taken, 1);
            factors.resize(std::size_t(taken));
            const double series = crm_compact_series_bound(c, tau, crm_tier_t3_top(map.tier_table().data(), map.levels()));
            EXPECT_LE(series, 0.5 * tau);
            std::vector<float> p(static_cast<std::size_t>(n));
            double bound = 0.0;
            float mean = 0.0f;
            crm_compact_belief(c, map.tier_table().data(), map.level_values().data(), n, tau, p.data(), &mean, &bound);
            float stats_mean, stats_var;
            crm_belief_stats(p.data(), map.level_values().data(), n, &stats_mean, &stats_var);
            EXPECT_EQ(mean, stats_mean);  // the cached mean is exactly the statistics of the belief
            const auto exact = brute_force_belief(map, factors);
            std::vector<double> compact(p.begin(), p.end()), floored(exact);
            for (double& x : floored) x = std::max(x, double(CRM_MASS_FLOOR));
            double mean_c = 0.0, mean_e = 0.0;
            for (int j = 0; j < n; ++j) {
                mean_c += compact[std::size_t(j)] * j / (n - 1);
                mean_e += floored[std::size_t(j)] * j / (n - 1);
            }
            EXPECT_LE(total_variation(compact, floored), bound + 2e-5) << "tau " << tau << " trial " << trial << " count " << count;
            EXPECT_LE(std::fabs(mean_c - mean_e), bound + 2e-5);
            // More evidence: a handful of returns and partial passes, on both beliefs.
            const bool top_exact = c.passes == 0.0f || c.odds1 / c.passes < 1e-30f;
            if (!top_exact) continue;
            const auto later = random_line_factors(rng, tau, 1 + int(rng() % 12));
            const double later_tv = total_variation(times_factors(compact, later), times_factors(floored, later));
            EXPECT_LE(later_tv, std::expm1(2.0 * (series + CRM_LINE_ERROR)) + 2e-5)
                << "tau " << tau << " trial " << trial << " after " << later.size() << " more factors";
        }
    }
}

TEST(Tier, RecordsTakenTogetherGiveEachRecordsStatisticsBitForBit) {
    // The host's belief pass and a CPU device take the statistics of compact voxels CRM_COMPACT_BATCH at a
    // time (crm_compact_stats16); a GPU and the queries take them one at a time (crm_compact_belief). They
    // must agree bit for bit on every record, whatever its neighbours in the batch: records built from
    // randomised factors (passes, near-identities, lines, m = 1 masses exactly 0 or not), batches of 1 to
    // CRM_COMPACT_BATCH, level counts that fill whole blocks of eight and ones that leave a tail; the
    // variance, asked for, is crm_belief_stats' of the materialised belief.
    std::mt19937_64 rng(23);
    for (int levels : {2, 7, 8, 21, 50, 64, 101}) {
        for (double tau : {1e-3, 3e-2}) {
            MapOptions options = tiered_options(tau);
            options.levels = levels;
            Map map(options);
            const float* table = map.tier_table().data();
            const float* level = map.level_values().data();
            for (int trial = 0; trial < 60; ++trial) {
                const int count = 1 + int(rng() % CRM_COMPACT_BATCH);
                crm_compact records[CRM_COMPACT_BATCH];
                for (int r = 0; r < count; ++r) {
                    auto factors = random_simple_factors(rng, tau, int(rng() % 300), double(rng() % 5) / 4.0);
                    for (const crm_factor& f : random_line_factors(rng, tau, int(rng() % (CRM_COMPACT_LINES + 1))))
                        factors.insert(factors.begin() + std::ptrdiff_t(rng() % (factors.size() + 1)), f);
                    std::vector<crm_u32> order(factors.size());
                    for (std::size_t k = 0; k < order.size(); ++k) order[k] = crm_u32(k);
                    records[r] = crm_compact{};
                    int skipped = 0;
                    crm_compact_absorb(&records[r], factors.data(), order.data(), int(order.size()), tau, table, level, levels, &skipped);
                }
                if (trial % 5 == 0) {  // exact passes only, so m = 1 holds no mass, beside two lines
                    records[0] = crm_compact{};
                    records[0].passes = 30.0f;
                    records[0].line[0] = -0.4f;
                    records[0].line[2] = 0.3f;
                }
                float means[CRM_COMPACT_BATCH], vars[CRM_COMPACT_BATCH], totals[CRM_COMPACT_BATCH];
                double bounds[CRM_COMPACT_BATCH];
                crm_compact_stats16(records, count, table, level, levels, tau, means, vars, bounds, totals);
                for (int r = 0; r < count; ++r) {
                    std::vector<float> p(static_cast<std::size_t>(levels));
                    float mean = 0.0f, stats_mean = 0.0f, var = 0.0f;
                    double bound = 0.0;
                    crm_compact_belief(records[r], table, level, levels, tau, p.data(), &mean, &bound);
                    crm_belief_stats(p.data(), level, levels, &stats_mean, &var);  // what a query of the voxel reads
                    EXPECT_EQ(std::memcmp(&means[r], &mean, sizeof mean), 0) << means[r] << " against " << mean << ", levels " << levels << " trial " << trial << " record " << r;
                    EXPECT_EQ(std::memcmp(&means[r], &stats_mean, sizeof mean), 0);
                    EXPECT_EQ(std::memcmp(&vars[r], &var, sizeof var), 0) << vars[r] << " against " << var << ", levels " << levels << " trial " << trial << " record " << r;
                    EXPECT_EQ(std::memcmp(&bounds[r], &bound, sizeof bound), 0) << "levels " << levels << " trial " << trial << " record " << r;
                    // The masses' sum: 1 up to float rounding of `levels` terms and the floor.
                    EXPECT_NEAR(totals[r], 1.0f, 1e-5f) << "levels " << levels << " trial " << trial << " record " << r;
                }
                float again[CRM_COMPACT_BATCH];
                double bounds_again[CRM_COMPACT_BATCH];
                crm_compact_stats16(records, count, table, level, levels, tau, again, nullptr, bounds_again, nullptr);  // no variance asked
                EXPECT_EQ(std::memcmp(again, means, sizeof(float) * std::size_t(count)), 0);
            }
        }
    }
}

TEST(Tier, ARecordHoldsItsLinesAndStopsAtTheNext) {
    // A record takes CRM_COMPACT_LINES factors that are not simple, in order, and stops at the next; a stop
    // so strong that its smallest value is below CRM_LINE_MIN, or a factor ∝ m, needs a histogram at once.
    // A simple pass-through the series bound has no room for takes a line.
    const double tau = 0.03;
    Map map(tiered_options(tau));
    std::mt19937_64 rng(5);
    std::vector<crm_factor> factors = random_simple_factors(rng, 1e-5, 10, 0.5);  // well within the series bound
    const auto lines = random_line_factors(rng, tau, CRM_COMPACT_LINES + 1);
    for (std::size_t i = 0; i < lines.size(); ++i) factors.insert(factors.begin() + std::ptrdiff_t(2 * i + 1), lines[i]);
    std::vector<crm_u32> order(factors.size());
    for (std::size_t k = 0; k < order.size(); ++k) order[k] = crm_u32(k);
    crm_compact c{};
    int skipped = 0;
    EXPECT_EQ(crm_compact_absorb(&c, factors.data(), order.data(), int(order.size()), tau, map.tier_table().data(), map.level_values().data(), map.levels(), &skipped), 2 * CRM_COMPACT_LINES + 1);
    for (int i = 0; i < CRM_COMPACT_LINES; ++i) EXPECT_NE(c.line[i], 0.0f);
    const double x = 2.0 / CRM_LINE_MIN;  // 1 / (1 + x) below CRM_LINE_MIN
    for (const crm_factor f : {crm_factor{float(x / (1.0 + x)), float(1.0 / (1.0 + x))}, crm_factor{1.0f, 0.0f}}) {
        double value = 0.0;
        EXPECT_EQ(crm_factor_kind(f, tau, &value), CRM_FACTOR_FULL);
    }
    // A pass-through with δ = τ is simple, but its series term at the top level, (τ·T)³/3, is past τ/2:
    // the record holds it as the line −δ and its sums stay as they were.
    const crm_factor wide{float(tau - 1.0), 1.0f};
    double value = 0.0;
    ASSERT_EQ(crm_factor_kind(wide, tau, &value), CRM_FACTOR_PASS);
    crm_compact d{};
    const crm_u32 first = 0;
    EXPECT_EQ(crm_compact_absorb(&d, &wide, &first, 1, tau, map.tier_table().data(), map.level_values().data(), map.levels(), &skipped), 1);
    EXPECT_EQ(d.passes, 0.0f);
    EXPECT_EQ(d.line[0], float(-value));
}

TEST(Tier, AStopAfterPassesReachedTheFloorPromotes) {
    // Exact CRM floors every mass after every update, so levels that passes pushed to the floor climb
    // back from it when returns arrive; a record cannot, so it takes no stop once a level below m = 1 is
    // under CRM_FLOOR_MARGIN. Few passes leave every level above it and the stop is taken.
    const double tau = 0.03;
    Map map(tiered_options(tau));
    const double x = 200.0;
    const crm_factor stop{float(x / (1.0 + x)), float(1.0 / (1.0 + x))};
    for (int passes : {3, 300}) {
        std::vector<crm_factor> factors(std::size_t(passes), crm_factor{-1.0f, 1.0f});
        factors.push_back(stop);
        std::vector<crm_u32> order(factors.size());
        for (std::size_t k = 0; k < order.size(); ++k) order[k] = crm_u32(k);
        crm_compact c{};
        int skipped = 0;
        const int taken = crm_compact_absorb(&c, factors.data(), order.data(), int(order.size()), tau, map.tier_table().data(),
                                             map.level_values().data(), map.levels(), &skipped);
        EXPECT_EQ(taken, passes == 3 ? passes + 1 : passes) << passes << " passes";
    }
}

TEST(Tier, ReturnsAfterManyPassesAgreeWithExactCrm) {
    // Hundreds of no-returns through a voxel, then returns from it: the tiered map's mean there follows
    // exact CRM's (the floor rule above; without it the record's levels climb from far below the floor).
    auto mean_at_end = [](double tolerance) {
        MapOptions o = tiered_options(tolerance);
        Map map(o);
        crmap::Integrator integ(map);
        crmap::sensors::LidarModel lidar;
        const auto passes = no_returns_along_x(400, 4.0);
        for (int k = 0; k < 4; ++k) integ.integrate(passes);
        const double pts[3] = {2.0, 0.0, 0.0};
        for (int k = 0; k < 30; ++k) crmap::sensors::integrate_points(integ, PointSpan(pts, 1), Vec3{0.0, 0.0, 0.0}, lidar);
        float mean;
        map.mean(PointSpan(pts, 1), &mean);
        return mean;
    };
    const float exact = mean_at_end(0.0), tiered = mean_at_end(0.03);
    EXPECT_GT(exact, 0.5f);
    EXPECT_NEAR(tiered, exact, 1e-3);
}

TEST(Tier, PurePassesAreHeldExactly) {
    // k exact pass-throughs: prior × (1 − m)^k, to float precision of the masses (1e-5 relative where
    // the mass is above 1e-20; the exp and the tables each round once).
    Map map(tiered_options());
    const int n = map.levels();
    for (int k : {1, 2, 7, 40, 300}) {
        crm_compact c{};
        c.passes = float(k);
        std::vector<float> p(static_cast<std::size_t>(n));
        double bound = 1.0;
        crm_compact_belief(c, map.tier_table().data(), map.level_values().data(), n, 1e-3, p.data(), nullptr, &bound);
        const auto exact = brute_force_belief(map, std::vector<crm_factor>(std::size_t(k), crm_factor{-1.0f, 1.0f}));
        EXPECT_EQ(bound, 0.0);
        for (int j = 0; j < n; ++j) {
            const double e = exact[std::size_t(j)];
            if (e > 1e-20) EXPECT_NEAR(p[std::size_t(j)], e, 1e-5 * e + 1e-9) << "k " << k << " level " << j;
            else EXPECT_LE(p[std::size_t(j)], 1e-19f);
        }
    }
}

TEST(Tier, TheTierTableIsTheMapsOwn) {
    // With the map's table and levels the kernel materialises the empty record (a voxel no factor has
    // reached yet) to the map's prior bit for bit; a map without the lean tier has no table.
    Map map(tiered_options());
    ASSERT_EQ(map.tier_table().size(), CRM_TIER_ROWS * std::size_t(map.levels()));
    std::vector<float> p(std::size_t(map.levels()));
    crm_compact_expand(crm_compact{}, map.tier_table().data(), map.level_values().data(), map.levels(), p.data());
    EXPECT_EQ(p, map.prior_belief());
    EXPECT_TRUE(Map(tiered_options(0.0)).tier_table().empty());
}

TEST(Tier, QueriesOfACompactVoxelAreItsMaterialisedBelief) {
    // A map's mean, std, belief and state of a compact voxel are computed from the belief it
    // materialises to, recomputed here independently in double.
    Map map(tiered_options());
    crmap::Integrator integ(map);
    integ.integrate(no_returns_along_x(5, 2.0));
    EXPECT_EQ(map.num_compact_voxels(), map.num_voxels());
    const double pts[3] = {1.0, 0.0, 0.0};
    std::vector<float> belief(std::size_t(map.levels()));
    float mean, std;
    map.belief(PointSpan(pts, 1), belief.data());
    map.mean(PointSpan(pts, 1), &mean);
    map.std(PointSpan(pts, 1), &std);
    double m = 0.0, m2 = 0.0, total = 0.0;
    for (int j = 0; j < map.levels(); ++j) {
        const double x = double(j) / (map.levels() - 1);
        m += belief[std::size_t(j)] * x;
        m2 += belief[std::size_t(j)] * x * x;
        total += belief[std::size_t(j)];
    }
    EXPECT_NEAR(total, 1.0, 1e-6);
    EXPECT_NEAR(mean, m, 1e-6);
    EXPECT_NEAR(std, std::sqrt(m2 - m * m), 1e-5);
    // Five exact passes: prior × (1 − m)^5.
    const auto exact = brute_force_belief(map, std::vector<crm_factor>(5, crm_factor{-1.0f, 1.0f}));
    for (int j = 0; j < map.levels(); ++j) EXPECT_NEAR(belief[std::size_t(j)], exact[std::size_t(j)], 1e-5 * exact[std::size_t(j)] + 1e-12);
}

TEST(Tier, HitsBeyondTheLinesPromoteTheVoxel) {
    // One hit is a line of the hit voxel's record: every voxel stays compact, the hit voxel
    // occupied-leaning and the voxels on the way free-leaning. More hits than a record has lines
    // promote it.
    Map map(tiered_options());
    crmap::Integrator integ(map);
    crmap::sensors::LidarModel lidar;
    const double pts[3] = {2.0, 0.0, 0.0};
    crmap::sensors::integrate_points(integ, PointSpan(pts, 1), Vec3{0.0, 0.0, 0.0}, lidar);
    ASSERT_GT(map.num_voxels(), 0u);
    EXPECT_EQ(map.num_compact_voxels(), map.num_voxels());
    float at_hit, on_way;
    const double way[3] = {1.0, 0.0, 0.0};
    map.mean(PointSpan(pts, 1), &at_hit);
    map.mean(PointSpan(way, 1), &on_way);
    EXPECT_GT(at_hit, map.prior_mean());
    EXPECT_LT(on_way, map.prior_mean());
    for (int k = 0; k < CRM_COMPACT_LINES; ++k)
        crmap::sensors::integrate_points(integ, PointSpan(pts, 1), Vec3{0.0, 0.0, 0.0}, lidar);
    EXPECT_LT(map.num_compact_voxels(), map.num_voxels());  // the hit voxel needs a histogram now
    float after;
    map.mean(PointSpan(pts, 1), &after);
    EXPECT_GT(after, at_hit);
}

using crmap_test::have_opencl;
using crmap_test::room_sweeps;
using crmap_test::Sweep;

crmap_test::MapSnapshot run(const MapOptions& mo, Backend backend, std::size_t per_batch, const std::vector<Sweep>& sweeps,
                            std::size_t* compact = nullptr) {
    Map map(mo);
    crmap::IntegratorOptions o;
    o.backend = backend;
    o.max_rays_per_batch = per_batch;
    crmap::Integrator integ(map, o);
    crmap::sensors::LidarModel lidar;
    for (const Sweep& s : sweeps)
        crmap::sensors::integrate_points(integ, PointSpan(s.points.data(), s.points.size() / 3), s.origin, lidar);
    if (compact) *compact = map.num_compact_voxels();
    return crmap_test::snapshot(map);
}

TEST(Tier, EveryBackendAndStorageAgreesBitForBit) {
    const auto sweeps = room_sweeps(3, 180);
    for (auto storage : {crmap::BeliefStorage::Float32, crmap::BeliefStorage::Float16, crmap::BeliefStorage::Log8}) {
        const auto mo = tiered_options(1e-3, storage);
        std::size_t compact = 0;
        const auto seq = run(mo, Backend::Sequential, 0, sweeps, &compact);
        EXPECT_GT(compact, 0u);
        EXPECT_TRUE(run(mo, Backend::Cpu, 1, sweeps) == seq) << to_string(storage);
        if (have_opencl()) {
            const auto cpu = run(mo, Backend::Cpu, 0, sweeps);
            EXPECT_TRUE(run(mo, Backend::OpenCL, 0, sweeps) == cpu) << to_string(storage);
        }
    }
}

TEST(Tier, ToleranceZeroIsTheExactEngine) {
    // compact_tolerance 0 keeps no compact record and stores every voxel's histogram from its creation.
    const auto sweeps = room_sweeps(2, 90);
    MapOptions exact = tiered_options(0.0);
    std::size_t compact = 1;
    run(exact, Backend::Cpu, 0, sweeps, &compact);
    EXPECT_EQ(compact, 0u);
    MapOptions bad = tiered_options(0.2);
    EXPECT_THROW(Map{bad}, crmap::ConfigError);
    bad.compact_tolerance = -1e-3;
    EXPECT_THROW(Map{bad}, crmap::ConfigError);
}

TEST(Tier, SaveAndLoadKeepTheTierAndContinueBitForBit) {
    const auto sweeps = room_sweeps(3, 120);
    const std::string dir = crmap_test::temp_dir("tier");
    for (auto storage : {crmap::BeliefStorage::Float32, crmap::BeliefStorage::Log8}) {
        Map map(tiered_options(1e-3, storage));
        crmap::IntegratorOptions io;
        io.backend = Backend::Cpu;
        crmap::sensors::LidarModel lidar;
        {
            crmap::Integrator integ(map, io);
            for (int k = 0; k < 2; ++k)
                crmap::sensors::integrate_points(integ, PointSpan(sweeps[k].points.data(), sweeps[k].points.size() / 3),
                                                 sweeps[k].origin, lidar);
        }
        const std::string path = dir + "/tier_" + to_string(storage) + ".vdb";
        map.save(path);
        Map loaded = Map::load(path);
        EXPECT_EQ(loaded.num_compact_voxels(), map.num_compact_voxels());
        EXPECT_EQ(loaded.options().compact_tolerance, map.options().compact_tolerance);
        EXPECT_TRUE(crmap_test::snapshot(loaded) == crmap_test::snapshot(map));
        // Both go on with the third sweep to the same map.
        for (Map* m : {&map, &loaded}) {
            crmap::Integrator integ(*m, io);
            crmap::sensors::integrate_points(integ, PointSpan(sweeps[2].points.data(), sweeps[2].points.size() / 3),
                                             sweeps[2].origin, lidar);
        }
        EXPECT_TRUE(crmap_test::snapshot(loaded) == crmap_test::snapshot(map)) << to_string(storage);
    }
}

// The maps of the version 3 files in tests/data/maps, each rebuilt here from the same rays (the files
// were saved by the version 3 writer, before the beliefs moved out of the grids, and gzipped: 62 grids
// of one leaf are 0.6 MB of OpenVDB node masks): "passes" (no-return rays: compact records only), "hits"
// (one LiDAR return: a record with a line), "log8" (LiDAR returns on a wall in log8 storage: records and
// histograms) and "exact" (the same returns without the tier: histograms and cached variances).
Map former_fixture_map(const std::string& name) {
    // The rays stay in or next to the leaf of voxels (0..7)³, so that each grid holds a few leaves.
    const Vec3 origin{0.1, 0.1, 0.1};
    crmap::sensors::LidarModel lidar;
    if (name == "passes") {
        Map map(tiered_options(0.03));
        std::vector<crmap::RayInput> rays;
        for (int k = 0; k < 40; ++k) {
            crmap::RayInput r;
            r.origin_world = origin;
            r.direction_world = {std::cos(0.02 * k), std::sin(0.02 * k), 0.0};
            r.extent_m = 0.55;
            r.model.kind = CRM_RAY_NO_RETURN;
            rays.push_back(r);
        }
        crmap::Integrator(map).integrate(rays);
        return map;
    }
    std::vector<double> points{0.5, 0.1, 0.1};
    if (name != "hits")
        for (int k = 0; k < 30; ++k) points.insert(points.end(), {0.5, 0.1 + 0.015 * k, 0.1 + 0.01 * (k % 3)});
    Map map(name == "hits"   ? tiered_options(0.03)
            : name == "log8" ? tiered_options(0.03, crmap::BeliefStorage::Log8)
                             : tiered_options(0.0));
    crmap::Integrator integ(map);
    crmap::sensors::integrate_points(integ, PointSpan(points.data(), points.size() / 3), origin, lidar);
    return map;
}

// Rewrites the crmap map file at `in` into `out` with `edit` applied to its grids and metadata, and a
// fresh crmap trailer (checksum), as a file of another version or a hostile one would be.
void rewrite_map_file(const std::string& in, const std::string& out,
                      const std::function<void(openvdb::GridPtrVec&, openvdb::MetaMap&)>& edit) {
    openvdb::initialize();
    openvdb::io::File file(in);
    file.open(false);
    openvdb::GridPtrVec grids = *file.getGrids();
    openvdb::MetaMap meta = *file.getMetadata();
    file.close();
    edit(grids, meta);
    const std::string body_path = out + ".body";
    openvdb::io::File(body_path).write(grids, meta);
    std::ifstream is(body_path, std::ios::binary);
    std::string body((std::istreambuf_iterator<char>(is)), std::istreambuf_iterator<char>());
    std::remove(body_path.c_str());
    std::ofstream(out, std::ios::binary) << crmap_test::with_map_trailer(body);
}

// The version 3 file of fixture `name`, unpacked into `dir`.
std::string former_fixture_file(const std::string& name, const std::string& dir) {
    const std::string packed = std::string(CRMAP_SOURCE_DIR) + "/tests/data/maps/v3_" + name + ".vdb.gz";
    gzFile in = gzopen(packed.c_str(), "rb");
    if (!in) throw std::runtime_error("cannot open " + packed);
    std::string bytes;
    char buf[1 << 16];
    for (int got; (got = gzread(in, buf, sizeof buf)) > 0;) bytes.append(buf, std::size_t(got));
    gzclose(in);
    const std::string path = dir + "/v3_" + name + ".vdb";
    std::ofstream(path, std::ios::binary) << bytes;
    return path;
}

TEST(Tier, FormerFilesLoadAndRecordsWithBadLinesAreRefused) {
    // Version 3 files load as the maps they were saved from, go on as those maps do, and save as the
    // current version; a version 2 file (records without lines) loads as records with empty lines; a
    // record whose line is out of its range, or that lost the lines its belief holds, is refused by name.
    const std::string dir = crmap_test::temp_dir("tierfile");
    crmap::sensors::LidarModel lidar;
    const double next_point[3] = {0.4, 0.3, 0.1};
    for (const char* name : {"passes", "hits", "log8", "exact"}) {
        Map map = former_fixture_map(name);
        if (std::string(name) == "log8") {
            ASSERT_GT(map.num_compact_voxels(), 0u);
            ASSERT_LT(map.num_compact_voxels(), map.num_voxels());
        }
        Map loaded = Map::load(former_fixture_file(name, dir));
        EXPECT_EQ(loaded.num_voxels(), map.num_voxels()) << name;
        EXPECT_EQ(loaded.num_compact_voxels(), map.num_compact_voxels()) << name;
        EXPECT_EQ(loaded.options().storage, map.options().storage) << name;
        EXPECT_EQ(loaded.options().compact_tolerance, map.options().compact_tolerance) << name;
        EXPECT_TRUE(crmap_test::snapshot(loaded) == crmap_test::snapshot(map)) << name;
        for (Map* m : {&map, &loaded}) {
            crmap::Integrator integ(*m);
            crmap::sensors::integrate_points(integ, PointSpan(next_point, 1), Vec3{0.1, 0.1, 0.1}, lidar);
        }
        EXPECT_TRUE(crmap_test::snapshot(loaded) == crmap_test::snapshot(map)) << name;
        const std::string upgraded = dir + "/upgraded.vdb";
        loaded.save(upgraded);
        EXPECT_TRUE(crmap_test::snapshot(Map::load(upgraded)) == crmap_test::snapshot(map)) << name;
    }

    const Map passes_only = former_fixture_map("passes");
    const std::string v2 = dir + "/passes_v2.vdb";
    auto as_version2 = [](openvdb::GridPtrVec& grids, openvdb::MetaMap& meta) {
        grids.erase(std::remove_if(grids.begin(), grids.end(),
                                   [](const openvdb::GridBase::Ptr& g) {
                                       return g->getName().rfind("compact_line", 0) == 0 || g->getName() == "compact_odds3";
                                   }),
                    grids.end());
        meta.removeMeta("crmap_format_version");
        meta.insertMeta("crmap_format_version", openvdb::Int32Metadata(2));
    };
    rewrite_map_file(former_fixture_file("passes", dir), v2, as_version2);
    const Map loaded = Map::load(v2);
    EXPECT_EQ(loaded.num_compact_voxels(), passes_only.num_compact_voxels());
    EXPECT_TRUE(crmap_test::snapshot(loaded) == crmap_test::snapshot(passes_only));

    const Map hits = former_fixture_map("hits");
    ASSERT_EQ(hits.num_compact_voxels(), hits.num_voxels());  // the hit is held as a line
    const std::string with_lines = former_fixture_file("hits", dir), lost = dir + "/hits_v2.vdb", bad = dir + "/hits_bad.vdb";
    rewrite_map_file(with_lines, lost, as_version2);
    crmap_test::expect_load_refused(lost, "disagrees with its belief");
    rewrite_map_file(with_lines, bad, [](openvdb::GridPtrVec& grids, openvdb::MetaMap&) {
        for (auto& g : grids)
            if (g->getName() == "compact_line0") {
                auto& tree = openvdb::gridPtrCast<openvdb::FloatGrid>(g)->tree();
                for (auto v = tree.beginValueOn(); v; ++v) v.setValue(1.5f);
            }
    });
    crmap_test::expect_load_refused(bad, "has line 0 = 1.5, outside its range");
}

TEST(Tier, ReplayedFactorsReproduceATieredMap) {
    const auto sweeps = room_sweeps(2, 120);
    Map map(tiered_options()), replay(tiered_options());
    crmap::IntegratorOptions io;
    io.backend = Backend::Cpu;
    crmap::Integrator integ(map, io), other(replay, io);
    std::vector<crmap::AppliedFactor> batch;
    integ.set_factor_sink([&](const crmap::AppliedFactor* f, std::size_t n) {
        batch.assign(f, f + n);
        other.apply_factors(batch.data(), batch.size());
    });
    crmap::sensors::LidarModel lidar;
    for (const Sweep& s : sweeps)
        crmap::sensors::integrate_points(integ, PointSpan(s.points.data(), s.points.size() / 3), s.origin, lidar);
    EXPECT_TRUE(crmap_test::snapshot(map) == crmap_test::snapshot(replay));
    EXPECT_EQ(map.num_compact_voxels(), replay.num_compact_voxels());
}

TEST(Tier, SetBeliefPromotesAVoxel) {
    Map map(tiered_options());
    std::vector<float> b(std::size_t(map.levels()), 0.0f);
    b.back() = 1.0f;
    map.set_belief({{3, 4, 5}}, b.data());
    EXPECT_EQ(map.num_voxels(), 1u);
    EXPECT_EQ(map.num_compact_voxels(), 0u);
    float mean;
    const double p[3] = {0.3, 0.4, 0.5};
    map.mean(PointSpan(p, 1), &mean);
    EXPECT_GT(mean, 0.99f);
}

// How far a tiered map is from the exact one built from the same rays: the share of voxels whose
// state differs and the 99.9th percentile of |Δ mean| (the lean tier's targets: 0.1 % and 0.01).
struct Agreement {
    double states_differ = 1.0, p999_abs_dmean = 1.0, compact_share = 0.0;
};

Agreement compare_with_exact(const std::function<void(crmap::Integrator&)>& feed, MapOptions o) {
    auto build = [&](Map& map) {
        crmap::IntegratorOptions io;
        io.backend = Backend::Cpu;
        crmap::Integrator integ(map, io);
        feed(integ);
    };
    o.compact_tolerance = 0.0;
    Map exact(o);
    build(exact);
    o.compact_tolerance = MapOptions{}.compact_tolerance;
    Map tiered(o);
    build(tiered);
    EXPECT_EQ(exact.num_voxels(), tiered.num_voxels());
    std::vector<double> centres;
    exact.for_each_voxel([&](const crmap::VoxelView& v) {
        const Vec3 c = exact.center_of(v.index);
        centres.insert(centres.end(), {c.x, c.y, c.z});
    });
    const std::size_t n = centres.size() / 3;
    std::vector<float> me(n), mt(n);
    std::vector<crmap::VoxelState> se(n), st(n);
    const PointSpan pts(centres.data(), n);
    exact.mean(pts, me.data());
    tiered.mean(pts, mt.data());
    exact.state(pts, se.data());
    tiered.state(pts, st.data());
    std::vector<double> diff(n);
    std::size_t states = 0;
    for (std::size_t k = 0; k < n; ++k) {
        diff[k] = std::fabs(double(me[k]) - double(mt[k]));
        states += se[k] != st[k];
    }
    std::sort(diff.begin(), diff.end());
    Agreement a;
    a.states_differ = double(states) / double(std::max<std::size_t>(n, 1));
    a.p999_abs_dmean = n ? diff[std::size_t(0.999 * double(n - 1))] : 0.0;
    a.compact_share = double(tiered.num_compact_voxels()) / double(std::max<std::size_t>(n, 1));
    std::printf("lean tier at tolerance %g against exact CRM: %zu voxels, %.1f %% compact, states differ %.4f %%, "
                "p99.9 |d mean| %.2g, max %.2g\n",
                o.compact_tolerance, n, 100.0 * a.compact_share, 100.0 * a.states_differ, a.p999_abs_dmean, diff.empty() ? 0.0 : diff.back());
    return a;
}

TEST(Tier, AgreesWithExactCrmOnRealKeyframes) {
    // The first 20 HKU keyframes at 0.2 m (crmap bench measures all of them at 0.1 m).
    const std::string dir = crmap_test::data_dir() + "/lidar3d_hku1";
    if (!crmap_test::exists(dir)) GTEST_SKIP() << "real data not found at " << dir;
    const auto seq = crmap::sensors::HkuSequence::open(dir);
    MapOptions o = tiered_options();
    o.voxel_size_m = 0.2;
    const Agreement a = compare_with_exact(
        [&](crmap::Integrator& integ) {
            crmap::sensors::LidarModel lidar;
            for (std::size_t i = 0; i < 20; ++i) {
                const auto cloud = seq.points_world(i);
                crmap::sensors::integrate_points(integ, PointSpan(cloud.xyz.data(), cloud.size()), seq[i].origin_world, lidar);
            }
        },
        o);
    EXPECT_LE(a.states_differ, 1e-3);
    EXPECT_LE(a.p999_abs_dmean, 0.01);
    // At 0.2 m about half the voxels of these keyframes lie within reach of a surface and receive real
    // evidence; the rest stay compact (0.1 m, all keyframes: about three quarters, crmap bench).
    EXPECT_GT(a.compact_share, 0.4);
}

TEST(Tier, AgreesWithExactCrmOnACarmenLog) {
    const std::string path = crmap_test::data_dir() + "/laser2d_carmen/intel-corrected.log.gz";
    if (!crmap_test::exists(path)) GTEST_SKIP() << "real data not found at " << path;
    const auto scans = crmap::sensors::read_carmen(path);
    MapOptions o = tiered_options();
    o.voxel_size_m = 0.1;
    const Agreement a = compare_with_exact(
        [&](crmap::Integrator& integ) {
            crmap::sensors::LidarModel laser;
            laser.max_range_m = 20.0;
            for (std::size_t i = 0; i < scans.size(); i += 4) {
                const auto pts = scans[i].points_world(81.0, laser.max_range_m);
                crmap::sensors::integrate_points(integ, PointSpan(pts.data(), pts.size() / 3), scans[i].origin_world(), laser);
            }
        },
        o);
    EXPECT_LE(a.states_differ, 1e-3);
    EXPECT_LE(a.p999_abs_dmean, 0.01);
    EXPECT_GT(a.compact_share, 0.1);
}

TEST(Tier, AgreesWithExactCrmOnTumDepthFrames) {
    const std::string dir = crmap_test::data_dir() + "/rgbd_tum_fr2_pioneer";
    if (!crmap_test::exists(dir)) GTEST_SKIP() << "real data not found at " << dir;
    const auto seq = crmap::sensors::TumSequence::open(dir);
    MapOptions o = tiered_options();
    o.voxel_size_m = 0.05;
    const Agreement a = compare_with_exact(
        [&](crmap::Integrator& integ) {
            crmap::sensors::StereoModel camera;
            crmap::sensors::DepthImageOptions every_fourth;
            every_fourth.stride = 4;
            for (std::size_t i = 0; i < std::min<std::size_t>(seq.frames.size(), 10); ++i) {
                const auto depth = seq.depth_m(i);
                crmap::sensors::integrate_depth_image(integ, {depth.pixels.data(), depth.width, depth.height, 0}, seq.intrinsics,
                                                      seq.frames[i].T_world_camera, camera, every_fourth);
            }
        },
        o);
    EXPECT_LE(a.states_differ, 1e-3);
    EXPECT_LE(a.p999_abs_dmean, 0.01);
    EXPECT_GT(a.compact_share, 0.1);
}

}  // namespace
