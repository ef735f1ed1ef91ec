// Pose uncertainty: pose-sample groups through the integrator against a brute-force
// marginal, the sample count and weights against their formulas, zero covariance against plain
// integration bit for bit, every backend against the others, and bad input.
#include <gtest/gtest.h>

#include <algorithm>
#include <array>
#include <cmath>
#include <random>
#include <vector>

#include "crmap/errors.h"
#include "crmap/integrator.h"
#include "crmap/map.h"
#include "crmap/sensors/camera.h"
#include "crmap/sensors/lidar.h"
#include "crmap/sensors/pose_uncertainty.h"
#include "crmap/sensors/scene.h"
#include "test_support.h"

namespace {

using crmap::Backend;
using crmap::Map;
using crmap::PointSpan;
using crmap::Pose;
using crmap::RayInput;
using crmap::Vec3;
using crmap::VoxelIndex;
using crmap::sensors::PoseCovariance;
using crmap::sensors::PoseSamplingOptions;

constexpr double kPi = 3.14159265358979323846;

// A return at range z_m with Gaussian σ and spurious rate ε over z_max (crm.md §3).
crm_ray range_model(double z_m, double sigma_m, double eps = 0.01, double z_max_m = 10.0) {
    crm_ray m{};
    m.kind = CRM_RAY_RANGE;
    m.z = z_m;
    m.inv_two_var = 1.0 / (2.0 * sigma_m * sigma_m);
    m.gauss_scale = (1.0 - eps) / (sigma_m * std::sqrt(2.0 * kPi));
    m.spurious = eps / z_max_m;
    return m;
}

struct AxisRay {
    std::vector<VoxelIndex> voxels;  // crossed, in order; voxel l at range l·s
    RayInput input;
};

// A ray from the centre of voxel (0, 0, 0) along +axis through `count` voxel centres: the voxels it
// crosses and their ranges r_l = l·s are known exactly (centres at k·s, crm.md §2).
AxisRay axis_ray(const Map& map, int axis, int count, const crm_ray& model) {
    AxisRay r;
    const double s = map.voxel_size_m();
    for (int l = 0; l < count; ++l) r.voxels.push_back(VoxelIndex{axis == 0 ? l : 0, axis == 1 ? l : 0, axis == 2 ? l : 0});
    r.input.origin_world = {0.0, 0.0, 0.0};
    r.input.direction_world = {axis == 0 ? 1.0 : 0.0, axis == 1 ? 1.0 : 0.0, axis == 2 ? 1.0 : 0.0};
    r.input.extent_m = (count - 1) * s;
    r.input.model = model;
    return r;
}

std::vector<float> belief_at(const Map& map, const VoxelIndex& v) {
    const Vec3 c = map.center_of(v);
    const double p[3] = {c.x, c.y, c.z};
    std::vector<float> out(std::size_t(map.levels()));
    map.belief(PointSpan(p, 1), out.data());
    return out;
}

double mean_of(const std::vector<float>& belief, const Map& map) {
    double m = 0.0, sum = 0.0;
    for (std::size_t j = 0; j < belief.size(); ++j) {
        m += double(belief[j]) * map.level_values()[j];
        sum += belief[j];
    }
    return m / sum;
}

// p(z | m_target = x, every other voxel at its mean) for a ray crossing `means` at ranges l·s, by
// enumerating the causes (crm.md §2). `target` < 0: no voxel of the ray is the target.
long double brute_likelihood(const crm_ray& m, const std::vector<double>& means, double s, int target, long double x) {
    long double reach = 1.0L, total = 0.0L;
    for (std::size_t l = 0; l < means.size(); ++l) {
        const long double occ = int(l) == target ? x : (long double)means[l];
        const long double d = (long double)m.z - (long double)(double(l) * s);
        const long double lik = (long double)m.gauss_scale * std::exp(-d * d * (long double)m.inv_two_var) + m.spurious;
        total += lik * occ * reach;
        reach *= 1.0L - occ;
    }
    return total + (long double)m.spurious * reach;
}

TEST(PoseSamples, GroupUpdateMatchesBruteForceMarginal) {
    // Two pose samples of one measurement, along +x and +y, sharing the origin voxel, over voxels with
    // random beliefs. Each voxel's new belief must be old · Σ_j ω_j p(z | m = level, pose j),
    // normalised. Tolerance: the factor is stored as float32 (2^-24 relative) and applied in float.
    constexpr double kMassRelTol = 2e-5;
    Map map;
    const double s = map.voxel_size_m();
    const AxisRay a = axis_ray(map, 0, 7, range_model(4.1 * s, 0.6 * s));
    const AxisRay b = axis_ray(map, 1, 5, range_model(2.3 * s, 0.6 * s));
    std::mt19937_64 rng(4);
    std::gamma_distribution<double> g(0.7, 1.0);
    for (const AxisRay* r : {&a, &b})
        for (const VoxelIndex& v : r->voxels) {
            std::vector<float> p(std::size_t(map.levels()));
            for (float& x : p) x = float(g(rng) + 1e-3);
            map.set_belief({v}, p.data());
        }
    auto means = [&](const AxisRay& r) {
        std::vector<double> m;
        for (const VoxelIndex& v : r.voxels) m.push_back(mean_of(belief_at(map, v), map));
        return m;
    };
    const std::vector<double> ma = means(a), mb = means(b);
    std::vector<std::vector<float>> before_a, before_b;
    for (const VoxelIndex& v : a.voxels) before_a.push_back(belief_at(map, v));
    for (const VoxelIndex& v : b.voxels) before_b.push_back(belief_at(map, v));

    const double wa = 0.3, wb = 0.7;
    std::vector<RayInput> group = {a.input, b.input};
    group[0].group = group[1].group = 9;
    group[0].weight = wa;
    group[1].weight = wb;
    crmap::Integrator integ(map);
    const auto stats = integ.integrate(group);
    EXPECT_EQ(stats.measurements, 1u);
    EXPECT_EQ(stats.voxel_updates, a.voxels.size() + b.voxels.size() - 1);  // the shared voxel once

    auto check = [&](const AxisRay& r, const std::vector<std::vector<float>>& before, bool is_a) {
        for (std::size_t l = 0; l < r.voxels.size(); ++l) {
            const int ta = is_a ? int(l) : (l == 0 ? 0 : -1), tb = is_a ? (l == 0 ? 0 : -1) : int(l);
            std::vector<double> want(before[l].size());
            double sum = 0.0;
            for (std::size_t j = 0; j < want.size(); ++j) {
                const long double x = map.level_values()[j];
                const long double f = wa * brute_likelihood(a.input.model, ma, s, ta, x) +
                                      wb * brute_likelihood(b.input.model, mb, s, tb, x);
                sum += want[j] = double(before[l][j]) * double(f);
            }
            const auto got = belief_at(map, r.voxels[l]);
            for (std::size_t j = 0; j < want.size(); ++j) {
                const double w = std::max(want[j] / sum, double(CRM_MASS_FLOOR));
                EXPECT_NEAR(got[j], w, kMassRelTol * w + 1e-9) << (is_a ? "x" : "y") << " voxel " << l << " level " << j;
            }
        }
    };
    check(a, before_a, true);
    check(b, before_b, false);
}

TEST(PoseSamples, SamplesThatDisagreeWithTheMapWeighLess) {
    // The map knows a wall at x = 4 s and free space along +y. Sample A returns from the wall; sample
    // B claims a return at y = 2 s, in known free space. Its evidence η_B is far below η_A, so the
    // marginal barely moves voxel (0, 2, 0), while B integrated alone (or tempered at ω = ½) does.
    Map base;
    const double s = base.voxel_size_m();
    const AxisRay a = axis_ray(base, 0, 7, range_model(4.0 * s, 0.5 * s));
    const AxisRay b = axis_ray(base, 1, 5, range_model(2.0 * s, 0.5 * s));
    std::vector<float> wall(std::size_t(base.levels()), 1e-6f), free_(std::size_t(base.levels()), 1e-6f);
    for (std::size_t j = 0; j < wall.size(); ++j) {
        const double m = base.level_values()[j];
        wall[j] += float(std::exp(-std::pow((m - 0.99) / 0.03, 2)));
        free_[j] += float(std::exp(-std::pow((m - 0.05) / 0.07, 2)));
    }
    for (int l = 0; l < 4; ++l) base.set_belief({VoxelIndex{l, 0, 0}}, free_.data());
    base.set_belief({VoxelIndex{4, 0, 0}}, wall.data());
    for (int l = 1; l < 5; ++l) base.set_belief({VoxelIndex{0, l, 0}}, free_.data());
    const double m0 = mean_of(belief_at(base, {0, 2, 0}), base);

    auto moved = [&](std::vector<RayInput> rays, crmap::SampleCombination how) {
        Map map = base;
        crmap::IntegratorOptions o;
        o.pose_samples = how;
        crmap::Integrator(map, o).integrate(rays);
        return mean_of(belief_at(map, {0, 2, 0}), map) - m0;
    };
    std::vector<RayInput> group = {a.input, b.input};
    for (RayInput& r : group) r.group = 1, r.weight = 0.5;
    const double marginal = moved(group, crmap::SampleCombination::Marginal);
    const double tempered = moved(group, crmap::SampleCombination::Tempered);
    const double alone = moved({b.input}, crmap::SampleCombination::Marginal);
    // crm.md §2: a factor a·m + b moves the mean by α σ² with α = a / (a m̂ + b). B alone has
    // α = A_B / η_B; the marginal ω_B A_B / E with E = ω_A η_A + ω_B η_B; the tempered factor
    // ω_B A_B / η_B. So the shifts stand exactly in the ratios ω_B η_B / E and ω_B (float32 factors
    // and beliefs: 1e-4 relative).
    auto means = [&](const AxisRay& r) {
        std::vector<double> m;
        for (const VoxelIndex& v : r.voxels) m.push_back(mean_of(belief_at(base, v), base));
        return m;
    };
    const double eta_a = double(brute_likelihood(a.input.model, means(a), s, -1, 0.0L));
    const double eta_b = double(brute_likelihood(b.input.model, means(b), s, -1, 0.0L));
    EXPECT_GT(alone, 0.01);
    EXPECT_NEAR(tempered / alone, 0.5, 1e-4);
    EXPECT_NEAR(marginal / alone, 0.5 * eta_b / (0.5 * eta_a + 0.5 * eta_b), 1e-4);
    EXPECT_LT(marginal / alone, 0.1);  // the sample that disagrees with the map counts for little
}

TEST(PoseSamples, CountAndWeightsFollowTheFormulas) {
    PoseSamplingOptions o;  // ε = 0.01 rad
    o.max_samples = 64;
    // M = ⌈4 σ² / ε²⌉, clamped to [1, max_samples].
    EXPECT_EQ(crmap::sensors::pose_sample_count(0.0, o), 1);
    EXPECT_EQ(crmap::sensors::pose_sample_count(std::pow(0.005, 2), o), 1);
    EXPECT_EQ(crmap::sensors::pose_sample_count(std::pow(0.0101, 2), o), 5);
    EXPECT_EQ(crmap::sensors::pose_sample_count(std::pow(0.015, 2), o), 9);
    EXPECT_EQ(crmap::sensors::pose_sample_count(std::pow(0.02, 2), o), 16);
    EXPECT_EQ(crmap::sensors::pose_sample_count(std::pow(1.0, 2), o), o.max_samples);
    o.max_samples = 1000;
    EXPECT_EQ(crmap::sensors::pose_sample_count(std::pow(0.1, 2), o), 400);

    // Planar samples: normal quantiles (j + ½)/M of θ, weights 1/M, about the world z axis.
    Pose T;
    T.t = {1.0, 2.0, 0.5};
    const double c = std::cos(0.4), sn = std::sin(0.4);
    T.R = {c, -sn, 0.0, sn, c, 0.0, 0.0, 0.0, 1.0};
    const double sigma = 0.03;
    const double cov3[9] = {0.01, 0.0, 0.0, 0.0, 0.01, 0.0, 0.0, 0.0, sigma * sigma};
    o.max_samples = 64;
    const auto planar = crmap::sensors::sample_rotations(T, PoseCovariance::planar_xy_theta(cov3), o);
    ASSERT_EQ(planar.size(), 36u);
    double wsum = 0.0, mean = 0.0, var = 0.0;
    for (std::size_t j = 0; j < planar.size(); ++j) {
        const auto& p = planar[j];
        wsum += p.weight;
        EXPECT_DOUBLE_EQ(p.weight, 1.0 / 36);
        EXPECT_EQ(p.T.t.x, T.t.x);
        EXPECT_NEAR(p.T.R[8], 1.0, 1e-15);  // a rotation about z
        const double dtheta = std::atan2(p.T.R[3], p.T.R[0]) - 0.4;
        // Φ⁻¹((j + ½)/M): for j = 0, M = 36 that is −2.2004 (standard normal table).
        if (j == 0) {
            EXPECT_NEAR(dtheta / sigma, -2.2004, 1e-3);
        }
        mean += p.weight * dtheta;
        var += p.weight * dtheta * dtheta;
    }
    EXPECT_NEAR(wsum, 1.0, 1e-12);
    EXPECT_NEAR(mean, 0.0, 1e-12);  // symmetric quantiles
    // The quantile lattice slightly under-spreads the normal (its variance tends to σ² as M grows).
    EXPECT_NEAR(std::sqrt(var) / sigma, 1.0, 0.05);

    // Full covariance: antithetic draws from N(0, Σ_r) in the sensor frame. With many samples the
    // rotation vectors' covariance approaches Σ_r (4096 draws: ~2 % standard error on a variance).
    double cov6[36] = {};
    cov6[0] = cov6[7] = cov6[14] = 0.01;
    cov6[21] = 4e-4, cov6[28] = 1e-4, cov6[35] = 9e-4;
    cov6[23] = cov6[33] = 3e-4;  // rx–rz correlation 0.5
    o.max_samples = 4096;
    o.max_mean_error_rad = 1e-4;
    const auto full = crmap::sensors::sample_rotations(T, PoseCovariance::full(cov6), o);
    ASSERT_EQ(full.size(), 4096u);
    double S[9] = {}, mu[3] = {};
    for (const auto& p : full) {
        // r = log(Rᵀ R_j) to first order: the skew part of the relative rotation.
        double D[9] = {};
        for (int i = 0; i < 3; ++i)
            for (int j = 0; j < 3; ++j)
                for (int k = 0; k < 3; ++k) D[3 * i + j] += T.R[std::size_t(3 * k + i)] * p.T.R[std::size_t(3 * k + j)];
        const double r[3] = {0.5 * (D[7] - D[5]), 0.5 * (D[2] - D[6]), 0.5 * (D[3] - D[1])};
        for (int i = 0; i < 3; ++i) {
            mu[i] += r[i] / 4096;
            for (int j = 0; j < 3; ++j) S[3 * i + j] += r[i] * r[j] / 4096;
        }
    }
    for (double m : mu) EXPECT_NEAR(m, 0.0, 1e-12);  // antithetic pairs
    EXPECT_NEAR(S[0] / 4e-4, 1.0, 0.08);
    EXPECT_NEAR(S[4] / 1e-4, 1.0, 0.08);
    EXPECT_NEAR(S[8] / 9e-4, 1.0, 0.08);
    EXPECT_NEAR(S[2] / 3e-4, 1.0, 0.12);
    EXPECT_NEAR(S[1], 0.0, 3e-5);
}

// The rotation vector of R_j relative to T: the skew part of Tᵀ R_j is (sin θ / θ) r exactly (Rodrigues),
// so it lies along r whatever θ.
std::array<double, 3> relative_rotation(const Pose& T, const Pose& Rj) {
    double D[9] = {};
    for (int i = 0; i < 3; ++i)
        for (int j = 0; j < 3; ++j)
            for (int k = 0; k < 3; ++k) D[3 * i + j] += T.R[std::size_t(3 * k + i)] * Rj.R[std::size_t(3 * k + j)];
    return {0.5 * (D[7] - D[5]), 0.5 * (D[2] - D[6]), 0.5 * (D[3] - D[1])};
}

TEST(PoseSamples, SemiDefiniteCovariancesSampleWithinTheirRange) {
    // A rank-2 rotation block: noise about a = (1, 0, 1)/√2 (variance 4e-4) and about y (1e-4), none
    // about n = (1, 0, −1)/√2. It has no Cholesky factor to speak of; the samples must have Σ_r as their
    // covariance and no component along n (the skew part is exactly along r, so to rounding).
    Pose T;
    T.R = {0.0, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0};
    double cov6[36] = {};
    cov6[0] = cov6[7] = cov6[14] = 0.01;
    cov6[21] = cov6[23] = cov6[33] = cov6[35] = 2e-4;
    cov6[28] = 1e-4;
    PoseSamplingOptions o;
    o.max_samples = 4096;
    o.max_mean_error_rad = 1e-4;
    const auto samples = crmap::sensors::sample_rotations(T, PoseCovariance::full(cov6), o);
    ASSERT_EQ(samples.size(), 4096u);
    double S[9] = {}, along_null = 0.0;
    for (const auto& p : samples) {
        const auto r = relative_rotation(T, p.T);
        along_null = std::max(along_null, std::fabs(r[0] - r[2]) / std::sqrt(2.0));
        for (int i = 0; i < 3; ++i)
            for (int j = 0; j < 3; ++j) S[3 * i + j] += r[std::size_t(i)] * r[std::size_t(j)] / 4096;
    }
    EXPECT_LT(along_null, 1e-9);
    // First order in θ ~ 0.02 (sin θ / θ − 1 ~ 1e-4) and 4096 draws (~2 % standard error on a variance).
    EXPECT_NEAR(S[0] / 2e-4, 1.0, 0.08);
    EXPECT_NEAR(S[2] / 2e-4, 1.0, 0.08);
    EXPECT_NEAR(S[4] / 1e-4, 1.0, 0.08);
    EXPECT_NEAR(S[1], 0.0, 3e-5);

    // A single free axis (yaw only, as a full covariance): rx and ry stay exactly at the estimate.
    double yaw_only[36] = {};
    yaw_only[35] = 9e-4;
    o.max_samples = 512;
    for (const auto& p : crmap::sensors::sample_rotations(T, PoseCovariance::full(yaw_only), o)) {
        const auto r = relative_rotation(T, p.T);
        EXPECT_LT(std::fabs(r[0]) + std::fabs(r[1]), 1e-15);
    }

    // Semi-definite up to rounding (v vᵀ computed in double) passes; a negative eigenvalue of 1e-6 of
    // the scale does not.
    const double v[6] = {0.1, -0.2, 0.05, 0.01, 0.03, -0.02};
    double rank1[36];
    for (int i = 0; i < 6; ++i)
        for (int j = 0; j < 6; ++j) rank1[6 * i + j] = v[i] * v[j];
    EXPECT_NO_THROW(PoseCovariance::full(rank1));
    double indefinite[36] = {};
    for (int i = 0; i < 6; ++i) indefinite[7 * i] = 0.01;
    indefinite[35] = -1e-8;
    EXPECT_THROW(PoseCovariance::full(indefinite), crmap::ConfigError);
}

TEST(PoseSamples, TranslationIsConvolvedIntoTheRangeNoise) {
    // Translation variance only (M = 1): each ray's Gaussian widens by dᵀ Σ_t d, its mass kept.
    Map map;
    const double s = map.voxel_size_m();
    crmap::sensors::LidarModel lidar;
    lidar.sigma_per_m = 0.0;
    const double pts[6] = {3.0, 0.0, 0.0, 0.0, 2.0, 0.0};
    const auto rays = crmap::sensors::lidar_rays(lidar, PointSpan(pts, 2), {0.0, 0.0, 0.0}, s, nullptr);
    const double cov3[9] = {0.04, 0.0, 0.0, 0.0, 0.01, 0.0, 0.0, 0.0, 0.0};
    const auto out = crmap::sensors::pose_sample_rays(rays, Pose{}, PoseCovariance::planar_xy_theta(cov3));
    ASSERT_EQ(out.size(), 2u);
    for (int n = 0; n < 2; ++n) {
        crmap::sensors::LidarModel wider = lidar;
        wider.sigma_m = std::sqrt(lidar.sigma_m * lidar.sigma_m + (n == 0 ? 0.04 : 0.01));
        const crm_ray want = wider.return_model(n == 0 ? 3.0 : 2.0, s);
        EXPECT_EQ(out[std::size_t(n)].group, 0u);
        EXPECT_NEAR(out[std::size_t(n)].model.inv_two_var / want.inv_two_var, 1.0, 1e-12);
        EXPECT_NEAR(out[std::size_t(n)].model.gauss_scale / want.gauss_scale, 1.0, 1e-12);
        EXPECT_NEAR(out[std::size_t(n)].extent_m, rays[std::size_t(n)].extent_m + 4.0 * (n == 0 ? 0.2 : 0.1), 1e-12);
    }
    // A disparity return widens in disparity by |∂d/∂r|² dᵀ Σ_t d, with ∂d/∂r = −(f b / cos θ) / r².
    RayInput disp = rays[0];
    disp.model.kind = CRM_RAY_DISPARITY;
    disp.model.focal_baseline = 30.0;
    disp.model.z = 10.0;  // r = 3 m
    disp.model.inv_two_var = 1.0 / (2.0 * 0.25);
    const auto d_out = crmap::sensors::pose_sample_rays({disp}, Pose{}, PoseCovariance::planar_xy_theta(cov3));
    const double slope = 30.0 / 9.0;
    EXPECT_NEAR(1.0 / (2.0 * d_out[0].model.inv_two_var), 0.25 + slope * slope * 0.04, 1e-12);
}

std::vector<double> room_scan_sensor(const Pose& T, std::uint64_t seed) {
    const auto scene = crmap::sensors::Scene::box_room_with_pillar();
    crmap::sensors::SimulatedLidar lidar;
    lidar.rays_azimuth = 120;
    lidar.rays_elevation = 8;
    auto world = lidar.scan(scene, T.t, seed);
    // Back into the sensor frame: p_s = Rᵀ (p_w − t).
    for (std::size_t n = 0; n < world.size(); n += 3) {
        const double d[3] = {world[n] - T.t.x, world[n + 1] - T.t.y, world[n + 2] - T.t.z};
        for (int i = 0; i < 3; ++i)
            world[n + std::size_t(i)] = T.R[std::size_t(i)] * d[0] + T.R[std::size_t(3 + i)] * d[1] + T.R[std::size_t(6 + i)] * d[2];
    }
    return world;
}

Pose yawed(double x, double y, double z, double yaw) {
    Pose T;
    T.t = {x, y, z};
    T.R = {std::cos(yaw), -std::sin(yaw), 0.0, std::sin(yaw), std::cos(yaw), 0.0, 0.0, 0.0, 1.0};
    return T;
}

TEST(PoseSamples, ZeroCovarianceIsPlainIntegrationBitForBit) {
    const Pose T = yawed(-1.0, 0.5, 1.0, 0.3);
    const auto pts = room_scan_sensor(T, 3);
    const PointSpan span(pts.data(), pts.size() / 3);
    crmap::sensors::LidarModel lidar;
    crmap::IntegratorOptions o;
    o.backend = Backend::Cpu;
    Map plain, zero;
    crmap::Integrator ip(plain, o), iz(zero, o);
    const auto sp = crmap::sensors::integrate_scan(ip, span, T, lidar);
    const auto sz = crmap::sensors::integrate_scan(iz, span, T, lidar, PoseCovariance{});
    EXPECT_EQ(sp.voxel_updates, sz.voxel_updates);
    EXPECT_TRUE(crmap_test::snapshot(plain) == crmap_test::snapshot(zero));

    // The same for a depth image.
    const auto scene = crmap::sensors::Scene::box_room_with_pillar();
    crmap::sensors::SimulatedDepthCamera cam;
    const Pose Tc = crmap::sensors::look_at({-1.5, 0.0, 1.2}, {1.0, 0.2, 0.0});
    const auto depth = cam.render(scene, Tc, 5);
    const crmap::sensors::DepthImageView view{depth.data(), cam.width, cam.height, 0};
    const crmap::sensors::PinholeIntrinsics K{cam.fx, cam.fy, cam.cx, cam.cy};
    crmap::sensors::StereoModel stereo;
    stereo.focal_px = cam.fx;
    stereo.baseline_m = cam.baseline_m;
    Map dp, dz;
    crmap::Integrator idp(dp, o), idz(dz, o);
    crmap::sensors::integrate_depth_image(idp, view, K, Tc, stereo);
    crmap::sensors::integrate_depth_image(idz, view, K, Tc, stereo, PoseCovariance{}, {});
    EXPECT_TRUE(crmap_test::snapshot(dp) == crmap_test::snapshot(dz));
}

crmap_test::MapSnapshot uncertain_run(Backend backend, std::size_t per_batch, crmap::SampleCombination how) {
    Map map;
    crmap::IntegratorOptions o;
    o.backend = backend;
    o.max_rays_per_batch = per_batch;
    o.pose_samples = how;
    crmap::Integrator integ(map, o);
    crmap::sensors::LidarModel lidar;
    const double cov3[9] = {0.0025, 0.0, 0.0, 0.0, 0.0025, 0.0, 0.0, 0.0, 0.02 * 0.02};
    const auto cov = PoseCovariance::planar_xy_theta(cov3);
    for (int k = 0; k < 3; ++k) {
        const Pose T = yawed(-1.5 + 0.7 * k, -0.5 + 0.3 * k, 1.0, 0.2 * k);
        const auto pts = room_scan_sensor(T, std::uint64_t(k));
        PoseSamplingOptions so;
        so.max_samples = 16;
        const auto st = crmap::sensors::integrate_scan(integ, PointSpan(pts.data(), pts.size() / 3), T, lidar, cov, so);
        EXPECT_EQ(st.rays, 16 * st.measurements);  // M = 4 · 0.02² / 0.01² = 16
    }
    return crmap_test::snapshot(map);
}

TEST(PoseSamples, EveryBackendAgrees) {
    using crmap::SampleCombination;
    for (SampleCombination how : {SampleCombination::Marginal, SampleCombination::Tempered}) {
        // One measurement per batch is the sequential backend; batches never split a group.
        EXPECT_TRUE(uncertain_run(Backend::Cpu, 1, how) == uncertain_run(Backend::Sequential, 0, how));
        const auto cpu = uncertain_run(Backend::Cpu, 0, how);
        EXPECT_TRUE(cpu == uncertain_run(Backend::Cpu, 0, how));  // deterministic under TBB
        try {
            EXPECT_TRUE(cpu == uncertain_run(Backend::OpenCL, 0, how));
        } catch (const crmap::BackendError&) {
            // No OpenCL device in this build or machine: covered where there is one.
        }
    }
    EXPECT_FALSE(uncertain_run(Backend::Cpu, 0, SampleCombination::Marginal) ==
                 uncertain_run(Backend::Cpu, 0, SampleCombination::Tempered));
}

TEST(PoseSamples, BadInputIsRejectedAndChangesNothing) {
    const double asym[9] = {0.01, 0.001, 0.0, 0.0, 0.01, 0.0, 0.0, 0.0, 0.001};
    const double neg[9] = {0.01, 0.0, 0.0, 0.0, -0.01, 0.0, 0.0, 0.0, 0.001};
    const double notpsd[9] = {0.01, 0.02, 0.0, 0.02, 0.01, 0.0, 0.0, 0.0, 0.001};
    const double nan[9] = {0.01, 0.0, 0.0, 0.0, std::nan(""), 0.0, 0.0, 0.0, 0.001};
    for (const double* c : {asym, neg, notpsd, nan}) EXPECT_THROW(PoseCovariance::planar_xy_theta(c), crmap::ConfigError);
    PoseCovariance planar_with_z;
    planar_with_z.planar = true;
    planar_with_z.cov[14] = 0.01;
    EXPECT_THROW(planar_with_z.validate(), crmap::ConfigError);
    PoseSamplingOptions bad;
    bad.max_mean_error_rad = 0.0;
    EXPECT_THROW(bad.validate(), crmap::ConfigError);
    bad = PoseSamplingOptions{};
    bad.max_samples = 0;
    EXPECT_THROW(bad.validate(), crmap::ConfigError);

    Map map;
    crmap::Integrator integ(map);
    const Pose T = yawed(0.0, 0.0, 1.0, 0.0);
    const auto pts = room_scan_sensor(T, 1);
    PoseCovariance broken;
    broken.cov[35] = -1.0;
    EXPECT_THROW(crmap::sensors::integrate_scan(integ, PointSpan(pts.data(), pts.size() / 3), T,
                                                crmap::sensors::LidarModel{}, broken),
                 crmap::ConfigError);
    // A pose-sample weight that is not > 0, or rays not at the pose's origin.
    std::vector<RayInput> rays = {axis_ray(map, 0, 3, range_model(0.2, 0.05)).input};
    rays.push_back(rays[0]);
    rays[0].group = rays[1].group = 1;
    rays[1].weight = std::nan("");
    EXPECT_THROW(integ.integrate(rays), crmap::ConfigError);
    const double ok[9] = {0.01, 0.0, 0.0, 0.0, 0.01, 0.0, 0.0, 0.0, 0.001};
    EXPECT_THROW(crmap::sensors::pose_sample_rays(rays, yawed(1.0, 0.0, 0.0, 0.0), PoseCovariance::planar_xy_theta(ok)),
                 crmap::ConfigError);
    EXPECT_EQ(map.num_voxels(), 0u);
}

}  // namespace
