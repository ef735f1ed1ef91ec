// Compact beliefs, float16 and log8 storage: the half conversion and the log codes against
// their definitions, the encodings' floors and normalisation, every backend against the others in each
// mode, map files, and agreement with float32 storage.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <random>
#include <vector>

#include "crmap/errors.h"
#include "crmap/integrator.h"
#include "crmap/kernels/crm_math.h"
#include "crmap/map.h"
#include "crmap/sensors/lidar.h"
#include "crmap/sensors/scene.h"
#include "test_support.h"

namespace {

using crmap::Backend;
using crmap::BeliefStorage;
using crmap::Map;
using crmap::PointSpan;
using crmap::Vec3;

// The compiler's own binary16 type, the reference for the conversion: on arm64 the ACLE's __fp16 (IEEE
// format, converted by the FPU's FCVT), since GCC 12 defines __FLT16_MAX__ there but accepts _Float16
// in C only; elsewhere _Float16 where the compiler has it.
#if defined(__aarch64__) && defined(__ARM_FP16_FORMAT_IEEE)
using CompilerHalf = __fp16;
#define CRMAP_TEST_COMPILER_HALF 1
#elif defined(__FLT16_MAX__)
using CompilerHalf = _Float16;
#define CRMAP_TEST_COMPILER_HALF 1
#endif

TEST(Half, EveryCodeRoundTripsAndRoundingIsToNearestEven) {
    for (std::uint32_t h = 0; h < 0x10000u; ++h) {
        const auto code = crm_u16(h);
        const float f = crm_f16_to_f32(code);
        if (std::isnan(f)) continue;
        ASSERT_EQ(crm_f32_to_f16(f), code) << h;
    }
    // Binary16 around 1: spacing 2^-10. Halfway cases go to the even code.
    EXPECT_EQ(crm_f32_to_f16(1.0f), 0x3C00);
    EXPECT_EQ(crm_f32_to_f16(1.0f + 0x1.0p-11f), 0x3C00);                // tie → even (…00)
    EXPECT_EQ(crm_f32_to_f16(1.0f + 3 * 0x1.0p-11f), 0x3C02);            // tie → even (…10)
    EXPECT_EQ(crm_f32_to_f16(1.0f + 0x1.0p-11f + 0x1.0p-20f), 0x3C01);   // above the tie
    EXPECT_EQ(crm_f32_to_f16(0x1.0p-24f), 0x0001);                        // smallest subnormal
    EXPECT_EQ(crm_f32_to_f16(0x1.0p-25f), 0x0000);                        // tie with 0 → even (0)
    EXPECT_EQ(crm_f32_to_f16(0x1.8p-25f), 0x0001);
    EXPECT_EQ(crm_f32_to_f16(65520.0f), 0x7C00);                          // rounds past the largest half: inf
#if defined(CRMAP_TEST_COMPILER_HALF)
    // Against the compiler's own binary16 conversion on random floats over the range beliefs use.
    std::mt19937_64 rng(3);
    std::uniform_real_distribution<float> u(-30.0f, 1.0f);
    for (int n = 0; n < 200000; ++n) {
        const float x = std::pow(2.0f, u(rng));
        const CompilerHalf ref = static_cast<CompilerHalf>(x);
        std::uint16_t bits;
        std::memcpy(&bits, &ref, 2);
        ASSERT_EQ(crm_f32_to_f16(x), bits) << x;
    }
#endif
}

TEST(Half, EncodingFloorsAndDecodingNormalises) {
    std::vector<float> p = {0.5f, 0.25f, 1e-12f, 0.25f, 0.0f};
    std::vector<crm_u16> code(p.size());
    crm_encode_f16(p.data(), int(p.size()), code.data());
    EXPECT_EQ(code[0], 0x3C00);  // the largest mass reads 1
    EXPECT_EQ(code[2], 0x0001);  // below 2^-24 of the largest: the floor, never 0
    EXPECT_EQ(code[4], 0x0001);
    std::vector<float> back(p.size());
    crm_decode_f16(code.data(), int(p.size()), back.data());
    double sum = 0.0;
    for (float v : back) sum += v;
    EXPECT_NEAR(sum, 1.0, 1e-6);
    EXPECT_NEAR(back[1], 0.25, 0.25 * 0x1.0p-11 + 1e-7);  // 11 significant bits
}

int log8_code(float x, int s, unsigned k) {
    int c[8];
    const crm_u8v kv = CRM_F8_AS_U8(CRM_F8_SPLAT(0.0f)) + k;
    CRM_I8_STORE(crm_log8_codes8(CRM_F8_SPLAT(x), kv, float(1.0 / (CRM_LOG8_STEP0 * double(1 << s)))), c);
    return c[0];
}

float neg_ln(float x) {
    float g[8];
    CRM_F8_STORE(crm_neg_ln8(CRM_F8_SPLAT(x)), g);
    return g[0];
}

// crm_neg_ln8 against libm in double, to its stated bound (1.1e-5 nat minimax error plus float rounding
// of values up to 70); the decode table against libm (correctly rounded floats: within one ulp).
TEST(Log8, LogAndTableMeetTheirErrorBounds) {
    for (float x = 1.0f; x > CRM_MASS_FLOOR; x *= 0.97f) EXPECT_NEAR(neg_ln(x), -std::log(double(x)), 2e-5) << x;
    std::vector<float> table(CRM_LOG8_TABLE);
    crm_log8_table(table.data());
    for (int s = 0; s < CRM_LOG8_SCALES; ++s)
        for (int c = 0; c < 256; ++c) {
            const double want = std::exp(-c * CRM_LOG8_STEP0 * double(1 << s));
            EXPECT_NEAR(table[std::size_t(s * 256 + c)] / want, 1.0, 1.2e-7);
        }
}

// A log8 code is ⌊−ln(x)/Δ + d⌋ for the dither d = (k + ½)/16 (crm_math.h): checked against that
// definition in double for random ratios, every dither and every scale; every decoded value keeps its
// code under every dither (decoded beliefs re-encode to themselves); and the dither is unbiased.
TEST(Log8, CodesFollowTheirDefinitionAndDecodedValuesKeepTheirCodes) {
    std::vector<float> table(CRM_LOG8_TABLE);
    crm_log8_table(table.data());
    std::mt19937 rng(7);
    for (int s = 0; s < CRM_LOG8_SCALES; ++s) {
        const double step = CRM_LOG8_STEP0 * double(1 << s);
        EXPECT_EQ(table[std::size_t(s) * 256], 1.0f);
        for (unsigned k = 0; k < CRM_LOG8_DITHERS; ++k)
            for (int c = 0; c < 256; ++c) {
                const float v = table[std::size_t(s * 256 + c)];
                ASSERT_EQ(log8_code(v, s, k), c) << "scale " << s;
                EXPECT_GT(v, 0.0f);  // the floor: no level decodes to zero
            }
        std::uniform_real_distribution<double> d(0.0, 280.0 * step);
        for (int n = 0; n < 20000; ++n) {
            const float x = float(std::exp(-d(rng)));
            const unsigned k = unsigned(n) % CRM_LOG8_DITHERS;
            const double u = -std::log(double(x)) / step + (k + 0.5) / CRM_LOG8_DITHERS;
            // Within crm_neg_ln8's error (2e-5 nat) of a code boundary either code is right.
            if (std::fabs(u - std::floor(u + 0.5)) > 2e-5 / step) {
                EXPECT_EQ(log8_code(x, s, k), int(std::min(255.0, std::floor(u)))) << x;
            }
        }
    }
    // Averaged over the dithers, the decoded log-ratio is the true one to within the 1/16-step spacing
    // of the dither offsets.
    for (double r : {0.1, 0.37, 1.0, 2.5}) {
        double mean_code = 0.0;
        for (unsigned k = 0; k < CRM_LOG8_DITHERS; ++k) mean_code += log8_code(float(std::exp(-r)), 0, k);
        EXPECT_NEAR(mean_code / CRM_LOG8_DITHERS * CRM_LOG8_STEP0, r, CRM_LOG8_STEP0 / 32 + 1e-5) << r;
    }
}

TEST(Log8, ScaleIsTheFinestThatReachesTheSmallestMassAndDecodingNormalises) {
    std::vector<float> table(CRM_LOG8_TABLE);
    crm_log8_table(table.data());
    std::vector<unsigned char> rec(6);
    std::vector<float> back(5);
    const float broad[5] = {0.3f, 0.2f, 0.2f, 0.2f, 0.1f};  // ln 3 < 4 nats: scale 0
    crm_encode_log8(broad, 5, 0u, rec.data());
    EXPECT_EQ(rec[0], 0);
    EXPECT_EQ(rec[1], 0);
    crm_decode_log8(rec.data(), 5, table.data(), back.data());
    double sum = 0.0;
    for (int j = 0; j < 5; ++j) {
        sum += back[std::size_t(j)];
        EXPECT_NEAR(back[std::size_t(j)], broad[j], broad[j] * 0.032 + 1e-6);  // two 1/64-nat steps
    }
    EXPECT_NEAR(sum, 1.0, 1e-6);
    const float wide[5] = {1.0f, 1e-3f, 1e-6f, 1e-30f, 0.5f};  // ln 1e30 = 69 nats: beyond every scale
    crm_encode_log8(wide, 5, 0u, rec.data());
    EXPECT_EQ(rec[0], CRM_LOG8_SCALES - 1);
    EXPECT_EQ(rec[4], 255);  // the floor code, e^-63.75 of the largest
    crm_decode_log8(rec.data(), 5, table.data(), back.data());
    EXPECT_GT(back[3], 0.0f);
    EXPECT_NEAR(back[3] / back[0], std::exp(-63.75), 1e-33);
    const float mid_range[3] = {1.0f, 1e-3f, 0.5f};  // 6.9 nats: scale 1 (reach 7.97)
    crm_encode_log8(mid_range, 3, 0u, rec.data());
    EXPECT_EQ(rec[0], 1);
}

struct Sweep {
    Vec3 origin;
    std::vector<double> points;
};

std::vector<Sweep> room_sweeps(int n) {
    const auto scene = crmap::sensors::Scene::box_room_with_pillar();
    crmap::sensors::SimulatedLidar lidar;
    lidar.rays_azimuth = 240;
    std::vector<Sweep> out;
    for (int k = 0; k < n; ++k) {
        const Vec3 o{-2.0 + 0.6 * k, -1.0 + 0.3 * k, 1.0 + 0.05 * k};
        out.push_back({o, lidar.scan(scene, o, std::uint64_t(k))});
    }
    return out;
}

Map build(BeliefStorage storage, Backend backend, std::size_t per_batch, const std::vector<Sweep>& sweeps) {
    crmap::MapOptions mo;
    mo.prior_mean = 0.1;
    mo.storage = storage;
    mo.compact_tolerance = 0.0;  // every voxel a histogram: these tests measure the histogram storages
    Map map(mo);
    crmap::IntegratorOptions o;
    o.backend = backend;
    o.max_rays_per_batch = per_batch;
    crmap::Integrator integ(map, o);
    for (const Sweep& s : sweeps)
        crmap::sensors::integrate_points(integ, PointSpan(s.points.data(), s.points.size() / 3), s.origin,
                                         crmap::sensors::LidarModel{});
    return map;
}

// Each compact mode, with the agreement it must keep with float32 on the same rays (the compact storages' targets,
// on the 99.9 % quantile: a few voxels whose confident belief later meets contrary evidence recover
// faster from the compact floors, 2^-24 and e^-63.75 of the peak against float32's 1e-30) and the
// fraction of float32's memory it may take.
struct CompactMode {
    BeliefStorage storage;
    double mean_tol, std_tol, memory_fraction;
};

class CompactStorage : public ::testing::TestWithParam<CompactMode> {};

TEST_P(CompactStorage, EveryBackendAgreesBitForBit) {
    const BeliefStorage st = GetParam().storage;
    const auto sweeps = room_sweeps(4);
    const auto cpu = crmap_test::snapshot(build(st, Backend::Cpu, 0, sweeps));
    EXPECT_TRUE(crmap_test::snapshot(build(st, Backend::Cpu, 1, sweeps)) ==
                crmap_test::snapshot(build(st, Backend::Sequential, 0, sweeps)));
    try {
        EXPECT_TRUE(crmap_test::snapshot(build(st, Backend::OpenCL, 0, sweeps)) == cpu);
    } catch (const crmap::BackendError&) {
        // No OpenCL device here: covered where there is one (make test installs PoCL).
    }
}

TEST_P(CompactStorage, AgreesWithFloat32AndSavesMemory) {
    const CompactMode mode = GetParam();
    const auto sweeps = room_sweeps(6);
    const Map a = build(BeliefStorage::Float32, Backend::Cpu, 0, sweeps), b = build(mode.storage, Backend::Cpu, 0, sweeps);
    const auto sa = crmap_test::snapshot(a), sb = crmap_test::snapshot(b);
    ASSERT_EQ(sa.index, sb.index);
    std::vector<double> dm, ds;
    for (std::size_t k = 0; k < sa.mean.size(); ++k) {
        dm.push_back(std::fabs(double(sa.mean[k]) - sb.mean[k]));
        ds.push_back(std::fabs(double(sa.std[k]) - sb.std[k]));
    }
    auto quantile = [](std::vector<double> v, double q) {
        std::sort(v.begin(), v.end());
        return v[std::size_t(q * double(v.size() - 1))];
    };
    EXPECT_LE(quantile(dm, 0.999), mode.mean_tol);
    EXPECT_LE(quantile(ds, 0.999), mode.std_tol);
    std::vector<double> xyz;
    for (const auto& v : sa.index) xyz.insert(xyz.end(), {v.i * 0.1, v.j * 0.1, v.k * 0.1});
    std::vector<crmap::VoxelState> st_a(sa.index.size()), st_b(sa.index.size());
    a.state(PointSpan(xyz.data(), sa.index.size()), st_a.data());
    b.state(PointSpan(xyz.data(), sa.index.size()), st_b.data());
    std::size_t same = 0;
    for (std::size_t k = 0; k < st_a.size(); ++k) same += st_a[k] == st_b[k];
    EXPECT_GE(double(same) / double(st_a.size()), 0.999);
    EXPECT_LT(double(b.memory_bytes()), mode.memory_fraction * double(a.memory_bytes()));
    // memory_usage splits memory_bytes; the pool holds one record per voxel of the mode's size.
    const crmap::MemoryUsage u = b.memory_usage();
    EXPECT_EQ(u.total(), b.memory_bytes());
    const std::size_t record = mode.storage == BeliefStorage::Float16 ? 100 : 51;
    EXPECT_GE(u.belief_bytes, record * b.num_voxels());
    EXPECT_LT(u.belief_bytes, record * (b.num_voxels() + 65536));  // at most one partly filled page
    EXPECT_GT(u.index_bytes, 0u);
    EXPECT_GE(u.cache_bytes, 4 * b.num_voxels());
}

TEST_P(CompactStorage, MapFilesAndSetBeliefRoundTrip) {
    const BeliefStorage st = GetParam().storage;
    const auto sweeps = room_sweeps(2);
    const Map map = build(st, Backend::Cpu, 0, sweeps);
    const std::string dir = crmap_test::temp_dir("compact");
    map.save(dir + "/m.vdb");
    const Map back = Map::load(dir + "/m.vdb");
    EXPECT_EQ(back.options().storage, st);
    EXPECT_TRUE(crmap_test::snapshot(back) == crmap_test::snapshot(map));
    // set_belief stores what reads back, and the cached mean is that of the stored belief.
    Map m(crmap::MapOptions{0.1, 50, 0.5, 2.0, crmap::StateThresholds{}, 0, st});
    std::vector<float> p(50, 1.0f);
    p[3] = 40.0f;
    p[7] = 1e-20f;
    m.set_belief({{1, 2, 3}}, p.data());
    const double c[3] = {0.1, 0.2, 0.3};
    std::vector<float> got(50);
    float mean;
    m.belief(PointSpan(c, 1), got.data());
    m.mean(PointSpan(c, 1), &mean);
    double want = 0.0;
    for (int j = 0; j < 50; ++j) want += double(got[std::size_t(j)]) * m.level_values()[std::size_t(j)];
    EXPECT_NEAR(mean, want, 1e-6);
    EXPECT_EQ(crmap::storage_from_string(crmap::to_string(st)), st);
}

INSTANTIATE_TEST_SUITE_P(Modes, CompactStorage,
                         ::testing::Values(CompactMode{BeliefStorage::Float16, 2e-3, 5e-3, 0.6},
                                           CompactMode{BeliefStorage::Log8, 1e-2, 2e-2, 0.35}),
                         [](const ::testing::TestParamInfo<CompactMode>& i) { return crmap::to_string(i.param.storage); });

TEST(Storage, NamesParseAndUnknownNamesAreRejected) {
    EXPECT_EQ(crmap::storage_from_string("float32"), BeliefStorage::Float32);
    EXPECT_EQ(crmap::storage_from_string("log8"), BeliefStorage::Log8);
    EXPECT_THROW(crmap::storage_from_string("float8"), crmap::ConfigError);
    crmap::MapOptions mo;
    mo.storage = BeliefStorage(7);
    EXPECT_THROW(Map{mo}, crmap::ConfigError);
    // A value that is no storage has no storage's name (it used to read "float32").
    EXPECT_EQ(crmap::to_string(BeliefStorage(7)), "unknown");
    EXPECT_EQ(crmap::to_string(BeliefStorage::Float32), "float32");
}

}  // namespace
