// Micro-benchmarks: the ray pass (K1) per voxel step, the belief update (K2) per voxel (also in each
// belief storage, and over beliefs scattered in memory), the DDA per step, and integration of one
// simulated sweep per backend. Items processed are reported so Google Benchmark prints rates (steps/s,
// voxel updates/s, rays/s).
#include <benchmark/benchmark.h>

#include <algorithm>
#include <cmath>
#include <memory>
#include <random>
#include <vector>

#include "crmap/errors.h"
#include "crmap/integrator.h"
#include "crmap/kernels/crm_math.h"
#include "crmap/map.h"
#include "crmap/sensors/lidar.h"
#include "crmap/sensors/scene.h"
#include "crmap/traversal.h"

namespace {

void BM_RayFactors(benchmark::State& state) {
    const int steps = int(state.range(0));
    const auto count = static_cast<std::size_t>(steps);
    std::vector<crm_step> st(count);
    std::vector<float> mean(count);
    std::mt19937 rng(1);
    std::uniform_real_distribution<float> u(0.01f, 0.99f);
    for (int l = 0; l < steps; ++l) {
        st[std::size_t(l)] = crm_step{l, 0.1f * float(l)};
        mean[std::size_t(l)] = u(rng);
    }
    std::vector<double> scratch(2 * count);
    std::vector<crm_factor> out(count);
    crmap::sensors::LidarModel lidar;
    crm_ray ray = lidar.return_model(0.1 * steps * 0.9, 0.1);
    ray.step_count = crm_u32(steps);
    for (auto _ : state) {
        benchmark::DoNotOptimize(crm_ray_factors(ray, st.data(), mean.data(), scratch.data(), out.data()));
        benchmark::ClobberMemory();
    }
    state.SetItemsProcessed(state.iterations() * steps);
}
BENCHMARK(BM_RayFactors)->Arg(100)->Arg(300);

void BM_ApplyFactorAndStats(benchmark::State& state) {
    const int n = int(state.range(0));
    const std::size_t voxels = 4096;  // 800 KB of beliefs at N = 50: cache-resident, compute-bound
    const auto levels = static_cast<std::size_t>(n);
    std::vector<float> level(levels), p(voxels * levels, 1.0f / float(n)), m(voxels), v(voxels);
    for (int j = 0; j < n; ++j) level[std::size_t(j)] = crm_level(j, n);
    std::size_t i = 0;
    int parity = 0;
    for (auto _ : state) {
        float* b = &p[i * std::size_t(n)];
        const crm_factor f = (parity ^= 1) ? crm_factor{-1.0f, 1.0f} : crm_factor{1.0f, 0.2f};
        crm_apply_factor(b, level.data(), n, f);
        crm_belief_stats(b, level.data(), n, &m[i], &v[i]);
        i = (i + 1) % voxels;
    }
    state.SetItemsProcessed(state.iterations());
}
BENCHMARK(BM_ApplyFactorAndStats)->Arg(50)->Arg(101);

void BM_Traversal(benchmark::State& state) {
    std::mt19937_64 rng(2);
    std::normal_distribution<double> g(0.0, 1.0);
    std::vector<crmap::Vec3> dirs(1024);
    for (auto& d : dirs) {
        d = {g(rng), g(rng), g(rng)};
        const double n = std::sqrt(d.x * d.x + d.y * d.y + d.z * d.z);
        d = {d.x / n, d.y / n, d.z / n};
    }
    std::size_t k = 0, steps = 0;
    for (auto _ : state) {
        crmap::traverse_voxels({0.01, 0.02, 0.03}, dirs[k++ % dirs.size()], 10.0, 0.1, [&](const crmap::VoxelIndex& v, double r_m) {
            benchmark::DoNotOptimize(v);
            benchmark::DoNotOptimize(r_m);
            ++steps;
        });
    }
    state.SetItemsProcessed(std::int64_t(steps));
}
BENCHMARK(BM_Traversal);

// K2 with the factors of a batch: four factors per voxel, one renormalisation group.
void BM_UpdateVoxelFourFactors(benchmark::State& state) {
    const int n = 50;
    const std::size_t voxels = 4096;
    std::vector<float> level(50), p(voxels * 50, 1.0f / 50.0f), m(voxels), v(voxels);
    for (int j = 0; j < n; ++j) level[std::size_t(j)] = crm_level(j, n);
    const crm_factor f[4] = {{-1.0f, 1.0f}, {-1.0f, 1.0f}, {1.0f, 0.3f}, {-0.5f, 1.0f}};
    const crm_u32 order[4] = {0, 1, 2, 3};
    std::size_t i = 0;
    for (auto _ : state) {
        crm_update_voxel(&p[i * 50], level.data(), n, f, order, 4, &m[i], &v[i]);
        i = (i + 1) % voxels;
    }
    state.SetItemsProcessed(state.iterations() * 4);
}
BENCHMARK(BM_UpdateVoxelFourFactors);

// The same K2 in each belief storage (0: float32, 1: float16, 2: log8): what the compact modes pay
// for expanding, encoding and decoding per voxel update.
void BM_UpdateVoxelStorage(benchmark::State& state) {
    const int n = 50;
    const std::size_t voxels = 4096;
    std::vector<float> level(50), p(voxels * 50, 1.0f / 50.0f), m(voxels), v(voxels);
    for (int j = 0; j < n; ++j) level[std::size_t(j)] = crm_level(j, n);
    std::vector<crm_u16> f16(voxels * 50);
    std::vector<unsigned char> log8(voxels * 51);
    std::vector<float> table(CRM_LOG8_TABLE);
    crm_log8_table(table.data());
    for (std::size_t i = 0; i < voxels; ++i) {
        crm_encode_f16(&p[i * 50], n, &f16[i * 50]);
        crm_encode_log8(&p[i * 50], n, crm_u32(i), &log8[i * 51]);
    }
    const crm_factor f[4] = {{-1.0f, 1.0f}, {-1.0f, 1.0f}, {1.0f, 0.3f}, {-0.5f, 1.0f}};
    const crm_u32 order[4] = {0, 1, 2, 3};
    const int storage = int(state.range(0));
    std::size_t i = 0;
    for (auto _ : state) {
        if (storage == 0)
            crm_update_voxel(&p[i * 50], level.data(), n, f, order, 4, &m[i], &v[i]);
        else if (storage == 1)
            crm_update_voxel_f16(&f16[i * 50], level.data(), n, f, order, 4, &m[i], nullptr);
        else
            crm_update_voxel_log8(&log8[i * 51], level.data(), n, table.data(), f, order, 4, &m[i], nullptr);
        i = (i + 1) % voxels;
    }
    state.SetItemsProcessed(state.iterations());
    state.SetLabel(storage == 0 ? "float32" : storage == 1 ? "float16" : "log8");
}
BENCHMARK(BM_UpdateVoxelStorage)->Arg(0)->Arg(1)->Arg(2);

// K2 over histograms far larger than the caches (2 M float32 beliefs, 400 MB), one or two factors each
// as in the belief pass, in four visiting orders: 0 in slot order; 1 shuffled; 2 shuffled, prefetching
// each belief 16 visits ahead (the belief pass prefetches six voxels ahead); 3 an eighth of the voxels,
// ascending (a batch's voxels in slot order). What the belief pass pays for memory latency beyond BM_UpdateVoxelStorage/0.
void BM_UpdateVoxelScattered(benchmark::State& state) {
    const int n = 50;
    const std::size_t voxels = std::size_t(2) << 20;
    std::vector<float> level(50), p(voxels * 50, 0.02f), m(voxels);
    for (int j = 0; j < n; ++j) level[std::size_t(j)] = crm_level(j, n);
    const crm_factor f[2] = {{-1.0f, 1.0f}, {0.01f, 0.99f}};
    const crm_u32 order[2] = {0, 1};
    std::vector<std::uint32_t> visit(voxels);
    for (std::size_t i = 0; i < voxels; ++i) visit[i] = std::uint32_t(i);
    const int mode = int(state.range(0));
    std::mt19937 rng(1);
    if (mode >= 1) std::shuffle(visit.begin(), visit.end(), rng);
    std::size_t count = voxels;
    if (mode == 3) {
        count = voxels / 8;
        std::sort(visit.begin(), visit.begin() + std::ptrdiff_t(count));
    }
    constexpr std::size_t kAhead = 16;
    std::size_t i = 0;
    for (auto _ : state) {
        if (mode >= 2 && i + kAhead < count) {
            const char* c = reinterpret_cast<const char*>(&p[std::size_t(visit[i + kAhead]) * 50]);
            for (int o = 0; o < 200; o += 64) __builtin_prefetch(c + o, 1, 3);
            __builtin_prefetch(c + 199, 1, 3);
        }
        const std::size_t v = visit[i];
        crm_update_voxel(&p[v * 50], level.data(), n, f, order, 1 + int(v & 1), &m[v], nullptr);
        i = i + 1 == count ? 0 : i + 1;
    }
    state.SetItemsProcessed(state.iterations());
    const char* labels[] = {"slot order", "shuffled", "shuffled, prefetched", "an eighth, ascending"};
    state.SetLabel(labels[mode]);
}
BENCHMARK(BM_UpdateVoxelScattered)->Arg(0)->Arg(1)->Arg(2)->Arg(3);

// K2 of a compact voxel (the lean tier) with four simple factors: two exact passes, a near-pass and a
// near-identity, small enough that the series bound has room for them over the records' working range;
// the record absorbs them and the mean and error bound of its belief are recomputed.
void BM_UpdateCompactVoxel(benchmark::State& state) {
    crmap::MapOptions mo;
    mo.prior_mean = 0.1;
    mo.compact_tolerance = 1e-2;
    const crmap::Map map(mo);
    const std::size_t voxels = 4096;
    std::vector<crm_compact> records(voxels, crm_compact{});
    std::vector<float> m(voxels);
    const crm_factor f[4] = {{-1.0f, 1.0f}, {-1.0f, 1.0f}, {-0.9998f, 1.0f}, {0.004f, 0.996f}};
    const crm_u32 order[4] = {0, 1, 2, 3};
    std::size_t i = 0;
    for (auto _ : state) {
        int skipped = 0, promote = 0;
        crm_update_compact(&records[i], map.tier_table().data(), map.level_values().data(), 50, f, order, 4, mo.compact_tolerance, &m[i],
                           &skipped, &promote);
        if (promote) state.SkipWithError("the record was promoted: the benchmark's factors left the series bound");
        benchmark::DoNotOptimize(promote);
        if (records[i].passes > 3000.0f) records[i] = crm_compact{};  // keep the records in their working range
        i = (i + 1) % voxels;
    }
    state.SetItemsProcessed(state.iterations());
}
BENCHMARK(BM_UpdateCompactVoxel);

// The statistics (mean and error bound) of compact records, one at a time (crm_compact_belief, as a
// GPU's work-item and the queries take them) and CRM_COMPACT_BATCH at a time (crm_compact_stats16, as
// the host's belief pass and a CPU device's do), per record: 1,024 records of 40–440 passes, near-identities and pass-throughs, and
// up to two lines (range(0)), in cache.
std::vector<crm_compact> stats_records(int lines) {
    std::vector<crm_compact> records(1024);
    for (std::size_t i = 0; i < records.size(); ++i) {
        crm_compact& c = records[i];
        c = crm_compact{};
        c.passes = float(40 + i % 400);
        c.tilt1 = 0.01f;
        c.tilt2 = 1e-5f;
        c.odds1 = 0.001f * c.passes;
        c.odds2 = 1e-4f;
        c.odds3 = 1e-6f;
        if (lines > 0) c.line[0] = -0.3f;
        if (lines > 1) c.line[1] = 0.2f;
    }
    return records;
}
void BM_CompactStatsOneAtATime(benchmark::State& state) {
    crmap::MapOptions mo;
    const crmap::Map map(mo);
    const auto records = stats_records(int(state.range(0)));
    std::vector<float> p(std::size_t(map.levels()));
    std::size_t i = 0;
    for (auto _ : state) {
        float mean;
        double bound;
        crm_compact_belief(records[i], map.tier_table().data(), map.level_values().data(), map.levels(), mo.compact_tolerance, p.data(),
                           &mean, &bound);
        benchmark::DoNotOptimize(mean);
        benchmark::DoNotOptimize(bound);
        i = (i + 1) % records.size();
    }
    state.SetItemsProcessed(state.iterations());
}
BENCHMARK(BM_CompactStatsOneAtATime)->Arg(0)->Arg(2);
void BM_CompactStatsTogether(benchmark::State& state) {
    crmap::MapOptions mo;
    const crmap::Map map(mo);
    const auto records = stats_records(int(state.range(0)));
    std::size_t i = 0;
    for (auto _ : state) {
        float mean[CRM_COMPACT_BATCH];
        double bound[CRM_COMPACT_BATCH];
        crm_compact_stats16(&records[i], CRM_COMPACT_BATCH, map.tier_table().data(), map.level_values().data(), map.levels(), mo.compact_tolerance, mean,
                           nullptr, bound, nullptr);
        benchmark::DoNotOptimize(mean);
        benchmark::DoNotOptimize(bound);
        i = (i + CRM_COMPACT_BATCH) % records.size();
    }
    state.SetItemsProcessed(CRM_COMPACT_BATCH * state.iterations());
}
BENCHMARK(BM_CompactStatsTogether)->Arg(0)->Arg(2);

// Integration of one simulated 5,760-ray sweep per backend (0: sequential, 1: cpu, 2: opencl),
// rays per second.
void BM_Sweep(benchmark::State& state) {
    const crmap::Backend backends[] = {crmap::Backend::Sequential, crmap::Backend::Cpu, crmap::Backend::OpenCL};
    const auto scene = crmap::sensors::Scene::box_room_with_pillar();
    crmap::sensors::SimulatedLidar sim;
    const crmap::Vec3 o{0.0, -1.0, 1.2};
    const auto pts = sim.scan(scene, o, 1);
    crmap::sensors::LidarModel lidar;
    crmap::Map map;
    crmap::IntegratorOptions io;
    io.backend = backends[state.range(0)];
    std::unique_ptr<crmap::Integrator> integ;
    try {
        integ = std::make_unique<crmap::Integrator>(map, io);
    } catch (const crmap::BackendError& e) {
        state.SkipWithError(e.what());
        return;
    }
    std::size_t rays = 0;
    for (auto _ : state) rays += crmap::sensors::integrate_points(*integ, crmap::PointSpan(pts.data(), pts.size() / 3), o, lidar).rays;
    state.SetItemsProcessed(std::int64_t(rays));
    state.SetLabel(crmap::to_string(io.backend));
}
BENCHMARK(BM_Sweep)->Arg(0)->Arg(1)->Arg(2)->Unit(benchmark::kMillisecond)->UseRealTime();

}  // namespace

BENCHMARK_MAIN();
