// Compact beliefs (issue 9), float16 storage: the half conversion against its definition, the
// encoding's floor and normalisation, every backend against the others, map files, and agreement with
// float32 storage.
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
#if defined(__FLT16_MAX__)
    // Against the compiler's own binary16 conversion on random floats over the range beliefs use.
    std::mt19937_64 rng(3);
    std::uniform_real_distribution<float> u(-30.0f, 1.0f);
    for (int n = 0; n < 200000; ++n) {
        const float x = std::pow(2.0f, u(rng));
        const _Float16 ref = static_cast<_Float16>(x);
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

TEST(Float16Storage, EveryBackendAgreesBitForBit) {
    const auto sweeps = room_sweeps(4);
    const auto cpu = crmap_test::snapshot(build(BeliefStorage::Float16, Backend::Cpu, 0, sweeps));
    EXPECT_TRUE(crmap_test::snapshot(build(BeliefStorage::Float16, Backend::Cpu, 1, sweeps)) ==
                crmap_test::snapshot(build(BeliefStorage::Float16, Backend::Sequential, 0, sweeps)));
    try {
        EXPECT_TRUE(crmap_test::snapshot(build(BeliefStorage::Float16, Backend::OpenCL, 0, sweeps)) == cpu);
    } catch (const crmap::BackendError&) {
        // No OpenCL device here: covered where there is one (make test installs PoCL).
    }
}

TEST(Float16Storage, AgreesWithFloat32AndHalvesTheBeliefs) {
    // Float16 keeps 11 significant bits per mass and floors masses at 2^-24 of the largest (float32:
    // 1e-30): almost every voxel agrees to 2e-3 in mean; the few where a confident belief later meets
    // contrary evidence recover faster from the higher floor.
    const auto sweeps = room_sweeps(6);
    const Map a = build(BeliefStorage::Float32, Backend::Cpu, 0, sweeps), b = build(BeliefStorage::Float16, Backend::Cpu, 0, sweeps);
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
    EXPECT_LE(quantile(dm, 0.999), 2e-3);
    EXPECT_LE(quantile(ds, 0.999), 5e-3);
    std::vector<double> xyz;
    for (const auto& v : sa.index) xyz.insert(xyz.end(), {v.i * 0.1, v.j * 0.1, v.k * 0.1});
    std::vector<crmap::VoxelState> st_a(sa.index.size()), st_b(sa.index.size());
    a.state(PointSpan(xyz.data(), sa.index.size()), st_a.data());
    b.state(PointSpan(xyz.data(), sa.index.size()), st_b.data());
    std::size_t same = 0;
    for (std::size_t k = 0; k < st_a.size(); ++k) same += st_a[k] == st_b[k];
    EXPECT_GE(double(same) / double(st_a.size()), 0.999);
    EXPECT_LT(double(b.memory_bytes()), 0.6 * double(a.memory_bytes()));
}

TEST(Float16Storage, MapFilesAndSetBeliefRoundTrip) {
    const auto sweeps = room_sweeps(2);
    const Map map = build(BeliefStorage::Float16, Backend::Cpu, 0, sweeps);
    const std::string dir = crmap_test::temp_dir("f16");
    map.save(dir + "/m.vdb");
    const Map back = Map::load(dir + "/m.vdb");
    EXPECT_EQ(back.options().storage, BeliefStorage::Float16);
    EXPECT_TRUE(crmap_test::snapshot(back) == crmap_test::snapshot(map));
    // set_belief stores what reads back, and the cached mean is that of the stored belief.
    Map m(crmap::MapOptions{0.1, 50, 0.5, 2.0, crmap::StateThresholds{}, 0, BeliefStorage::Float16});
    std::vector<float> p(50, 1.0f);
    p[3] = 40.0f;
    m.set_belief({{1, 2, 3}}, p.data());
    const double c[3] = {0.1, 0.2, 0.3};
    std::vector<float> got(50);
    float mean;
    m.belief(PointSpan(c, 1), got.data());
    m.mean(PointSpan(c, 1), &mean);
    double want = 0.0;
    for (int j = 0; j < 50; ++j) want += double(got[std::size_t(j)]) * m.level_values()[std::size_t(j)];
    EXPECT_NEAR(mean, want, 1e-6);
    EXPECT_EQ(crmap::storage_from_string("float16"), BeliefStorage::Float16);
    EXPECT_THROW(crmap::storage_from_string("float8"), crmap::ConfigError);
}

}  // namespace
