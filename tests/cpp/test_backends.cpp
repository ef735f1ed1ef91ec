// Every backend against the others: cpu and opencl bit-identical, cpu with one ray per batch equal to
// sequential, rays that share no voxel equal to sequential at any batch size, readers that interleave
// with integration, clear backend errors.
#include <gtest/gtest.h>

#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <random>
#include <string>
#include <vector>

#include "crmap/errors.h"
#include "crmap/integrator.h"
#include "crmap/map.h"
#include "crmap/sensors/lidar.h"
#include "crmap/sensors/scene.h"
#include "test_support.h"

namespace {

using crmap::Backend;
using crmap::Map;
using crmap::PointSpan;
using crmap::Vec3;

using crmap_test::have_opencl;
using crmap_test::Sweep;

// The ways the opencl backend can hold a map, as the environment picks them (read when an integrator is
// made): on a device that shares the host's memory (PoCL here) the map is used in place with the host's
// stages; CRMAP_OPENCL_COPY_MAP keeps a device copy, as on a discrete GPU, with whole batches on the
// device; CRMAP_OPENCL_DEVICE_PIPELINE runs whole batches in place, as on an integrated GPU (a Jetson's).
struct DeviceMode {
    const char* name;
    const char* copy_map;
    const char* pipeline;
};
constexpr DeviceMode kDeviceModes[] = {
    {"in place", "", ""}, {"device copy", "1", ""}, {"whole batches in place", "", "1"}};
struct ScopedDeviceMode {
    crmap_test::ScopedEnv copy, pipeline;
    explicit ScopedDeviceMode(const DeviceMode& m)
        : copy("CRMAP_OPENCL_COPY_MAP", m.copy_map), pipeline("CRMAP_OPENCL_DEVICE_PIPELINE", m.pipeline) {}
};

std::vector<Sweep> room_sweeps(int n, int rays_azimuth = 360) {
    std::vector<Sweep> out = crmap_test::room_sweeps(n, rays_azimuth);
    // One sweep with NaNs, no-returns and a point at the origin mixed in.
    Sweep odd = out.back();
    odd.points[3] = std::nan("");
    odd.points[9] = odd.origin.x + 100.0;
    odd.points[12] = odd.origin.x, odd.points[13] = odd.origin.y, odd.points[14] = odd.origin.z;
    out.push_back(odd);
    return out;
}

crmap_test::MapSnapshot run(Backend backend, std::size_t per_batch, const std::vector<Sweep>& sweeps,
                            crmap::IntegrationStats* total = nullptr, const crmap::MapOptions& options = {}) {
    Map map(options);
    crmap::IntegratorOptions o;
    o.backend = backend;
    o.max_rays_per_batch = per_batch;
    crmap::Integrator integ(map, o);
    crmap::sensors::LidarModel lidar;
    crmap::IntegrationStats sum;
    for (const Sweep& s : sweeps)
        sum += crmap::sensors::integrate_points(integ, PointSpan(s.points.data(), s.points.size() / 3), s.origin, lidar);
    if (total) *total = sum;
    return crmap_test::snapshot(map);
}

TEST(Backends, CpuWithOneRayPerBatchIsSequentialBitForBit) {
    const auto sweeps = room_sweeps(3, 180);
    EXPECT_TRUE(run(Backend::Cpu, 1, sweeps) == run(Backend::Sequential, 0, sweeps));
}

TEST(Backends, OpenClEqualsCpuBitForBit) {
    if (!have_opencl()) GTEST_SKIP() << "no OpenCL device (install pocl-opencl-icd)";
    const auto sweeps = room_sweeps(4), small = room_sweeps(2, 36);
    for (std::size_t per_batch : {std::size_t(1), std::size_t(64), std::size_t(1000), std::size_t(0)}) {
        // One ray per launch costs a kernel launch per ray: use fewer rays there.
        const auto& sweeps_here = per_batch == 1 ? small : sweeps;
        crmap::IntegrationStats a, b;
        const auto cpu = run(Backend::Cpu, per_batch, sweeps_here, &a);
        const auto cl = run(Backend::OpenCL, per_batch, sweeps_here, &b);
        EXPECT_TRUE(cpu == cl) << "max_rays_per_batch = " << per_batch;
        EXPECT_EQ(a.voxel_updates, b.voxel_updates);
        EXPECT_EQ(a.updates_skipped, b.updates_skipped);
        EXPECT_EQ(a.voxels_created, b.voxels_created);
    }
}

// The OpenCL program is built for the map's number of levels: an integrator whose map is assigned
// another number builds one for it, and maps as the cpu backend does, bit for bit.
TEST(Backends, OpenClFollowsItsMapToAnotherNumberOfLevels) {
    if (!have_opencl()) GTEST_SKIP() << "no OpenCL device (install pocl-opencl-icd)";
    const auto sweeps = crmap_test::room_sweeps(2, 36);
    crmap::sensors::LidarModel lidar;
    for (const int levels : {10, 100}) {
        Map cl_map, cpu_map;
        crmap::IntegratorOptions o;
        o.backend = Backend::OpenCL;
        crmap::Integrator cl(cl_map, o);
        crmap::sensors::integrate_points(cl, PointSpan(sweeps[0].points.data(), sweeps[0].points.size() / 3), sweeps[0].origin, lidar);
        crmap::MapOptions mo;
        mo.levels = levels;
        cl_map = Map(mo);
        cpu_map = Map(mo);
        o.backend = Backend::Cpu;
        crmap::Integrator cpu(cpu_map, o);
        for (const Sweep& s : sweeps) {
            crmap::sensors::integrate_points(cl, PointSpan(s.points.data(), s.points.size() / 3), s.origin, lidar);
            crmap::sensors::integrate_points(cpu, PointSpan(s.points.data(), s.points.size() / 3), s.origin, lidar);
        }
        EXPECT_TRUE(crmap_test::snapshot(cl_map) == crmap_test::snapshot(cpu_map)) << levels << " levels";
    }
}

// Whole batches on the device (a device copy, and in place) at fine voxels: the room at 2 cm makes thousands of the device index's 8^3 blocks in
// two calls (over 2^19 voxels, so over 1,024 blocks). In batches of 64 rays the blocks arrive a few
// hundred at a time, so the hash grows and is rebuilt on the device from the blocks it holds (it starts
// at 1,024 entries, at most half full); in the default batches a batch has some 300,000 steps, whose
// prefix sums take a second level. The pool spans pages of 1,000 records; the map ends where the cpu backend's does, bit for bit, exact and tiered.
TEST(Backends, TheDeviceIndexGrowsAcrossManyBlocks) {
    if (!have_opencl()) GTEST_SKIP() << "no OpenCL device (install pocl-opencl-icd)";
    crmap_test::ScopedEnv pages("CRMAP_OPENCL_PAGE_RECORDS", "1000");
    const auto sweeps = crmap_test::room_sweeps(2, 90);
    for (const auto& [mode, per_batch] : {std::pair{kDeviceModes[1], std::size_t(64)}, std::pair{kDeviceModes[2], std::size_t(64)},
                                          std::pair{kDeviceModes[1], std::size_t(0)}})
    for (const double tolerance : {crmap::MapOptions{}.compact_tolerance, 0.0}) {
        const ScopedDeviceMode scoped(mode);
        crmap::MapOptions mo;
        mo.voxel_size_m = 0.02;
        mo.compact_tolerance = tolerance;
        const auto cpu = run(Backend::Cpu, per_batch, sweeps, nullptr, mo), cl = run(Backend::OpenCL, per_batch, sweeps, nullptr, mo);
        EXPECT_GT(cpu.index.size(), std::size_t(1) << 19) << "fewer voxels than the test means to cover";
        EXPECT_TRUE(cpu == cl) << mode.name << ", " << per_batch << " rays a batch, tolerance " << tolerance;
    }
}

// The host <-> device bytes the opencl backend reports. Used in place (a device that shares the host's
// memory), the kernels read the batch's rays, steps and grouping where the host made them: what goes in
// is the promoted voxels and the tier table (and, on a device other than a CPU, the touched voxels' order
// by device page), and what comes back is a skip count per batch and, in the lean tier, one promotion
// flag per touched voxel. Kept as a device copy (a discrete GPU),
// the whole batch runs on the device after the first call's upload: 48 bytes per ray and the batch's
// distinct origins and models go in, counters come back, at most 64 bytes per ray in all. No belief
// crosses in either direction during integration. The host backends move nothing.
TEST(Backends, OpenClMovesNoBeliefDuringIntegration) {
    const auto sweeps = room_sweeps(3, 90);
    for (const DeviceMode& mode : kDeviceModes) {
    const ScopedDeviceMode scoped(mode);
    const bool whole = *mode.copy_map || *mode.pipeline, device_copy = *mode.copy_map;
    for (const double tolerance : {crmap::MapOptions{}.compact_tolerance, 0.0}) {
        crmap::MapOptions mo;
        mo.compact_tolerance = tolerance;
        for (const Backend backend : {Backend::Cpu, Backend::OpenCL}) {
            if (backend == Backend::OpenCL && !have_opencl()) continue;
            Map map(mo);
            crmap::IntegratorOptions o;
            o.backend = backend;
            crmap::Integrator integ(map, o);
            for (std::size_t k = 0; k < sweeps.size(); ++k) {
                const Sweep& w = sweeps[k];
                const auto s = crmap::sensors::integrate_points(integ, PointSpan(w.points.data(), w.points.size() / 3),
                                                                w.origin, crmap::sensors::LidarModel{});
                if (backend == Backend::Cpu) {
                    EXPECT_EQ(s.device_bytes_in, 0u);
                    EXPECT_EQ(s.device_bytes_out, 0u);
                    continue;
                }
                const std::string what =
                    "tolerance " + std::to_string(tolerance) + ", call " + std::to_string(k) + ", " + mode.name;
                const std::size_t batches = (s.rays + crmap::kDefaultMaxRaysPerBatch - 1) / crmap::kDefaultMaxRaysPerBatch;
                if (whole) {
                    EXPECT_GE(s.device_bytes_in, s.rays * sizeof(crm_ray_in)) << what;
                    if (k == 0) continue;  // the first call uploads the map (or its index)
                    // Per batch: one origin and two models (returns and no-returns), the K2 launches' page
                    // starts and skip counter (and in place the tier table, with the map's arrays wrapped)
                    // in; six counters and the page counts out, and in place the keys of the new voxels,
                    // which the host's index takes after the batch (zero-copy on such a device).
                    const std::size_t tables = device_copy ? 0 : map.tier_table().size() * sizeof(float);  // in place
                    EXPECT_LE(s.device_bytes_in, s.rays * sizeof(crm_ray_in) + batches * (256 + tables)) << what;
                    EXPECT_LE(s.device_bytes_out, batches * 64 + (device_copy ? 0 : s.voxels_created * 16)) << what;
                    if (device_copy) {
                        EXPECT_LE(s.device_bytes_in + s.device_bytes_out, 64 * s.rays) << what;
                    }
                    continue;
                }
                EXPECT_LE(s.device_bytes_out, batches * sizeof(std::int32_t) + (tolerance > 0 ? s.voxels_touched : 0)) << what;
                if (k == 0) continue;
                // The touched voxels' order by device page (4 B, not on a CPU), the promoted voxels (4 B), per
                // batch a skip counter and the tier table: nothing per belief, and nothing per ray or step.
                EXPECT_LE(s.device_bytes_in, s.voxels_touched * 8 +
                                                 batches * (2 * sizeof(std::int32_t) + map.tier_table().size() * sizeof(float)))
                    << what;
            }
            // What the backend holds in buffers of its own: nothing on the host backends; a device copy holds
            // at least every histogram and mean of the map; in place, the batches' scratch (and with whole
            // batches the device index), never the map's own arrays, which it wraps.
            const std::size_t device_bytes = integ.device_memory_bytes();
            const std::size_t histograms = map.num_voxels() - map.num_compact_voxels();
            const std::size_t record_bytes = std::size_t(map.levels()) * sizeof(float);
            if (backend == Backend::Cpu) {
                EXPECT_EQ(device_bytes, 0u);
            } else if (device_copy) {
                EXPECT_GE(device_bytes, histograms * record_bytes + map.num_voxels() * sizeof(float)) << mode.name;
            } else {
                EXPECT_GT(device_bytes, 0u) << mode.name;
            }
        }
    }
    }
}

// A resident map changed on the host in between (set_belief, another integrator on the same map, a copy,
// the opencl integrator destroyed and a new one made) ends bit for bit where the same steps on the cpu
// backend end: every host change sees the device's updates first, and the device sees the host's. On a
// device that shares the host's memory (PoCL here) the map is used in place; CRMAP_OPENCL_COPY_MAP makes
// it keep a device copy as a discrete GPU does, also with the device's belief pool in pages of 1,000
// records (CRMAP_OPENCL_PAGE_RECORDS), so that batches, promotions, uploads and read-backs cross pages.
TEST(Backends, HostChangesBetweenDeviceBatchesKeepTheMapCoherent) {
    if (!have_opencl()) GTEST_SKIP() << "no OpenCL device (install pocl-opencl-icd)";
    const auto sweeps = room_sweeps(5, 60);
    for (const auto& [mode, page_records] : {std::pair{kDeviceModes[0], ""}, std::pair{kDeviceModes[1], ""},
                                             std::pair{kDeviceModes[1], "1000"}, std::pair{kDeviceModes[2], ""}}) {
    const ScopedDeviceMode scoped(mode);
    crmap_test::ScopedEnv pages("CRMAP_OPENCL_PAGE_RECORDS", page_records);
    for (const double tolerance : {crmap::MapOptions{}.compact_tolerance, 0.0}) {
        crmap::MapOptions mo;
        mo.compact_tolerance = tolerance;
        auto play = [&](Backend device_backend) {
            Map map(mo);
            crmap::IntegratorOptions o;
            o.backend = device_backend;
            o.max_rays_per_batch = 300;
            crmap::IntegratorOptions host_options = o;
            host_options.backend = Backend::Cpu;
            auto lidar = crmap::sensors::LidarModel{};
            auto sweep = [&](crmap::Integrator& integ, std::size_t k) {
                const Sweep& w = sweeps[k];
                crmap::sensors::integrate_points(integ, PointSpan(w.points.data(), w.points.size() / 3), w.origin, lidar);
            };
            auto device = std::make_unique<crmap::Integrator>(map, o);
            sweep(*device, 0);
            std::vector<float> belief(std::size_t(map.levels()), 0.0f);
            belief[3] = 1.0f;
            map.set_belief({{1, 2, 0}, {5, 5, 5}}, belief.data());  // one stored voxel, one new
            sweep(*device, 1);
            {
                crmap::Integrator host(map, host_options);  // a second writer of the same map
                sweep(host, 2);
            }
            const Map copy = map;
            sweep(*device, 3);
            device = std::make_unique<crmap::Integrator>(map, o);  // the old one hands the map back
            sweep(*device, 4);
            const crmap::AppliedFactor f{{1, 2, 0}, crm_factor{0.5f, 0.25f}};
            device->apply_factors(&f, 1);
            return std::make_pair(crmap_test::snapshot(map), crmap_test::snapshot(copy));
        };
        const auto cpu = play(Backend::Cpu), cl = play(Backend::OpenCL);
        EXPECT_TRUE(cpu.first == cl.first) << "tolerance " << tolerance << ", " << mode.name << ", page records '"
                                           << page_records << "'";
        EXPECT_TRUE(cpu.second == cl.second) << "tolerance " << tolerance << ", the copy";
    }
    }
}

// A batch whose rays lie further apart than the device pipeline's keys reach (2^21 voxels along an axis:
// here two sensors 3 km apart at 1 mm voxels) runs through the host's stages where whole batches run on
// the device (a device copy, and in place), and the device index learns the voxels the host made: the device batches after it reach further along the same
// beams, through voxels the host batch made, and every call ends where the cpu backend ends, bit for bit.
// Only the far batches send steps (with a device copy; in place, the voxels the host made).
TEST(Backends, BatchesBeyondTheDeviceKeysTakeTheHostsStages) {
    if (!have_opencl()) GTEST_SKIP() << "no OpenCL device (install pocl-opencl-icd)";
    crmap::MapOptions mo;
    mo.voxel_size_m = 0.001;
    crmap::sensors::LidarModel lidar;
    lidar.max_range_m = 1.0;
    const Vec3 near{0.2, -0.1, 0.05}, far{3000.0, 0.0, 0.0};
    // Returns at `radius` along 24 fixed beams from o.
    auto beams = [&](const Vec3& o, double radius) {
        std::vector<double> points;
        for (int k = 0; k < 24; ++k)
            points.insert(points.end(), {o.x + radius * std::cos(0.26 * k), o.y + radius * std::sin(0.26 * k),
                                         o.z + radius * 0.02 * k});
        std::size_t skipped = 0;
        return crmap::sensors::lidar_rays(lidar, PointSpan(points.data(), points.size() / 3), o, mo.voxel_size_m, &skipped);
    };
    auto with_far = [&](std::vector<crmap::RayInput> rays) {
        const auto far_rays = beams(far, 0.3);
        rays.insert(rays.end(), far_rays.begin(), far_rays.end());
        return rays;
    };
    const std::vector<std::vector<crmap::RayInput>> calls = {beams(near, 0.2), with_far(beams(near, 0.35)), beams(near, 0.5),
                                                             with_far(beams(near, 0.6)), beams(near, 0.7)};
    for (const DeviceMode& mode : {kDeviceModes[1], kDeviceModes[2]})
    for (const double tolerance : {crmap::MapOptions{}.compact_tolerance, 0.0}) {
        const ScopedDeviceMode scoped(mode);
        mo.compact_tolerance = tolerance;
        auto play = [&](Backend backend) {
            Map map(mo);
            crmap::IntegratorOptions o;
            o.backend = backend;
            crmap::Integrator integ(map, o);
            for (std::size_t k = 0; k < calls.size(); ++k) {
                const crmap::IntegrationStats s = integ.integrate(calls[k]);
                if (backend != Backend::OpenCL || k == 0) continue;
                const std::size_t steps = s.voxel_updates + s.updates_skipped;
                if (k % 2 == 1) {
                    // The host's stages: a device copy receives the steps; in place the kernels read them
                    // where they lie, and what goes in is each voxel the host made, for the device index
                    // ((i, j, k, slot): 16 bytes).
                    if (*mode.copy_map)
                        EXPECT_GE(s.device_bytes_in, steps * sizeof(crm_step)) << "call " << k;
                    else
                        EXPECT_GE(s.device_bytes_in, s.voxels_created * 4 * sizeof(std::int32_t)) << "call " << k;
                } else {  // rays, and in place the tier table
                    EXPECT_LE(s.device_bytes_in, 64 * s.rays + map.tier_table().size() * sizeof(float)) << "call " << k;
                }
            }
            return crmap_test::snapshot(map);
        };
        EXPECT_TRUE(play(Backend::Cpu) == play(Backend::OpenCL)) << mode.name << ", tolerance " << tolerance;
    }
}

// Two opencl integrators on one map, one holding a device copy (CRMAP_OPENCL_COPY_MAP, as on a discrete
// GPU) and one working on the host's arrays in place (a shared-memory device), taking turns: each batch
// sees every update of the other's, as on the cpu backend, bit for bit.
TEST(Backends, ADeviceCopyAndAnInPlaceIntegratorTakeTurnsOnOneMap) {
    if (!have_opencl()) GTEST_SKIP() << "no OpenCL device (install pocl-opencl-icd)";
    const auto sweeps = room_sweeps(4, 60);
    for (const DeviceMode& in_place_mode : {kDeviceModes[0], kDeviceModes[2]})
    for (const double tolerance : {crmap::MapOptions{}.compact_tolerance, 0.0}) {
        crmap::MapOptions mo;
        mo.compact_tolerance = tolerance;
        auto play = [&](Backend backend) {
            Map map(mo);
            crmap::IntegratorOptions o;
            o.backend = backend;
            o.max_rays_per_batch = 300;
            std::unique_ptr<crmap::Integrator> copying, in_place;
            {
                const ScopedDeviceMode scoped(kDeviceModes[1]);
                copying = std::make_unique<crmap::Integrator>(map, o);
            }
            {
                const ScopedDeviceMode scoped(in_place_mode);
                in_place = std::make_unique<crmap::Integrator>(map, o);
            }
            const crmap::AppliedFactor f{{1, 2, 0}, crm_factor{0.5f, 0.25f}};
            for (std::size_t k = 0; k < sweeps.size(); ++k) {
                crmap::Integrator& integ = k % 2 == 0 ? *copying : *in_place;
                const Sweep& w = sweeps[k];
                crmap::sensors::integrate_points(integ, PointSpan(w.points.data(), w.points.size() / 3), w.origin,
                                                 crmap::sensors::LidarModel{});
                integ.apply_factors(&f, 1);
            }
            return crmap_test::snapshot(map);
        };
        EXPECT_TRUE(play(Backend::Cpu) == play(Backend::OpenCL)) << in_place_mode.name << ", tolerance " << tolerance;
    }
}

// What the map's readers see right after each integration call, on every backend, exact and tiered: point
// queries and iteration, a save and load, and a teammate replaying the call's reported factors all see
// every update of that call (the teammate replays it batch by batch, as the exchange sends it), and
// agree with the cpu backend bit for bit at every step. (A backend that
// keeps the map's hot state on a device must bring the host's map up to date before any of these.)
TEST(Backends, QueriesSavesAndExchangeSeeEveryUpdateRightAfterIntegration) {
    const auto sweeps = room_sweeps(2, 45);
    const std::string dir = crmap_test::temp_dir("interleave");
    for (const double tolerance : {crmap::MapOptions{}.compact_tolerance, 0.0}) {
        crmap::MapOptions mo;
        mo.compact_tolerance = tolerance;
        std::vector<crmap_test::MapSnapshot> cpu_steps;
        std::vector<std::vector<crmap::VoxelState>> cpu_states;
        for (const Backend backend : {Backend::Cpu, Backend::OpenCL}) {
            if (backend == Backend::OpenCL && !have_opencl()) continue;
            const std::string what = crmap::to_string(backend) + ", tolerance " + std::to_string(tolerance);
            Map map(mo), replica(mo);
            crmap::IntegratorOptions o;
            o.backend = backend;
            o.max_rays_per_batch = 500;  // several batches per call
            crmap::Integrator integ(map, o), teammate(replica);
            std::vector<std::vector<crmap::AppliedFactor>> reported;  // one entry per batch, replayed as one
            integ.set_factor_sink([&](const crmap::AppliedFactor* f, std::size_t n) { reported.emplace_back(f, f + n); });
            for (std::size_t k = 0; k < sweeps.size(); ++k) {
                const Sweep& w = sweeps[k];
                const PointSpan pts(w.points.data(), w.points.size() / 3);
                reported.clear();
                crmap::sensors::integrate_points(integ, pts, w.origin, crmap::sensors::LidarModel{});
                const auto now = crmap_test::snapshot(map);
                const PointSpan queried(sweeps[0].points.data(), sweeps[0].points.size() / 3);  // finite points
                std::vector<crmap::VoxelState> states(queried.size());
                map.state(queried, states.data());
                const std::string file = dir + "/step.vdb";
                map.save(file);
                EXPECT_TRUE(crmap_test::snapshot(Map::load(file)) == now) << what << ", after sweep " << k;
                for (const auto& batch : reported) teammate.apply_factors(batch.data(), batch.size());
                EXPECT_TRUE(crmap_test::snapshot(replica) == now) << what << ", after sweep " << k;
                if (backend == Backend::Cpu) {
                    cpu_steps.push_back(now);
                    cpu_states.push_back(states);
                } else {
                    EXPECT_TRUE(now == cpu_steps[k]) << what << ", after sweep " << k;
                    EXPECT_EQ(states, cpu_states[k]) << what << ", after sweep " << k;
                }
            }
        }
    }
}

TEST(Backends, RaysThatShareNoVoxelAreSequentialAtAnyBatchSize) {
    // Each ray has a 20 m cell of space to itself, so batching cannot change what any ray sees.
    std::mt19937_64 rng(8);
    std::uniform_real_distribution<double> u(-1.0, 1.0);
    std::vector<crmap::RayInput> rays;
    crmap::sensors::LidarModel lidar;
    for (int k = 0; k < 500; ++k) {
        crmap::RayInput r;
        r.origin_world = {20.0 * (k % 25), 20.0 * (k / 25), 0.3 * u(rng)};
        Vec3 d{u(rng), u(rng), 0.3 * u(rng)};
        const double n = std::sqrt(d.x * d.x + d.y * d.y + d.z * d.z);
        r.direction_world = {d.x / n, d.y / n, d.z / n};
        const double z = 2.0 + 5.0 * std::fabs(u(rng));
        r.model = lidar.return_model(z, 0.1);
        r.extent_m = lidar.return_extent_m(z, 0.1);
        if (k % 7 == 0) {
            r.model.kind = CRM_RAY_NO_RETURN;
            r.extent_m = 8.0;
        }
        rays.push_back(r);
    }
    auto go = [&](Backend b, std::size_t per_batch) {
        Map map;
        crmap::IntegratorOptions o;
        o.backend = b;
        o.max_rays_per_batch = per_batch;
        crmap::Integrator integ(map, o);
        integ.integrate(rays);
        integ.integrate(rays);  // twice: the second pass sees the first pass's means
        return crmap_test::snapshot(map);
    };
    const auto reference = go(Backend::Sequential, 0);
    for (std::size_t per_batch : {std::size_t(7), std::size_t(100), std::size_t(0)}) {
        EXPECT_TRUE(go(Backend::Cpu, per_batch) == reference) << per_batch;
        if (have_opencl()) {
            EXPECT_TRUE(go(Backend::OpenCL, per_batch) == reference) << per_batch;
        }
    }
}

TEST(Backends, BatchedDiffersFromSequentialWhenRaysShareVoxels) {
    // Batched CRM is an approximation (crm.md §2): the test documents that it is not silently the
    // same computation as sequential CRM once rays overlap.
    const auto sweeps = room_sweeps(2, 180);
    EXPECT_FALSE(run(Backend::Cpu, 0, sweeps) == run(Backend::Sequential, 0, sweeps));
}

// Interleaved batches (the default) are the input-order batches of the call's measurements dealt
// round-robin: of B batches, batch b holds measurements b, b + B, …; a pose-sample group is one
// measurement and stays whole.
TEST(Backends, InterleavedBatchesDealTheMeasurementsRoundRobin) {
    const Sweep sweep = room_sweeps(1, 180).front();
    crmap::sensors::LidarModel lidar;
    std::vector<crmap::RayInput> rays = crmap::sensors::lidar_rays(lidar, PointSpan(sweep.points.data(), sweep.points.size() / 3),
                                                                   sweep.origin, 0.1, nullptr);
    // Every third measurement a pose-sample group of the ray and its successor, half the weight each.
    std::vector<crmap::RayInput> with_groups;
    std::vector<std::size_t> first;  // where each measurement starts
    std::uint32_t group = 1;
    for (std::size_t n = 0; n < rays.size(); ++n) {
        first.push_back(with_groups.size());
        if (n % 3 == 0 && n + 1 < rays.size()) {
            for (std::size_t k : {n, n + 1}) {
                crmap::RayInput r = rays[k];
                r.group = group;
                r.weight = 0.5;
                with_groups.push_back(r);
            }
            ++group;
            ++n;
        } else {
            with_groups.push_back(rays[n]);
        }
    }
    first.push_back(with_groups.size());
    const std::size_t per_batch = 100, batches = (with_groups.size() + per_batch - 1) / per_batch;
    const std::size_t measurements = first.size() - 1;
    std::vector<crmap::RayInput> dealt;
    std::vector<std::size_t> batch_sizes;
    for (std::size_t b = 0; b < batches; ++b) {
        const std::size_t before = dealt.size();
        for (std::size_t m = b; m < measurements; m += batches)
            dealt.insert(dealt.end(), with_groups.begin() + std::ptrdiff_t(first[m]), with_groups.begin() + std::ptrdiff_t(first[m + 1]));
        batch_sizes.push_back(dealt.size() - before);
    }
    ASSERT_EQ(dealt.size(), with_groups.size());
    auto go = [&](const std::vector<crmap::RayInput>& input, bool interleave, bool by_dealt_batches) {
        Map map;
        crmap::IntegratorOptions o;
        o.backend = Backend::Cpu;
        o.max_rays_per_batch = by_dealt_batches ? input.size() : per_batch;  // dealt: each call one batch
        o.interleave_batches = interleave;
        crmap::Integrator integ(map, o);
        if (!by_dealt_batches) {
            integ.integrate(input);
        } else {  // one call per dealt batch, each one batch in input order
            std::size_t at = 0;
            for (std::size_t size : batch_sizes) {
                integ.integrate(std::vector<crmap::RayInput>(input.begin() + std::ptrdiff_t(at), input.begin() + std::ptrdiff_t(at + size)));
                at += size;
            }
        }
        return crmap_test::snapshot(map);
    };
    const auto interleaved = go(with_groups, true, false);
    EXPECT_TRUE(interleaved == go(dealt, false, true));
    EXPECT_FALSE(interleaved == go(with_groups, false, false));  // the order matters once rays share voxels
}

// Interleaved batches stay closer to sequential CRM than batches of neighbouring rays, which all read
// the same means where they cross the same voxels.
TEST(Backends, InterleavedBatchesStayCloserToSequential) {
    const auto sweeps = room_sweeps(3, 360);
    const auto reference = run(Backend::Sequential, 0, sweeps);
    auto drift = [&](bool interleave) {
        Map map;
        crmap::IntegratorOptions o;
        o.backend = Backend::Cpu;
        o.max_rays_per_batch = 256;
        o.interleave_batches = interleave;
        crmap::Integrator integ(map, o);
        for (const Sweep& s : sweeps)
            crmap::sensors::integrate_points(integ, PointSpan(s.points.data(), s.points.size() / 3), s.origin, crmap::sensors::LidarModel{});
        const auto got = crmap_test::snapshot(map);
        EXPECT_EQ(got.index, reference.index);  // the same voxels: traversal does not depend on the order
        double sum = 0.0;
        for (std::size_t k = 0; k < got.mean.size(); ++k) sum += std::fabs(double(got.mean[k]) - reference.mean[k]);
        return sum / double(got.mean.size());
    };
    const double interleaved = drift(true), input_order = drift(false);
    std::printf("mean |Δ mean| against sequential: interleaved %.3g, input order %.3g\n", interleaved, input_order);
    EXPECT_LT(interleaved, input_order);
}

TEST(Backends, NamesAndErrors) {
    EXPECT_EQ(crmap::backend_from_string("cpu"), Backend::Cpu);
    EXPECT_EQ(crmap::to_string(Backend::OpenCL), "opencl");
    EXPECT_THROW(crmap::backend_from_string("gpu"), crmap::ConfigError);
    Map map;
    crmap::IntegratorOptions o;
    o.backend = Backend::OpenCL;
    o.opencl_device = "no-such-device-anywhere";
    EXPECT_THROW(crmap::Integrator(map, o), crmap::BackendError);
    o.backend = Backend::Auto;
    crmap::Integrator fallback(map, o);
    EXPECT_EQ(fallback.backend(), Backend::Cpu);
    // The reason names the device asked for, or says the build has no OpenCL at all.
    const std::string why = fallback.fallback_reason();
    EXPECT_TRUE(why.find(have_opencl() ? "no-such-device-anywhere" : "no OpenCL support") != std::string::npos) << why;
}

// A batch that fails part-way, as on a device error (injected with CRMAP_OPENCL_FAIL_AT), throws and
// leaves the map whole in every device mode: every voxel the map counts is in its index grid, every
// belief is finite and normalised, and integration goes on. new_voxels fails a whole batch on the device
// after its new voxels were made and before their slots were committed (the host's arrays had grown
// for voxels its index never took, or a device copy counted their histograms early); promote fails
// before a page of promotions (with pages of 1,000 records in a device copy, also between a batch's
// pages: histogram indices past the records the host counted).
TEST(Backends, ABatchThatFailsPartWayLeavesTheMapWhole) {
    if (!have_opencl()) GTEST_SKIP() << "no OpenCL device";
    const auto sweeps = room_sweeps(3, 90);
    const crmap_test::ScopedEnv pages("CRMAP_OPENCL_PAGE_RECORDS", "1000");  // promotions that span pages
    for (const DeviceMode& mode : kDeviceModes) {
        const ScopedDeviceMode scoped(mode);
        const bool whole = *mode.copy_map || *mode.pipeline;
        for (const char* point : {"new_voxels:3", "promote:1", "promote:4"}) {
            const bool promote = point[0] == 'p';
            if (!promote && !whole) continue;  // the host makes the voxels of host-staged batches
            const crmap_test::ScopedEnv fail("CRMAP_OPENCL_FAIL_AT", point);
            crmap::MapOptions mo;
            if (!promote) mo.compact_tolerance = 0.0;
            Map map(mo);
            crmap::IntegratorOptions o;
            o.backend = Backend::OpenCL;
            o.max_rays_per_batch = 64;
            crmap::Integrator integ(map, o);
            int failures = 0;
            for (const Sweep& w : sweeps) {
                try {
                    crmap::sensors::integrate_points(integ, PointSpan(w.points.data(), w.points.size() / 3), w.origin,
                                                     crmap::sensors::LidarModel{});
                } catch (const crmap::BackendError&) {
                    ++failures;
                }
            }
            const std::string what = std::string(mode.name) + ", " + point;
            EXPECT_EQ(failures, 1) << what << ": the failure point was not reached";
            std::size_t indexed = 0, bad = 0;
            map.for_each_voxel([&](const crmap::VoxelView& v) {
                ++indexed;
                double sum = 0.0;
                bool ok = std::isfinite(v.mean) && v.mean >= 0.0 && v.mean <= 1.0;
                for (int j = 0; j < map.levels(); ++j) {
                    ok = ok && std::isfinite(v.belief[j]) && v.belief[j] > 0.0f;
                    sum += v.belief[j];
                }
                // float32 masses summed in double: normalised within float rounding over 50 levels.
                if (!ok || std::fabs(sum - 1.0) > 1e-4) ++bad;
            });
            EXPECT_EQ(map.num_voxels(), indexed) << what;
            EXPECT_EQ(bad, 0u) << what;
            EXPECT_GT(indexed, 0u) << what;
        }
    }
}

// Auto takes OpenCL on a GPU, and on a CPU device (PoCL) only when the caller names it: by default the
// cpu backend runs there, saying which device it passed over.
TEST(Backends, AutoLeavesACpuDeviceToTheCpuBackendUnlessItIsNamed) {
    if (!have_opencl()) GTEST_SKIP() << "no OpenCL device (install pocl-opencl-icd)";
    crmap_test::ScopedEnv unnamed("CRMAP_OPENCL_DEVICE", "");
    Map map;
    crmap::IntegratorOptions o;
    o.backend = Backend::OpenCL;
    const std::string device = crmap::Integrator(map, o).device_name();
    o.backend = Backend::Auto;
    crmap::Integrator chosen(map, o);
    if (chosen.backend() == Backend::OpenCL) {
        EXPECT_EQ(chosen.device_name(), device);  // the default device is a GPU or an accelerator
    } else {
        EXPECT_EQ(chosen.backend(), Backend::Cpu);
        EXPECT_NE(chosen.fallback_reason().find(device + ", is a CPU device"), std::string::npos) << chosen.fallback_reason();
        o.opencl_device = device;
        crmap::Integrator named(map, o);
        EXPECT_EQ(named.backend(), Backend::OpenCL);
        EXPECT_EQ(named.device_name(), device);
    }
}

}  // namespace
