// The evaluation suite: metrics against hand-computed values, the ramp log-odds model
// against its definition on a single ray, the furnished room's geometry against its own truth, and a
// scenario run's structure.
#include <gtest/gtest.h>

#include <cmath>
#include <vector>
#include <nlohmann/json.hpp>

#include "crmap/errors.h"
#include "crmap/eval/logodds.h"
#include "crmap/eval/metrics.h"
#include "crmap/eval/scenario.h"
#include "crmap/map.h"
#include "crmap/sensors/scene.h"

namespace {

using crmap::PointSpan;
using crmap::Vec3;
using crmap::VoxelIndex;
namespace ev = crmap::eval;

bool have_octomap() {
    try {
        ev::make_octomap(0.1);
        return true;
    } catch (const crmap::BackendError&) {
        return false;
    }
}

TEST(EvalMetrics, ErrorStatsMatchHandComputedValues) {
    // e = (0.5, 0.1, 0.2), σ = (0.2, 0.1, 0.3): MAE 0.8/3, Ic(1) = 0.3 + 0 + 0, Ic(2) = 0.1.
    const auto e = ev::error_stats({1.0, 0.0, 0.0}, {0.5, 0.1, 0.2}, {0.2, 0.1, 0.3});
    EXPECT_EQ(e.voxels, 3u);
    EXPECT_NEAR(e.mae, 0.8 / 3.0, 1e-15);
    EXPECT_NEAR(e.ic1, 0.3, 1e-15);
    EXPECT_NEAR(e.ic2, 0.1, 1e-15);
    EXPECT_NEAR(e.ic1_per_voxel, 0.1, 1e-15);
    // Pearson of |e| = (0.5, 0.1, 0.2) with σ = (0.2, 0.1, 0.3), by hand: 0.0233…/√(0.0867 · 0.02) = 0.2402.
    EXPECT_NEAR(e.pearson_abs_error_std, 0.240192, 1e-6);
    EXPECT_THROW(ev::error_stats({1.0}, {0.5, 0.5}, {0.1}), crmap::ConfigError);
    EXPECT_THROW(ev::error_stats({1.0}, {std::nan("")}, {0.1}), crmap::ConfigError);
}

TEST(EvalMetrics, ConfusionCountsStatesAgainstTruth) {
    using S = crmap::VoxelState;
    const auto c = ev::confusion({1, 1, 0, 0, 0}, {S::Occupied, S::Free, S::Free, S::Unknown, S::Occupied},
                                 {0.9, 0.2, 0.1, 0.5, 0.8}, {0.05, 0.05, 0.05, 0.2, 0.1});
    EXPECT_EQ(c.counts[1][2], 1u);
    EXPECT_EQ(c.counts[1][1], 1u);
    EXPECT_EQ(c.counts[0][1], 1u);
    EXPECT_EQ(c.counts[0][0], 1u);
    EXPECT_EQ(c.counts[0][2], 1u);
    EXPECT_DOUBLE_EQ(c.occupied_recall(), 0.5);
    EXPECT_DOUBLE_EQ(c.occupied_precision(), 0.5);
    EXPECT_DOUBLE_EQ(c.wrong_call_rate(), 0.5);  // 2 of the 4 calls
    EXPECT_DOUBLE_EQ(c.unknown_rate(), 0.2);
    EXPECT_NEAR(c.ic1_by_state[0], 0.3, 1e-15);  // the unknown voxel: |e| 0.5 − σ 0.2
    EXPECT_NEAR(c.ic1_by_state[2], 0.75, 1e-15);  // 0.05 (truth 1) + 0.7 (truth 0)
}

TEST(EvalMetrics, BernoulliScaleMakesThePriorReadHalf) {
    crmap::Map map;  // uniform prior, σ = 0.2945
    EXPECT_NEAR(ev::bernoulli_std_scale(map) * map.prior_std(), 0.5, 1e-7);
    const auto view = ev::view_of(map, "CRM", ev::bernoulli_std_scale(map));
    EXPECT_NEAR(view->at({3, 4, 5}).std, 0.5, 1e-6);  // never seen: the prior
    EXPECT_THROW(ev::view_of(map, "CRM", 0.0), crmap::ConfigError);
}

TEST(RampModel, FollowsItsDefinition) {
    ev::RampModel r;  // ±0.15, ramp and top 0.05 m
    EXPECT_DOUBLE_EQ(r.update(-1.0), -0.15);
    EXPECT_DOUBLE_EQ(r.update(-0.05), -0.15);
    EXPECT_NEAR(r.update(-0.025), 0.0, 1e-15);  // halfway up the ramp
    EXPECT_DOUBLE_EQ(r.update(0.0), 0.15);
    EXPECT_DOUBLE_EQ(r.update(0.05), 0.15);
    EXPECT_DOUBLE_EQ(r.update(0.051), 0.0);
    ev::RampModel bad;
    bad.miss_step = 0.1;
    EXPECT_THROW(bad.validate(), crmap::ConfigError);
}

TEST(RampModel, OneRayGivesMissesBeforeAndAHitAtTheReturn) {
    if (!have_octomap()) GTEST_SKIP() << "built without OctoMap";
    const double s = 0.1;
    auto ramp = ev::make_octomap_ramp(s);
    // A ray along +x from voxel (0, 0, 0)'s centre to a return at 1.02 m, in voxel 10 (centre 1.0).
    const double p[3] = {1.02, 0.0, 0.0};
    for (int n = 0; n < 3; ++n) ramp->insert_points(PointSpan(p, 1), {0.0, 0.0, 0.0}, 10.0);
    auto logodds = [&](int i) {
        const double m = ramp->at({i, 0, 0}).mean;
        return std::log(m / (1.0 - m));
    };
    for (int i = 1; i <= 8; ++i) EXPECT_NEAR(logodds(i), 3 * -0.15, 1e-5) << i;
    EXPECT_NEAR(logodds(10), 3 * 0.15, 1e-5);  // the return's own voxel
    EXPECT_FALSE(ramp->at({12, 0, 0}).known);  // beyond the top: never updated
    EXPECT_EQ(ramp->at({10, 0, 0}).state, crmap::VoxelState::Occupied);
}

TEST(FurnishedRoom, RaysStopWhereTheTruthTurnsSolid) {
    const auto scene = crmap::sensors::Scene::furnished_room();
    int hits = 0;
    for (const Vec3& o : crmap::sensors::Scene::evaluation_path()) {
        ASSERT_FALSE(scene.occupied(o));
        for (int k = 0; k < 400; ++k) {
            const double az = 0.0157 * k * 4.0, el = -0.6 + 1.2 * ((k * 37) % 400) / 400.0;
            const Vec3 d{std::cos(el) * std::cos(az), std::cos(el) * std::sin(az), std::sin(el)};
            const auto t = scene.raycast(o, d, 30.0);
            ASSERT_TRUE(t.has_value());  // a closed room
            // 1 µm either side of the hit: a ray may graze a corner, inside a solid for less than a mm.
            const Vec3 before{o.x + (*t - 1e-6) * d.x, o.y + (*t - 1e-6) * d.y, o.z + (*t - 1e-6) * d.z};
            const Vec3 after{o.x + (*t + 1e-6) * d.x, o.y + (*t + 1e-6) * d.y, o.z + (*t + 1e-6) * d.z};
            EXPECT_FALSE(scene.occupied(before));
            EXPECT_TRUE(scene.occupied(after)) << "from " << o.x << ", " << o.y << ", " << o.z << ", beam " << k;
            ++hits;
        }
    }
    EXPECT_EQ(hits, 3200);
    // The thin structures and the ball are solid where they should be.
    EXPECT_TRUE(scene.occupied({2.8, -2.2, 1.0}));
    EXPECT_TRUE(scene.occupied({-3.0, -1.5, 1.0}));
    EXPECT_TRUE(scene.occupied({-1.0, 2.0, 1.4}));
    EXPECT_FALSE(scene.occupied({-1.0, 2.0, 1.5}));
}

TEST(Scenario, ResultHasEveryMetricOverTime) {
    if (!have_octomap()) GTEST_SKIP() << "built without OctoMap";
    ev::ScenarioOptions o;
    o.name = "lidar";
    o.rounds = 1;
    o.voxel_size_m = 0.2;  // keeps the test fast; the README's figures use 0.1 m
    const auto r = ev::to_json(ev::run_scenario(o));
    EXPECT_EQ(r["scans"], 8);
    for (const char* k : {"mae_crm", "mae_logodds", "mae_logodds_ramp", "pearson_crm", "pearson_logodds", "ic1_crm",
                          "ic1_logodds", "ic1_logodds_ramp", "ic2_crm", "ic1_crm_scaled_std"}) {
        ASSERT_TRUE(r.contains(k)) << k;
        EXPECT_TRUE(std::isfinite(double(r[k]))) << k;
    }
    EXPECT_GE(double(r["mae_crm"]), 0.0);
    EXPECT_LE(double(r["mae_crm"]), 1.0);
    const std::size_t compared = r["voxels_compared"];
    EXPECT_GT(compared, 1000u);
    EXPECT_EQ(r["series"]["scans"].size(), 8u);
    EXPECT_EQ(r["series"]["crm"]["mae"].size(), 8u);
    for (const char* k : {"crm", "logodds", "logodds_ramp"}) {
        std::size_t total = 0;
        for (std::size_t c : r["histogram"][k]) total += c;
        EXPECT_EQ(total, compared) << k;
        const auto& conf = r["confusion"][k];
        std::size_t n = 0;
        for (std::size_t c : conf["counts_truth_free"]) n += c;
        for (std::size_t c : conf["counts_truth_occupied"]) n += c;
        EXPECT_EQ(n, compared) << k;
    }
    const auto& sl = r["slice"];
    EXPECT_EQ(sl["crm"]["abs_error"].size(), std::size_t(sl["width"]) * std::size_t(sl["height"]));
    // Log-odds maps never report unknown voxels.
    EXPECT_DOUBLE_EQ(double(r["confusion"]["logodds"]["unknown_rate"]), 0.0);

    o.name = "nonsense";
    EXPECT_THROW(ev::run_scenario(o), crmap::ConfigError);
    o.name = "lidar";
    o.rounds = 0;
    EXPECT_THROW(ev::run_scenario(o), crmap::ConfigError);
}

}  // namespace

// The blocked share of a voxel is the share of the reference rays reaching it that end in it: two rays
// along x from the origin, one ending in the voxel at 1 m and one passing it to end at 2 m, give 1/2 at
// 1 m, 1 at 2 m and 0 before; a voxel no ray reaches has no entry.
// A view whose states are a function of the voxel index: along +x, voxels 0–4 FREE, 5–6 as given, the
// return's voxel 10 as given, everything else FREE.
// With `reached` false, voxels 5, 6 and 10 are ones the map never updated (UNKNOWN whatever is given).
class LineView : public ev::OccupancyView {
public:
    LineView(crmap::VoxelState middle, crmap::VoxelState at_return, bool reached = true)
        : middle_(middle), return_(at_return), reached_(reached) {}
    std::string name() const override { return "line"; }
    double voxel_size_m() const override { return 0.1; }
    ev::VoxelReport at(const crmap::VoxelIndex& v) const override {
        ev::VoxelReport r;
        const bool special = v.i == 10 || v.i == 5 || v.i == 6;
        r.known = reached_ || !special;
        r.state = !r.known ? crmap::VoxelState::Unknown
                  : v.i == 10 ? return_
                  : special ? middle_
                            : crmap::VoxelState::Free;
        return r;
    }
    void for_each_known(const std::function<void(const crmap::VoxelIndex&)>&) const override {}

private:
    crmap::VoxelState middle_, return_;
    bool reached_;
};

TEST(EvalMetrics, RayFailuresSayWhereEachRayFails) {
    using crmap::VoxelState;
    // Two rays along +x ending in voxel 10, and one ending in voxel 3, which is FREE (so that ray always
    // fails at its return, with only FREE voxels before it).
    const double pts[] = {1.0, 0.0, 0.0, 1.02, 0.0, 0.0, 0.3, 0.0, 0.0};
    const PointSpan span(pts, 3);
    const Vec3 o{0, 0, 0};
    struct Case {
        VoxelState middle, at_return;
        ev::RayFailures want;
    };
    const double third = 1.0 / 3.0, two = 2.0 / 3.0;
    const Case cases[] = {
        {VoxelState::Free, VoxelState::Occupied, {third, 0, 0, 0, third}},
        {VoxelState::Unknown, VoxelState::Occupied, {third, 0, two, 0, 1.0}},
        {VoxelState::Occupied, VoxelState::Unknown, {third, two, 0, two, 1.0}},
        {VoxelState::Free, VoxelState::Free, {1.0, 0, 0, 0, 1.0}},
    };
    for (const Case& c : cases) {
        const LineView view(c.middle, c.at_return);
        const ev::RayFailures f = ev::ray_failures(view, span, o, 10.0);
        EXPECT_DOUBLE_EQ(f.return_free, c.want.return_free);
        EXPECT_DOUBLE_EQ(f.return_unknown, c.want.return_unknown);
        EXPECT_DOUBLE_EQ(f.before_unknown, c.want.before_unknown);
        EXPECT_DOUBLE_EQ(f.before_occupied, c.want.before_occupied);
        EXPECT_DOUBLE_EQ(f.any, c.want.any);
        EXPECT_DOUBLE_EQ(f.any, 1.0 - ev::ray_consistency(view, span, o, 10.0));
        EXPECT_DOUBLE_EQ(f.return_unreached, 0.0);
        EXPECT_DOUBLE_EQ(f.before_unreached, 0.0);
        EXPECT_TRUE(std::isnan(f.return_free_mapped_share));  // no mapped rays given
        EXPECT_EQ(f.return_free_mapped_rays, 0u);
    }
    // Voxels the map never updated: the two long rays cross 5 and 6 and end in 10, all unreached.
    const ev::RayFailures f = ev::ray_failures(LineView(VoxelState::Free, VoxelState::Occupied, false), span, o, 10.0);
    EXPECT_DOUBLE_EQ(f.return_unreached, two);
    EXPECT_DOUBLE_EQ(f.before_unreached, two);
    EXPECT_DOUBLE_EQ(f.return_unknown, two);
    EXPECT_DOUBLE_EQ(f.before_unknown, two);
    EXPECT_DOUBLE_EQ(f.return_free, third);
    // Ranges and origins whose voxel indices would overflow an int, and ranges that are no range.
    const LineView view(VoxelState::Free, VoxelState::Occupied);
    for (const double bad : {std::nan(""), -1.0, 0.0, 1e31})
        EXPECT_THROW(ev::ray_consistency(view, span, o, bad), crmap::ConfigError) << bad;
    EXPECT_THROW(ev::ray_consistency(view, span, Vec3{1e30, 0, 0}, 10.0), crmap::ConfigError);
}

// At FREE returns, the mapped rays' share that ended there, averaged over the held-out rays: mapped rays
// from two origins, counted by hand.
TEST(EvalMetrics, RayFailuresReportTheMappedShareAtFreeReturns) {
    using crmap::VoxelState;
    const double s = 0.1;
    ev::RayCounts mapped(s);
    // From the origin: one ray ends in voxel 10, one passes it to end in voxel 20. From x = 0.5 m: one
    // ray ends in voxel 10. Voxel 10: 2 of 3 reaching rays ended there; voxel 3: 0 of 2.
    const double from_origin[] = {1.0, 0.0, 0.0, 2.0, 0.0, 0.0};
    const double from_half[] = {1.0, 0.0, 0.0};
    mapped.add(PointSpan(from_origin, 2), Vec3{0, 0, 0}, 10.0);
    mapped.add(PointSpan(from_half, 1), Vec3{0.5, 0, 0}, 10.0);
    EXPECT_DOUBLE_EQ(mapped.share({10, 0, 0}), 2.0 / 3.0);
    EXPECT_DOUBLE_EQ(mapped.share({3, 0, 0}), 0.0);
    EXPECT_DOUBLE_EQ(mapped.share({20, 0, 0}), 1.0);
    EXPECT_TRUE(std::isnan(mapped.share({0, 1, 0})));
    EXPECT_EQ(mapped.shares().size(), 21u);  // voxels 0–20 along +x
    // Held-out: two rays ending in voxel 10 and one in voxel 3, every return FREE.
    const double held[] = {1.0, 0.0, 0.0, 1.02, 0.0, 0.0, 0.3, 0.0, 0.0};
    const ev::RayFailures f = ev::ray_failures(LineView(VoxelState::Free, VoxelState::Free), PointSpan(held, 3), Vec3{0, 0, 0},
                                               10.0, &mapped);
    EXPECT_EQ(f.return_free_mapped_rays, 3u);
    EXPECT_DOUBLE_EQ(f.return_free_mapped_share, (2.0 / 3.0 + 2.0 / 3.0 + 0.0) / 3.0);
    // Only FREE returns count: with voxel 10 OCCUPIED, the one FREE return (voxel 3) has share 0.
    const ev::RayFailures g = ev::ray_failures(LineView(VoxelState::Free, VoxelState::Occupied), PointSpan(held, 3),
                                               Vec3{0, 0, 0}, 10.0, &mapped);
    EXPECT_EQ(g.return_free_mapped_rays, 1u);
    EXPECT_DOUBLE_EQ(g.return_free_mapped_share, 0.0);
    const ev::RayCounts coarser(0.2);
    EXPECT_THROW(ev::ray_failures(LineView(VoxelState::Free, VoxelState::Free), PointSpan(held, 3), Vec3{0, 0, 0}, 10.0, &coarser),
                 crmap::ConfigError);
    EXPECT_THROW(ev::RayCounts(0.0), crmap::ConfigError);
}

// The log-odds maps' rule decides at P(m > 0.5) whatever the map's own default level: a voxel whose
// belief lies wholly between 0.3 and 0.5 is OCCUPIED by the library's default rule and FREE by this one.
TEST(EvalMetrics, LogOddsLikeThresholdsDecideAtHalf) {
    crmap::Map map;
    const int n = map.levels();
    std::vector<float> belief(std::size_t(n), 0.0f);
    const auto& level = map.level_values();
    int inside = 0;
    for (int j = 0; j < n; ++j) inside += level[std::size_t(j)] > 0.35f && level[std::size_t(j)] < 0.45f;
    for (int j = 0; j < n; ++j)
        if (level[std::size_t(j)] > 0.35f && level[std::size_t(j)] < 0.45f) belief[std::size_t(j)] = 1.0f / float(inside);
    const float sd = 0.01f;  // narrow: no wait for evidence
    EXPECT_EQ(ev::logodds_like_thresholds().occupied_level, 0.5);
    EXPECT_EQ(map.classify(belief.data(), sd, ev::logodds_like_thresholds()), crmap::VoxelState::Free);
    EXPECT_EQ(map.classify(belief.data(), sd, map.options().state), crmap::VoxelState::Occupied);
}

TEST(EvalMetrics, BlockedShareCountsTheRaysThatEndInAVoxel) {
    const double s = 0.1;
    const double pts[] = {1.0, 0.0, 0.0, 2.0, 0.0, 0.0};
    const auto share = ev::blocked_share(PointSpan(pts, 2), Vec3{0, 0, 0}, 10.0, s);
    EXPECT_DOUBLE_EQ(share.at({10, 0, 0}), 0.5);
    EXPECT_DOUBLE_EQ(share.at({20, 0, 0}), 1.0);
    EXPECT_DOUBLE_EQ(share.at({5, 0, 0}), 0.0);
    EXPECT_DOUBLE_EQ(share.at({15, 0, 0}), 0.0);
    EXPECT_EQ(share.count({0, 1, 0}), 0u);
    EXPECT_EQ(share.count({21, 0, 0}), 0u);  // nothing beyond the returns
    EXPECT_THROW(ev::blocked_share(PointSpan(pts, 2), Vec3{0, 0, 0}, 10.0, 0.0), crmap::ConfigError);
}
