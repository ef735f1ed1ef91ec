// The shared math header against independent truth: std::exp, a brute-force mean-field likelihood, and
// the exact properties of crm.md §2.
#include <gtest/gtest.h>

#include <cmath>
#include <cstdint>
#include <random>
#include <vector>

#include "crmap/kernels/crm_math.h"
#include "crmap/map.h"
#include "crmap/sensors/lidar.h"

namespace {

// exp via range reduction and a degree-13 polynomial: within 2 ulp of glibc's correctly rounded-ish
// exp (both are within ~1 ulp of the true value).
constexpr double kExpRelTol = 4.5e-16;
// Factors are stored as float32 (a, b): each carries a relative rounding error of 2^-24; the value of
// f at a level combines them, so compare normalised shapes to 4 float ulps.
constexpr double kFactorShapeTol = 5e-7;

TEST(CrmExp, MatchesStdExpOverItsRange) {
    std::mt19937_64 rng(1);
    std::uniform_real_distribution<double> u(-708.0, 0.0);
    for (int n = 0; n < 200000; ++n) {
        const double x = n < 1000 ? -n * 1e-3 : u(rng);
        const double want = std::exp(x);
        EXPECT_NEAR(crm_exp_nonpositive(x) / want, 1.0, kExpRelTol) << "x = " << x;
    }
    EXPECT_EQ(crm_exp_nonpositive(0.0), 1.0);
    EXPECT_EQ(crm_exp_nonpositive(-709.0), 0.0);
}

struct RandomRay {
    std::vector<float> mean;  // by slot = step index
    std::vector<crm_step> steps;
    double z = 0, sigma = 0, eps = 0, z_max = 0;
    double focal_baseline = 0;  // > 0: a disparity measurement z = fb / depth (crm.md §3)
};

RandomRay random_ray(std::mt19937_64& rng, int count) {
    RandomRay r;
    std::uniform_real_distribution<double> u(0.0, 1.0);
    r.sigma = 0.02 + 0.3 * u(rng);
    r.eps = 0.005 + 0.1 * u(rng);
    r.z_max = 30.0;
    double dist = 0.05 * u(rng);
    for (int l = 0; l < count; ++l) {
        // Means spread over (0, 1), with some confident free and occupied voxels among them.
        const double kind = u(rng);
        const double m = kind < 0.3 ? 1e-3 + 0.05 * u(rng) : kind < 0.5 ? 0.9 + 0.099 * u(rng) : 0.05 + 0.9 * u(rng);
        r.mean.push_back(float(m));
        r.steps.push_back(crm_step{l, float(dist)});
        dist += 0.02 + 0.15 * u(rng);
    }
    r.z = r.steps[std::size_t(u(rng) * count)].r_m + r.sigma * (u(rng) - 0.5);
    return r;
}

// p(z | m_i = x, every other voxel at its mean) by enumerating the causes of crm.md §2 directly in
// long double: voxel l stops the ray with probability m_l after all before it let it through.
long double brute_likelihood(const RandomRay& r, std::size_t i, long double x) {
    const long double pi_ = 3.14159265358979323846264338327950288L;
    long double reach = 1.0L, total = 0.0L;
    for (std::size_t l = 0; l < r.steps.size(); ++l) {
        const long double m = l == i ? x : (long double)r.mean[l];
        const long double r_l = (long double)r.steps[l].r_m;
        // Stereo: the expected disparity of a voxel at r_l is fb / r_l (none, for r_l ≤ 0).
        const long double d = r.focal_baseline > 0 ? (r_l > 0 ? (long double)r.z - r.focal_baseline / r_l : 1e30L)
                                                   : (long double)r.z - r_l;
        const long double gauss = std::exp(-d * d / (2.0L * r.sigma * r.sigma)) / (r.sigma * std::sqrt(2.0L * pi_));
        const long double lik = (1.0L - r.eps) * gauss + r.eps / r.z_max;
        total += lik * m * reach;
        reach *= 1.0L - m;
    }
    return total + (long double)(r.eps / r.z_max) * reach;
}

crm_ray kernel_ray(const RandomRay& r) {
    crm_ray k{};
    k.kind = r.focal_baseline > 0 ? CRM_RAY_DISPARITY : CRM_RAY_RANGE;
    k.focal_baseline = r.focal_baseline;
    k.z = r.z;
    k.inv_two_var = 1.0 / (2.0 * r.sigma * r.sigma);
    k.gauss_scale = (1.0 - r.eps) / (r.sigma * std::sqrt(2.0 * M_PI));
    k.spurious = r.eps / r.z_max;
    k.step_begin = 0;
    k.step_count = crm_u32(r.steps.size());
    return k;
}

// crm_recip's host branch divides in float, its OpenCL branch in double and rounds; the two must give the
// same bits (double rounding of a quotient is innocuous from 53 to 24 bits). Checked exactly over random
// positive float bit patterns across the whole range (subnormals, and those whose reciprocal overflows,
// included) and over the values a sum of masses takes.
TEST(CrmRecip, TheFloatQuotientIsTheDoubleQuotientRounded) {
    std::mt19937 rng(7);
    std::uniform_int_distribution<std::uint32_t> bits(1u, 0x7f7fffffu);  // +min subnormal .. +max finite
    auto check = [](float s) {
        const float want = float(1.0 / double(s));
        const float got = crm_recip(s);
        ASSERT_EQ(crm_float_bits(got), crm_float_bits(want)) << "s = " << s;
    };
    for (int i = 0; i < 2000000; ++i) check(crm_bits_float(bits(rng)));
    std::uniform_real_distribution<float> sums(0.5f, 2.0f);
    for (int i = 0; i < 1000000; ++i) check(sums(rng));
}

TEST(RayFactors, MatchBruteForceMeanFieldLikelihood) {
    std::mt19937_64 rng(7);
    int checked = 0;
    for (int trial = 0; trial < 600; ++trial) {
        RandomRay r = random_ray(rng, 1 + int(rng() % 60));
        if (trial % 2) {
            // The same ray measured as a disparity by a camera with f·b = 50 px·m at 20° off axis.
            r.focal_baseline = 50.0 / std::cos(0.35);
            r.z = r.focal_baseline / std::max(0.05, r.z);
            r.sigma = 0.2 + 2.0 * std::uniform_real_distribution<double>(0.0, 1.0)(rng);
            r.z_max = 300.0;  // d_max
        }
        std::vector<double> scratch(2 * r.steps.size());
        std::vector<crm_factor> f(r.steps.size());
        ASSERT_EQ(crm_ray_factors(kernel_ray(r), r.steps.data(), r.mean.data(), scratch.data(), f.data()), 1);
        for (std::size_t i = 0; i < r.steps.size(); ++i) {
            // The factor is the likelihood as a function of m_i, up to scale: compare shapes.
            const long double b0 = brute_likelihood(r, i, 0.0L), b1 = brute_likelihood(r, i, 1.0L);
            const double f0 = f[i].b, f1 = double(f[i].a) + double(f[i].b);
            ASSERT_GT(f0 + f1, 0.0);
            EXPECT_NEAR(f0 / (f0 + f1), double(b0 / (b0 + b1)), kFactorShapeTol) << "trial " << trial << " voxel " << i;
            // Scaling: max(f(0), f(1)) = 1.
            EXPECT_NEAR(std::fmax(f0, f1), 1.0, 1e-7);
            ++checked;
        }
    }
    EXPECT_GT(checked, 5000);
}

// Pose marginalisation: M sample rays over a shared set of voxels (each sample crosses its
// own ordered subset, at its own ranges), weights ω_j. The marginal factor of voxel v must have the
// shape of Σ_j ω_j p(z | m_v = x, pose j), brute-forced cause by cause; a voxel off sample j's ray
// sees that sample's constant evidence η_j.
TEST(PoseMarginal, MatchesBruteForceMixtureOfSampleLikelihoods) {
    std::mt19937_64 rng(21);
    std::uniform_real_distribution<double> u(0.0, 1.0);
    int checked = 0;
    for (int trial = 0; trial < 300; ++trial) {
        const int voxels = 2 + int(rng() % 40), M = 1 + int(rng() % 8);
        RandomRay shared = random_ray(rng, voxels);  // global means by slot
        std::vector<RandomRay> sample(static_cast<std::size_t>(M));
        std::vector<crm_step> steps;
        std::vector<crm_ray> rays;
        std::vector<double> weight;
        double wsum = 0.0;
        for (int j = 0; j < M; ++j) {
            RandomRay& r = sample[std::size_t(j)];
            r.sigma = shared.sigma;
            r.eps = shared.eps;
            r.z_max = shared.z_max;
            double dist = 0.05 * u(rng);
            crm_ray k{};
            k.step_begin = crm_u32(steps.size());
            for (int v = 0; v < voxels; ++v)
                if (u(rng) < 0.6) {
                    r.mean.push_back(shared.mean[std::size_t(v)]);
                    r.steps.push_back(crm_step{v, float(dist)});
                    steps.push_back(crm_step{v, float(dist)});
                    dist += 0.02 + 0.15 * u(rng);
                }
            if (r.steps.empty()) {
                r.mean.push_back(shared.mean[0]);
                r.steps.push_back(crm_step{0, float(dist)});
                steps.push_back(crm_step{0, float(dist)});
            }
            r.z = shared.z + 0.3 * (u(rng) - 0.5);
            const crm_u32 begin = k.step_begin;
            k = kernel_ray(r);
            k.step_begin = begin;
            if (u(rng) < 0.15) k.kind = CRM_RAY_NO_RETURN;
            rays.push_back(k);
            weight.push_back(0.1 + u(rng));
            wsum += weight.back();
        }
        for (double& w : weight) w /= wsum;
        // The kernel side: slopes and evidence per sample, slopes summed per voxel.
        std::vector<double> scratch(2 * steps.size()), slope(steps.size()), summed(std::size_t(voxels), 0.0);
        std::vector<bool> touched(std::size_t(voxels), false);
        double evidence = 0.0;
        for (int j = 0; j < M; ++j) {
            const crm_ray& k = rays[std::size_t(j)];
            evidence += weight[std::size_t(j)] * crm_ray_slopes(k, steps.data(), shared.mean.data(), scratch.data(), slope.data());
            for (crm_u32 l = k.step_begin; l < k.step_begin + k.step_count; ++l) {
                summed[std::size_t(steps[l].slot)] += weight[std::size_t(j)] * slope[l];
                touched[std::size_t(steps[l].slot)] = true;
            }
        }
        // The brute-force side, in long double.
        auto brute = [&](int v, long double x) {
            long double total = 0.0L;
            for (int j = 0; j < M; ++j) {
                RandomRay r = sample[std::size_t(j)];
                std::size_t on = SIZE_MAX;
                for (std::size_t l = 0; l < r.steps.size(); ++l)
                    if (r.steps[l].slot == v) on = l;
                if (rays[std::size_t(j)].kind == CRM_RAY_NO_RETURN) {
                    long double reach = 1.0L;  // p(no return) = P(the ray passes every voxel)
                    for (std::size_t l = 0; l < r.steps.size(); ++l) reach *= 1.0L - (l == on ? x : (long double)r.mean[l]);
                    total += weight[std::size_t(j)] * reach;
                } else {
                    total += weight[std::size_t(j)] * brute_likelihood(r, on, x);
                }
            }
            return total;
        };
        for (int v = 0; v < voxels; ++v) {
            if (!touched[std::size_t(v)]) continue;
            const crm_factor f = crm_marginal_factor(summed[std::size_t(v)], evidence, double(shared.mean[std::size_t(v)]));
            const long double b0 = brute(v, 0.0L), b1 = brute(v, 1.0L);
            const double f0 = f.b, f1 = double(f.a) + double(f.b);
            ASSERT_GT(f0 + f1, 0.0);
            EXPECT_NEAR(f0 / (f0 + f1), double(b0 / (b0 + b1)), kFactorShapeTol) << "trial " << trial << " voxel " << v;
            EXPECT_NEAR(std::fmax(f0, f1), 1.0, 1e-7);
            ++checked;
        }
    }
    EXPECT_GT(checked, 2000);
}

// One sample of weight 1 is plain integration: the marginal (and the tempered factor, exact at
// ω = 1 because the likelihood is linear) has the shape of crm_ray_factors' factor.
TEST(PoseMarginal, OneSampleIsThePlainFactor) {
    std::mt19937_64 rng(23);
    for (int trial = 0; trial < 200; ++trial) {
        RandomRay r = random_ray(rng, 1 + int(rng() % 50));
        crm_ray k = kernel_ray(r);
        if (trial % 5 == 0) k.kind = CRM_RAY_NO_RETURN;
        const std::size_t n = r.steps.size();
        std::vector<double> scratch(2 * n), slope(n);
        std::vector<crm_factor> plain(n);
        ASSERT_EQ(crm_ray_factors(k, r.steps.data(), r.mean.data(), scratch.data(), plain.data()), 1);
        const double eta = crm_ray_slopes(k, r.steps.data(), r.mean.data(), scratch.data(), slope.data());
        for (std::size_t i = 0; i < n; ++i) {
            const double m = r.mean[i];
            for (const crm_factor f : {crm_marginal_factor(slope[i], eta, m), crm_tempered_factor(slope[i], eta, 1.0, m)}) {
                EXPECT_NEAR(f.a, plain[i].a, 4e-7) << "trial " << trial << " voxel " << i;
                EXPECT_NEAR(f.b, plain[i].b, 4e-7) << "trial " << trial << " voxel " << i;
            }
        }
    }
}

TEST(RayFactors, NoReturnIsOneMinusM) {
    std::mt19937_64 rng(3);
    RandomRay r = random_ray(rng, 40);
    crm_ray k = kernel_ray(r);
    k.kind = CRM_RAY_NO_RETURN;
    std::vector<double> scratch(2 * r.steps.size());
    std::vector<crm_factor> f(r.steps.size());
    ASSERT_EQ(crm_ray_factors(k, r.steps.data(), r.mean.data(), scratch.data(), f.data()), 1);
    for (const crm_factor& x : f) {
        EXPECT_EQ(x.a, -1.0f);
        EXPECT_EQ(x.b, 1.0f);
    }
}

TEST(RayFactors, VanishingEvidenceIsReportedAndMarkedSkipped) {
    RandomRay r;
    r.mean = {0.5f};
    r.steps = {crm_step{0, 1.0f}};
    crm_ray k{};
    k.kind = CRM_RAY_RANGE;
    k.z = 1.0;
    k.inv_two_var = 1.0;
    k.gauss_scale = 0.0;
    k.spurious = 0.0;  // η = 0: no cause explains the measurement
    k.step_count = 1;
    std::vector<double> scratch(2);
    crm_factor f{7.0f, 7.0f};
    EXPECT_EQ(crm_ray_factors(k, r.steps.data(), r.mean.data(), scratch.data(), &f), 0);
    EXPECT_EQ(f.b, CRM_SKIP_B);
    // K2 skips the marker and counts it, leaving the belief as it was.
    const std::vector<float> level = {0.0f, 0.5f, 1.0f};
    float p[3] = {0.25f, 0.5f, 0.25f}, mean, var;
    const crm_u32 order = 0;
    EXPECT_EQ(crm_update_voxel(p, level.data(), 3, &f, &order, 1, &mean, &var), 1);
    EXPECT_EQ(p[0], 0.25f);
    EXPECT_EQ(p[1], 0.5f);
    EXPECT_EQ(mean, 0.5f);
}

std::vector<float> levels_of(int n) {
    std::vector<float> l(static_cast<std::size_t>(n));
    for (int j = 0; j < n; ++j) l[std::size_t(j)] = crm_level(j, n);
    return l;
}

std::vector<float> random_belief(std::mt19937_64& rng, int n) {
    std::gamma_distribution<double> g(0.5, 1.0);
    std::vector<double> raw(static_cast<std::size_t>(n));
    double sum = 0;
    for (double& v : raw) sum += (v = g(rng) + 1e-6);
    std::vector<float> p;
    for (double v : raw) p.push_back(float(v / sum));
    return p;
}

TEST(ApplyFactor, NewMeanIsMeanPlusAlphaVariance) {
    // crm.md §2: with α m̂ + β = 1 the updated mean is m̂ + α σ² exactly; float32 beliefs carry
    // ~N·2^-24 of rounding, so 2e-6 absolute.
    constexpr double kMeanTol = 2e-6;
    std::mt19937_64 rng(11);
    std::uniform_real_distribution<double> u(-1.0, 1.0);
    for (int n : {2, 7, 50, 101, 256}) {
        const auto level = levels_of(n);
        for (int trial = 0; trial < 200; ++trial) {
            auto p = random_belief(rng, n);
            float m, var;
            crm_belief_stats(p.data(), level.data(), n, &m, &var);
            // A random valid factor: f(0) = b ≥ 0, f(1) = a + b ≥ 0.
            const double f0 = std::fabs(u(rng)), f1 = std::fabs(u(rng));
            const double scale = std::fmax(f0, f1);
            const crm_factor f{float((f1 - f0) / scale), float(f0 / scale)};
            const double norm = double(f.a) * m + double(f.b);
            const double alpha = double(f.a) / norm;
            ASSERT_EQ(crm_apply_factor(p.data(), level.data(), n, f), 1);
            float m2, var2;
            crm_belief_stats(p.data(), level.data(), n, &m2, &var2);
            EXPECT_NEAR(m2, m + alpha * var, kMeanTol) << "n = " << n;
        }
    }
}

TEST(ApplyFactor, StaysNormalisedAndPositiveUnderManyUpdates) {
    std::mt19937_64 rng(5);
    std::uniform_real_distribution<double> u(0.0, 1.0);
    const int n = 50;
    const auto level = levels_of(n);
    auto p = random_belief(rng, n);
    for (int step = 0; step < 20000; ++step) {
        // Mostly free-space evidence, some hits: drives masses towards the floor.
        const bool hit = u(rng) < 0.1;
        const crm_factor f = hit ? crm_factor{1.0f, float(0.01 * u(rng))} : crm_factor{-1.0f, 1.0f};
        ASSERT_EQ(crm_apply_factor(p.data(), level.data(), n, f), 1);
        double sum = 0;
        for (float v : p) {
            ASSERT_GE(v, CRM_MASS_FLOOR);
            sum += v;
        }
        ASSERT_NEAR(sum, 1.0, 1e-5);
    }
}

TEST(ApplyFactor, NoReturnMultipliesByOneMinusM) {
    std::mt19937_64 rng(9);
    const int n = 50;
    const auto level = levels_of(n);
    const auto before = random_belief(rng, n);
    auto after = before;
    ASSERT_EQ(crm_apply_factor(after.data(), level.data(), n, crm_factor{-1.0f, 1.0f}), 1);
    // after_j / before_j ∝ (1 − m_j): compare with the ratio at level 0.
    for (int j = 1; j + 1 < n; ++j)
        EXPECT_NEAR((after[std::size_t(j)] / before[std::size_t(j)]) / (after[0] / before[0]), 1.0 - level[std::size_t(j)], 2e-6);
    EXPECT_EQ(after[std::size_t(n - 1)], CRM_MASS_FLOOR);  // m = 1 cannot let a ray through
}

TEST(Prior, UniformStatisticsMatchCrmMd) {
    crmap::MapOptions o;
    o.prior_mean = 0.5;  // N = 50, uniform
    crmap::Map map(o);
    EXPECT_NEAR(map.prior_mean(), 0.5, 1e-7);
    EXPECT_NEAR(map.prior_std(), 0.2945, 5e-5);  // crm.md §5
    for (float v : map.prior_belief()) EXPECT_FLOAT_EQ(v, 1.0f / 50.0f);
}

TEST(Prior, BetaPriorIsAProperDistributionNearItsMean) {
    for (double mu : {0.05, 0.2, 0.35, 0.7, 0.9})
        for (double kappa : {0.5, 2.0, 10.0, 100.0}) {
            crmap::MapOptions o;
            o.prior_mean = mu;
            o.prior_strength = kappa;
            crmap::Map map(o);
            double sum = 0;
            for (float v : map.prior_belief()) {
                EXPECT_GE(v, CRM_MASS_FLOOR);
                sum += v;
            }
            EXPECT_NEAR(sum, 1.0, 1e-6);
            // Bins of width 1/N represented by levels j/(N−1) move the mean by at most half a level.
            EXPECT_NEAR(map.prior_mean(), mu, 0.5 / 49.0) << "mu " << mu << " kappa " << kappa;
        }
}

}  // namespace
