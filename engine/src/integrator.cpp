#include "crmap/integrator.h"

#include <chrono>
#include <cmath>
#include <cstdlib>
#include <sstream>

#include "crmap/errors.h"
#include "crmap/traversal.h"
#include "map_impl.h"
#include "opencl_backend.h"
#include "pipeline.h"

#include <algorithm>
#include <unordered_set>

namespace crmap {

IntegrationStats& IntegrationStats::operator+=(const IntegrationStats& o) {
    rays += o.rays;
    returns += o.returns;
    no_returns += o.no_returns;
    points_skipped += o.points_skipped;
    voxel_updates += o.voxel_updates;
    updates_skipped += o.updates_skipped;
    voxels_created += o.voxels_created;
    voxels_touched += o.voxels_touched;
    measurements += o.measurements;
    seconds += o.seconds;
    traverse_s += o.traverse_s;
    allocate_s += o.allocate_s;
    bucket_s += o.bucket_s;
    ray_pass_s += o.ray_pass_s;
    belief_pass_s += o.belief_pass_s;
    device_bytes_in += o.device_bytes_in;
    device_bytes_out += o.device_bytes_out;
    return *this;
}

Backend backend_from_string(const std::string& name) {
    if (name == "sequential") return Backend::Sequential;
    if (name == "cpu") return Backend::Cpu;
    if (name == "opencl") return Backend::OpenCL;
    if (name == "auto") return Backend::Auto;
    throw ConfigError("backend: unknown name '" + name + "' (known: sequential, cpu, opencl, auto)");
}

std::string to_string(Backend backend) {
    switch (backend) {
        case Backend::Sequential:
            return "sequential";
        case Backend::Cpu:
            return "cpu";
        case Backend::OpenCL:
            return "opencl";
        case Backend::Auto:
            return "auto";
    }
    return "unknown";
}

Integrator::Integrator(Map& map, IntegratorOptions options)
    : map_(map),
      options_(std::move(options)),
      batch_(std::make_unique<detail::Batch>()),
      frame_(std::make_unique<detail::FrameEvidence>()) {
    if (options_.backend != Backend::Sequential && options_.backend != Backend::Cpu && options_.backend != Backend::OpenCL &&
        options_.backend != Backend::Auto)
        throw ConfigError("IntegratorOptions::backend: " + std::to_string(int(options_.backend)) + " is not a Backend");
    if (options_.pose_samples != SampleCombination::Marginal && options_.pose_samples != SampleCombination::Tempered)
        throw ConfigError("IntegratorOptions::pose_samples: " + std::to_string(int(options_.pose_samples)) + " is not a SampleCombination");
    backend_ = options_.backend;
    if (backend_ == Backend::OpenCL) {
        opencl_ = std::make_unique<detail::OpenClBackend>(options_.opencl_device, map_.levels());
    } else if (backend_ == Backend::Auto) {
        // A GPU (or another accelerator), or a device the caller named; a CPU device found by default
        // is left to the cpu backend, which runs faster on the same cores (docs/performance.md).
        const char* env = std::getenv("CRMAP_OPENCL_DEVICE");
        const bool named = !options_.opencl_device.empty() || (env && *env);
        backend_ = Backend::Cpu;
        try {
            const detail::OpenClBackend::Probe device = detail::OpenClBackend::probe(options_.opencl_device);
            if (device.cpu && !named) {
                fallback_reason_ = "auto: no OpenCL GPU; the first OpenCL device, " + device.name +
                                   ", is a CPU device, where the cpu backend is faster (name it, or ask for "
                                   "backend opencl, to use it)";
            } else {
                opencl_ = std::make_unique<detail::OpenClBackend>(options_.opencl_device, map_.levels());
                backend_ = Backend::OpenCL;
            }
        } catch (const BackendError& e) {
            fallback_reason_ = e.what();
        }
    }
}

Integrator::~Integrator() = default;

std::string Integrator::device_name() const { return opencl_ ? opencl_->device_name() : std::string(); }
std::size_t Integrator::device_memory_bytes() const { return opencl_ ? opencl_->memory_bytes() : 0; }

namespace {

void validate_ray(const RayInput& ray, std::size_t n, double voxel_size_m) {
    auto fail = [&](const std::string& what) {
        std::ostringstream msg;
        msg << "rays[" << n << "]: " << what;
        throw ConfigError(msg.str());
    };
    const Vec3& o = ray.origin_world;
    const double inv = 1.0 / voxel_size_m;
    for (double c : {o.x, o.y, o.z})
        if (!(std::fabs(detail::shifted_index_coordinate(c, inv)) < detail::kMaxIndex))
            fail("origin_world is not finite or outside the map's index range");
    const Vec3& d = ray.direction_world;
    const double norm2 = d.x * d.x + d.y * d.y + d.z * d.z;
    if (!(std::fabs(norm2 - 1.0) <= 2e-6)) fail("direction_world is not a unit vector");
    if (!(ray.extent_m >= 0.0 && std::isfinite(ray.extent_m))) fail("extent_m is not finite and >= 0");
    for (double c : {o.x + d.x * ray.extent_m, o.y + d.y * ray.extent_m, o.z + d.z * ray.extent_m})
        if (!(std::fabs(detail::shifted_index_coordinate(c, inv)) < detail::kMaxIndex))
            fail("the ray leaves the map's index range");
    if (ray.group != 0 && !(std::isfinite(ray.weight) && ray.weight > 0.0)) fail("weight of a pose sample is not finite and > 0");
    const crm_ray& m = ray.model;
    if (m.kind == CRM_RAY_NO_RETURN) return;
    if (m.kind != CRM_RAY_RANGE && m.kind != CRM_RAY_DISPARITY) fail("model.kind is not a known ray kind");
    if (!(std::isfinite(m.z) && m.z >= 0.0)) fail("model.z is not a finite, non-negative measurement");
    if (m.kind == CRM_RAY_DISPARITY && !(std::isfinite(m.focal_baseline) && m.focal_baseline > 0.0))
        fail("model.focal_baseline is not finite and > 0");
    if (!(std::isfinite(m.inv_two_var) && m.inv_two_var > 0.0)) fail("model.inv_two_var is not finite and > 0");
    if (!(std::isfinite(m.gauss_scale) && m.gauss_scale >= 0.0)) fail("model.gauss_scale is not finite and >= 0");
    if (!(std::isfinite(m.spurious) && m.spurious > 0.0)) fail("model.spurious is not finite and > 0");
}

using detail::CoordHash;

// The voxel budget (MapOptions::max_voxels) is checked for the whole call before anything changes:
// cheaply when even every step creating a voxel would fit, else by counting the distinct new voxels. The
// count stops as soon as they exceed the room left, and a ray that alone crosses more voxels than the
// budget is refused before any traversal: the check holds at most the budget's voxels in memory, and
// takes no longer than the call's own traversal (rays through voxels the map holds are walked uncounted).
void check_budget(const detail::MapImpl& impl, const std::vector<RayInput>& rays) {
    const std::size_t budget = impl.options.max_voxels;
    if (budget == 0) return;
    impl.sync_host();  // the index and size as the device left them
    const std::size_t have = impl.size();
    const double inv = 1.0 / impl.options.voxel_size_m;
    double bound = 0.0;
    for (std::size_t n = 0; n < rays.size(); ++n) {
        // A voxel's diagonal is s·√3, so a segment of extent L crosses at least L / (s·√3) distinct voxels.
        const double crossed = std::floor(rays[n].extent_m * inv / std::sqrt(3.0));
        if (crossed > double(budget)) {
            std::ostringstream why;
            why << "and rays[" << n << "] alone (extent " << rays[n].extent_m << " m) crosses at least "
                << std::size_t(std::fmin(crossed, 1e18)) << " voxels";
            impl.budget_exceeded(why.str());
        }
        bound += 3.0 * (rays[n].extent_m * inv + 2.0);
    }
    if (double(have) + bound <= double(budget)) return;
    const std::size_t room = budget > have ? budget - have : 0;
    std::unordered_set<openvdb::Coord, CoordHash> fresh;
    auto acc = impl.index->getConstUnsafeAccessor();
    for (const RayInput& r : rays)
        traverse_voxels(r.origin_world, r.direction_world, r.extent_m, impl.options.voxel_size_m, [&](const VoxelIndex& v, double) {
            const openvdb::Coord c(v.i, v.j, v.k);
            if (acc.isValueOn(c) || !fresh.insert(c).second || fresh.size() <= room) return;
            impl.budget_exceeded("the map holds " + std::to_string(have) + " and this call would add more than " + std::to_string(room));
        });
    impl.check_room(fresh.size(), "this call");
}

// Splits a call's rays into batches of up to per_batch rays, a pose-sample group (consecutive rays of one
// nonzero group) never split, and returns where each batch starts, with rays.size() last. In input order
// each batch is the next run of measurements, extended to the end of a group. Interleaved, the call's
// measurements are dealt round-robin into B = ⌈rays / per_batch⌉ batches (batch b takes measurements b,
// b + B, …), and `out` receives the rays in that order; it stays empty when the order is the input's.
std::vector<std::size_t> batch_layout(const std::vector<RayInput>& rays, std::size_t per_batch, bool interleave,
                                      std::vector<RayInput>& out) {
    std::vector<std::size_t> begin{0};
    const std::size_t n = rays.size();
    auto measurement_end = [&](std::size_t at) {
        std::size_t end = at + 1;
        while (end < n && rays[end].group != 0 && rays[end].group == rays[end - 1].group) ++end;
        return end;
    };
    const std::size_t batches = (n + per_batch - 1) / per_batch;
    if (!interleave || batches <= 1) {
        for (std::size_t at = 0; at < n;) {
            std::size_t end = std::min(n, at + per_batch);
            if (end < n && rays[end].group != 0 && rays[end].group == rays[end - 1].group) end = measurement_end(end - 1);
            begin.push_back(at = end);
        }
        return begin;
    }
    std::vector<std::size_t> first;  // the first ray of each measurement
    for (std::size_t at = 0; at < n; at = measurement_end(at)) first.push_back(at);
    first.push_back(n);
    const std::size_t measurements = first.size() - 1;
    out.reserve(n);
    for (std::size_t b = 0; b < std::min(batches, measurements); ++b) {
        for (std::size_t m = b; m < measurements; m += batches)
            out.insert(out.end(), rays.begin() + std::ptrdiff_t(first[m]), rays.begin() + std::ptrdiff_t(first[m + 1]));
        begin.push_back(out.size());
    }
    return begin;
}

}  // namespace

void Integrator::set_factor_sink(FactorSink sink) { sink_ = std::move(sink); }

void Integrator::report_factors(const detail::Batch& batch) {
    // Skip markers (b < 0) carry no update: the steps whose ray's evidence vanished and the steps of a
    // pose-marginalised measurement whose voxel's update sits on another step.
    sink_buffer_.clear();
    for (std::size_t k = 0; k < batch.num_steps(); ++k) {
        const crm_factor f = batch.factors[k];
        if (f.b < 0.0f) continue;
        const openvdb::Coord& c = batch.keys[k];
        sink_buffer_.push_back({{c.x(), c.y(), c.z()}, f});
    }
    if (!sink_buffer_.empty()) sink_(sink_buffer_.data(), sink_buffer_.size());
}

void Integrator::match_map_levels() {
    // Built before the old one goes: if the device refuses, this integrator stays as it was and the
    // error propagates (at every call until a build succeeds), never a silent fall back to the host.
    if (opencl_ && opencl_->levels() != map_.levels())
        opencl_ = std::make_unique<detail::OpenClBackend>(options_.opencl_device, map_.levels());
}

IntegrationStats Integrator::apply_factors(const AppliedFactor* factors, std::size_t count) {
    const auto t0 = std::chrono::steady_clock::now();
    match_map_levels();
    auto& impl = detail::MapAccess::impl(map_);
    for (std::size_t n = 0; n < count; ++n) {
        const crm_factor f = factors[n].factor;
        const VoxelIndex& v = factors[n].voxel;
        const bool ok = std::isfinite(f.a) && std::isfinite(f.b) && f.b >= 0.0f && f.a + f.b >= 0.0f &&
                        std::max(f.a + f.b, f.b) > 0.0f;
        if (!ok)
            throw ConfigError("apply_factors: factor " + std::to_string(n) + " (a = " + std::to_string(f.a) +
                              ", b = " + std::to_string(f.b) + ") is not a valid linear factor");
        for (std::int32_t x : {v.i, v.j, v.k})
            if (!(std::abs(double(x)) < detail::kMaxIndex))
                throw ConfigError("apply_factors: voxel of factor " + std::to_string(n) + " is outside the index range");
    }
    IntegrationStats stats;
    if (count == 0) return stats;
    impl.sync_host();  // the host's index as the device left it
    detail::Batch& b = *batch_;
    b.rays.clear();
    b.keys.resize(count);
    b.steps.resize(count);
    {
        auto acc = impl.index->getConstUnsafeAccessor();
        std::unordered_set<openvdb::Coord, CoordHash> fresh;
        b.fresh.clear();
        for (std::size_t n = 0; n < count; ++n) {
            const VoxelIndex& v = factors[n].voxel;
            b.keys[n] = openvdb::Coord(v.i, v.j, v.k);
            b.steps[n] = crm_step{acc.getValue(b.keys[n]), 0.0f};
            if (b.steps[n].slot < 0) {
                fresh.insert(b.keys[n]);
                b.fresh.push_back(crm_u32(n));
            }
        }
        impl.check_room(fresh.size(), "these factors");
    }
    detail::BatchCounts counts;
    detail::allocate_new_voxels(impl, b, counts, true);
    detail::bucket_by_voxel(b, true);
    for (std::size_t n = 0; n < count; ++n) b.factors[n] = factors[n].factor;
    b.none_steps = 0;
    if (opencl_) {
        opencl_->apply(impl, b, counts);
    } else {
        impl.release_device();
        detail::belief_pass_host(impl, b, true, counts);
    }
    stats.voxel_updates = counts.voxel_updates;
    stats.updates_skipped = counts.updates_skipped;
    stats.voxels_created = counts.voxels_created;
    stats.voxels_touched = b.num_voxels();
    stats.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    return stats;
}

IntegrationStats Integrator::integrate(const std::vector<RayInput>& rays, bool report_to_sink) {
    const auto t0 = std::chrono::steady_clock::now();
    match_map_levels();
    const detail::OpenClBackend::Transfers moved_before = opencl_ ? opencl_->transfers() : detail::OpenClBackend::Transfers{};
    auto& impl = detail::MapAccess::impl(map_);
    for (std::size_t n = 0; n < rays.size(); ++n) validate_ray(rays[n], n, impl.options.voxel_size_m);
    // A pose-sample group's weights are a distribution over the poses: they sum to 1 (to the rounding
    // of a sum of doubles; 1e-9 is far above it and far below any weight that matters).
    for (std::size_t n = 0; n < rays.size();) {
        std::size_t end = n + 1;
        double sum = rays[n].weight;
        if (rays[n].group != 0)
            for (; end < rays.size() && rays[end].group == rays[n].group; ++end) sum += rays[end].weight;
        if (rays[n].group != 0 && !(std::fabs(sum - 1.0) <= 1e-9))
            throw ConfigError("rays[" + std::to_string(n) + ".." + std::to_string(end - 1) + "]: the weights of pose-sample group " +
                              std::to_string(rays[n].group) + " sum to " + std::to_string(sum) + ", not 1");
        n = end;
    }
    check_budget(impl, rays);

    IntegrationStats stats;
    for (std::size_t n = 0; n < rays.size(); ++n) {
        const RayInput& r = rays[n];
        (r.model.kind == CRM_RAY_NO_RETURN ? stats.no_returns : stats.returns)++;
        stats.measurements += (r.group == 0 || n == 0 || rays[n - 1].group != r.group) ? 1 : 0;
    }
    stats.rays = rays.size();

    const bool sequential = backend_ == Backend::Sequential;
    // The sequential backend integrates one measurement (a ray or a pose-sample group) at a time.
    const std::size_t per_batch =
        sequential ? 1 : (options_.max_rays_per_batch ? options_.max_rays_per_batch : kDefaultMaxRaysPerBatch);
    // The rays in batch order and where each batch starts (IntegratorOptions::interleave_batches).
    std::vector<RayInput> interleaved;
    const std::vector<std::size_t> batch_begin = batch_layout(rays, per_batch, options_.interleave_batches && !sequential, interleaved);
    const RayInput* ordered = interleaved.empty() ? rays.data() : interleaved.data();
    detail::Batch& batch = *batch_;
    detail::BatchCounts counts;
    auto lap = [last = std::chrono::steady_clock::now()](double& into) mutable {
        const auto now = std::chrono::steady_clock::now();
        into += std::chrono::duration<double>(now - last).count();
        last = now;
    };
    // Frame evidence: every batch's ray pass is gathered per voxel, and the frame's factors are applied
    // once after the last batch.
    const std::uint32_t frame_rays = options_.frame_evidence_rays;
    detail::FrameEvidence& frame = *frame_;
    frame.clear();
    for (std::size_t k = 0; k + 1 < batch_begin.size(); ++k) {
        const std::size_t begin = batch_begin[k], count = batch_begin[k + 1] - begin;
        // A device that takes whole batches of independent rays (a GPU): the host sends the rays and reads
        // counters back. Pose-sample groups, frame evidence and a factor sink take the host's stages.
        const bool groups = std::any_of(ordered + begin, ordered + begin + count, [](const RayInput& r) { return r.group != 0; });
        if (opencl_ && opencl_->whole_batches() && frame_rays == 0 && !groups && !(report_to_sink && sink_)) {
            detail::OpenClBackend::PipelineStats device;
            if (opencl_->run_rays(impl, ordered + begin, count, counts, device)) {
                stats.traverse_s += device.traverse_s;
                stats.allocate_s += device.allocate_s;
                stats.bucket_s += device.bucket_s;
                stats.ray_pass_s += device.ray_pass_s;
                stats.belief_pass_s += device.belief_pass_s;
                stats.voxels_touched += device.voxels_touched;
                double device_batch_s = 0.0;  // timed by stage above
                lap(device_batch_s);
                continue;
            }
        }
        impl.sync_host();  // the host's stages read its index
        detail::traverse_batch(impl, ordered + begin, count, !sequential, batch);
        lap(stats.traverse_s);
        detail::allocate_new_voxels(impl, batch, counts, !sequential);
        lap(stats.allocate_s);
        detail::bucket_by_voxel(batch, !sequential);
        lap(stats.bucket_s);
        if (frame_rays > 0) {
            // The frame's evidence is gathered and applied on the host, from the host's means.
            impl.release_device();
            if (opencl_ && !detail::has_groups(batch))
                opencl_->ray_pass(impl, batch);
            else
                detail::ray_pass_host(impl, batch, !sequential, options_.pose_samples);
            counts.updates_skipped += detail::gather_frame_evidence(impl, batch, frame, !sequential);
            lap(stats.ray_pass_s);
            continue;
        }
        stats.voxels_touched += batch.num_voxels();
        // Pose-sample groups are combined on the host (crm_ray_slopes); their batches run K2 on the host
        // too, with the same functions as the opencl kernels.
        double device_k1_s = 0.0;
        if (opencl_ && !detail::has_groups(batch)) {
            device_k1_s = opencl_->run(impl, batch, counts, report_to_sink && bool(sink_));
        } else {
            impl.release_device();
            detail::ray_pass_host(impl, batch, !sequential, options_.pose_samples);
            lap(stats.ray_pass_s);
            detail::belief_pass_host(impl, batch, !sequential, counts);
        }
        lap(stats.belief_pass_s);
        // opencl runs K1 and K2 in one device call: K1's share, from the device's timestamps, apart.
        stats.belief_pass_s -= device_k1_s;
        stats.ray_pass_s += device_k1_s;
        if (report_to_sink && sink_) report_factors(batch);
    }
    if (frame_rays > 0 && frame.size() > 0) {
        detail::frame_evidence_batch(frame, frame_rays, batch, !sequential);
        stats.voxels_touched += batch.num_voxels();
        detail::belief_pass_host(impl, batch, !sequential, counts);
        frame.clear();
        lap(stats.belief_pass_s);
        if (report_to_sink && sink_) report_factors(batch);
    }
    stats.voxel_updates = counts.voxel_updates;
    stats.updates_skipped = counts.updates_skipped;
    stats.voxels_created = counts.voxels_created;
    if (opencl_) {
        const detail::OpenClBackend::Transfers moved = opencl_->transfers();
        stats.device_bytes_in = std::size_t(moved.to_device - moved_before.to_device);
        stats.device_bytes_out = std::size_t(moved.from_device - moved_before.from_device);
    }
    stats.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    return stats;
}

}  // namespace crmap
