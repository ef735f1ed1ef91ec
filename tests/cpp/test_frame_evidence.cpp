// Frame evidence (IntegratorOptions::frame_evidence_rays): the rays of one frame that reach a voxel count
// as one measurement of it. Checked against independent truth: the posterior after a frame is the mean
// of the posteriors each of its rays alone gives (crm_math.h, "Frame evidence"); n copies of one ray say
// what the ray says once, and u units are u independent copies; every backend, storage and tier agrees
// bit for bit; the frame's reported factors replay the map bit for bit.
#include <gtest/gtest.h>

#include <cmath>
#include <map>
#include <tuple>
#include <vector>

#include "crmap/integrator.h"
#include "crmap/map.h"
#include "crmap/sensors/lidar.h"
#include "test_support.h"

namespace {

using crmap::AppliedFactor;
using crmap::Backend;
using crmap::Integrator;
using crmap::IntegratorOptions;
using crmap::Map;
using crmap::MapOptions;
using crmap::PointSpan;
using crmap::Vec3;
using Key = std::tuple<int, int, int>;

MapOptions exact_options(crmap::BeliefStorage storage = crmap::BeliefStorage::Float32, double tolerance = 0.0) {
    MapOptions o;
    o.voxel_size_m = 0.1;
    o.prior_mean = 0.1;
    o.compact_tolerance = tolerance;
    o.storage = storage;
    return o;
}

IntegratorOptions frame_options(std::uint32_t rays, Backend backend = Backend::Cpu, std::size_t batch = 0) {
    IntegratorOptions o;
    o.backend = backend;
    o.frame_evidence_rays = rays;
    o.max_rays_per_batch = batch;
    return o;
}

std::map<Key, std::vector<float>> beliefs(const Map& m) {
    std::map<Key, std::vector<float>> out;
    m.for_each_voxel([&](const crmap::VoxelView& v) {
        out[{v.index.i, v.index.j, v.index.k}] = std::vector<float>(v.belief, v.belief + m.levels());
    });
    return out;
}

// A map with some history (two independent sweeps), so that the frame starts from beliefs that differ
// from voxel to voxel, and a frame of rays that share voxels: a fan towards a wall and the room beyond.
struct Setting {
    Map before{exact_options()};
    std::vector<double> frame;
    Vec3 origin{0.3, 0.2, 1.1};
    crmap::sensors::LidarModel lidar;
    Setting() {
        Integrator integ(before, frame_options(0));
        for (const auto& s : crmap_test::room_sweeps(2, 90))
            crmap::sensors::integrate_points(integ, PointSpan(s.points.data(), s.points.size() / 3), s.origin, lidar);
        for (int i = 0; i < 24; ++i)  // 24 returns on a wall 2.5 m away, within a few voxels of each other
            frame.insert(frame.end(), {origin.x + 2.5, origin.y + 0.013 * (i % 6), origin.z + 0.017 * (i / 6)});
        frame.insert(frame.end(), {origin.x - 1.5, origin.y - 0.7, origin.z + 0.2});  // and one elsewhere
    }
};

}  // namespace

TEST(FrameEvidence, APosteriorIsTheMeanOfWhatEachRayAloneGives) {
    const Setting s;
    const std::size_t n_rays = s.frame.size() / 3;
    // Truth, independent of the frame code: each ray alone on a copy of the map (one ray is one frame, so
    // frame evidence plays no part), the voxels it reached from its factors.
    std::map<Key, std::vector<double>> sum;
    std::map<Key, int> reached;
    for (std::size_t r = 0; r < n_rays; ++r) {
        Map one = s.before;
        Integrator integ(one, frame_options(0, Backend::Sequential));
        std::vector<Key> keys;
        integ.set_factor_sink([&](const AppliedFactor* f, std::size_t n) {
            for (std::size_t k = 0; k < n; ++k) keys.emplace_back(f[k].voxel.i, f[k].voxel.j, f[k].voxel.k);
        });
        crmap::sensors::integrate_points(integ, PointSpan(&s.frame[3 * r], 1), s.origin, s.lidar);
        const auto after = beliefs(one);
        for (const Key& k : keys) {
            auto& acc = sum[k];
            acc.resize(after.at(k).size(), 0.0);
            for (std::size_t j = 0; j < acc.size(); ++j) acc[j] += after.at(k)[j];
            ++reached[k];
        }
    }
    Map framed = s.before;
    Integrator integ(framed, frame_options(1));
    crmap::sensors::integrate_points(integ, PointSpan(s.frame.data(), n_rays), s.origin, s.lidar);
    const auto got = beliefs(framed), was = beliefs(s.before);
    int shared = 0;
    for (const auto& [k, belief] : got) {
        const auto it = reached.find(k);
        if (it == reached.end()) {  // no ray of the frame reached it: unchanged
            EXPECT_EQ(belief, was.at(k));
            continue;
        }
        shared += it->second > 1;
        for (std::size_t j = 0; j < belief.size(); ++j) {
            const double expect = sum[k][j] / it->second;
            // float32 factors and masses, renormalised: a few ulps of the largest mass.
            EXPECT_NEAR(belief[j], expect, 2e-6 + 1e-5 * expect) << "level " << j;
        }
    }
    EXPECT_GT(shared, 20);  // the fan's rays share voxels, so the mean is over several rays there
}

TEST(FrameEvidence, CopiesOfOneRaySayWhatItSaysOnceAndUnitsAreIndependentCopies) {
    const Setting s;
    std::vector<double> copies;
    for (int i = 0; i < 10; ++i) copies.insert(copies.end(), s.frame.begin(), s.frame.begin() + 3);
    Map once = s.before, ten = s.before;
    Integrator a(once, frame_options(0)), b(ten, frame_options(1));
    crmap::sensors::integrate_points(a, PointSpan(copies.data(), 1), s.origin, s.lidar);
    crmap::sensors::integrate_points(b, PointSpan(copies.data(), 10), s.origin, s.lidar);
    const auto x = beliefs(once), y = beliefs(ten);
    ASSERT_EQ(x.size(), y.size());
    for (const auto& [k, belief] : x)
        for (std::size_t j = 0; j < belief.size(); ++j) EXPECT_NEAR(y.at(k)[j], belief[j], 2e-6 + 1e-5 * belief[j]);

    // Three units of ten copies: three independent copies, every factor from the means before the frame.
    Map three = s.before, units = s.before;
    Integrator c(three, frame_options(0)), d(units, frame_options(3));
    crmap::sensors::integrate_points(c, PointSpan(copies.data(), 3), s.origin, s.lidar);
    crmap::sensors::integrate_points(d, PointSpan(copies.data(), 10), s.origin, s.lidar);
    const auto p = beliefs(three), q = beliefs(units);
    for (const auto& [k, belief] : p)
        for (std::size_t j = 0; j < belief.size(); ++j) EXPECT_NEAR(q.at(k)[j], belief[j], 5e-6 + 3e-5 * belief[j]);
}

TEST(FrameEvidence, EveryBackendStorageAndTierAgreesBitForBit) {
    const auto sweeps = crmap_test::room_sweeps(3, 120);
    const bool opencl = crmap_test::have_opencl();
    for (crmap::BeliefStorage st : {crmap::BeliefStorage::Float32, crmap::BeliefStorage::Float16, crmap::BeliefStorage::Log8})
        for (double tolerance : {0.0, 0.03})
            for (std::uint32_t units : {1u, 2u}) {
                auto run = [&](Backend be, std::size_t batch) {
                    Map m(exact_options(st, tolerance));
                    Integrator integ(m, frame_options(units, be, batch));
                    for (const auto& sw : sweeps)
                        crmap::sensors::integrate_points(integ, PointSpan(sw.points.data(), sw.points.size() / 3), sw.origin,
                                                         crmap::sensors::LidarModel{});
                    return crmap_test::snapshot(m);
                };
                // The frame is the unit of every backend, so the batch size does not matter either.
                const auto reference = run(Backend::Sequential, 0);
                const std::string what = crmap::to_string(st) + " tolerance " + std::to_string(tolerance) + " units " +
                                         std::to_string(units);
                EXPECT_TRUE(run(Backend::Cpu, 0) == reference) << what;
                EXPECT_TRUE(run(Backend::Cpu, 97) == reference) << what;
                if (opencl) {
                    EXPECT_TRUE(run(Backend::OpenCL, 0) == reference) << what;
                }
            }
}

TEST(FrameEvidence, TheReportedFactorsReplayTheMapBitForBit) {
    Map a(exact_options(crmap::BeliefStorage::Float32, 0.03));
    std::vector<std::vector<AppliedFactor>> frames;
    {
        Integrator integ(a, frame_options(2));
        integ.set_factor_sink([&](const AppliedFactor* f, std::size_t n) { frames.emplace_back(f, f + n); });
        for (const auto& sw : crmap_test::room_sweeps(3, 90))
            crmap::sensors::integrate_points(integ, PointSpan(sw.points.data(), sw.points.size() / 3), sw.origin,
                                             crmap::sensors::LidarModel{});
    }
    ASSERT_EQ(frames.size(), 3u);  // one report per frame
    Map b(exact_options(crmap::BeliefStorage::Float32, 0.03));
    Integrator replay(b);
    for (const auto& f : frames) replay.apply_factors(f.data(), f.size());
    EXPECT_TRUE(crmap_test::snapshot(b) == crmap_test::snapshot(a));
}
