// Ray integration: turns rays with their forward model into belief updates (crm.md §2–§4).
//
// An Integrator owns its parameters and backend and takes the map by reference. The sensors layer
// (crmap/sensors/...) turns points, scans and images into RayInput values; this layer only knows
// rays, voxels and the math of crmap/kernels/crm_math.h.
#pragma once

#include <cstddef>
#include <cstdint>
#include <functional>
#include <memory>
#include <string>
#include <vector>

#include "crmap/geometry.h"
#include "crmap/kernels/crm_types.h"
#include "crmap/map.h"

namespace crmap {

/// Compute backends (crm.md §2, architecture.md):
///  - Sequential: the reference, exact sequential CRM: one ray at a time, each applied to the map the
///    previous ray left; one thread. With frame evidence (IntegratorOptions::frame_evidence_rays) the
///    unit is the frame: its rays one at a time, the frame's evidence applied once they are all done.
///  - Cpu: batched CRM on all cores (TBB): every factor of a batch is computed from the means before
///    the batch, then each voxel multiplies its factors in ray order. A batch of one ray is
///    sequential CRM bit for bit.
///  - OpenCL: the same batched pipeline with K1 and K2 compiled by the OpenCL driver from the same
///    header; bit-identical to Cpu. A batch sends rays, steps and their grouping and reads back
///    counters; no belief crosses. On a device that shares the host's memory (PoCL, an integrated GPU)
///    the kernels work on the map's own arrays. On a device with its own memory the map's beliefs,
///    compact records and cached statistics stay there between batches (taking the map's memory a
///    second time, on the device); the host's copy is brought up to date when something reads the map
///    (a query, iteration, save, copy) and handed back whole when the host changes the map
///    (Map::set_belief, an integrator of another backend on the same map, pose-sample groups, frame
///    evidence), after which the next device batch uploads it again.
///  - Auto: OpenCL on a GPU or another accelerator, or on the device IntegratorOptions::opencl_device or
///    $CRMAP_OPENCL_DEVICE names; else Cpu, which on a CPU device (PoCL) runs faster than OpenCL on the
///    same cores (docs/performance.md). Integrator::backend() tells which, fallback_reason() why.
enum class Backend { Sequential, Cpu, OpenCL, Auto };

/// "sequential", "cpu", "opencl", "auto" → Backend. Throws ConfigError listing the known names.
Backend backend_from_string(const std::string& name);
std::string to_string(Backend backend);

/// Default cap on rays per batch, chosen with IntegratorOptions::interleave_batches from `crmap
/// divergence` on the HKU keyframes at 0.1 m and `crmap eval real` (docs/performance.md, "Batched
/// against sequential CRM"): interleaved batches of 2,048 rays drift from sequential CRM as little as
/// the former 1,024 in input order, visit 8 % more voxels, and on dense depth images keep the held-out
/// ray consistency of interleaved batches of 1,024 (Middlebury 0.50, TUM 0.58).
constexpr std::size_t kDefaultMaxRaysPerBatch = 2048;

/// How the pose samples of one measurement combine (RayInput::group; pose uncertainty).
enum class SampleCombination {
    /// The exact marginal over the samples: Σ_j ω_j p(z | m, pose j), one linear factor per voxel.
    Marginal,
    /// The cheap approximation: each sample's normalised factor raised to ω_j (to first order).
    Tempered,
};

struct IntegratorOptions {
    Backend backend = Backend::Sequential;
    SampleCombination pose_samples = SampleCombination::Marginal;
    /// Rays per batch for the batched backends (Cpu, OpenCL); 0 means kDefaultMaxRaysPerBatch. The
    /// sequential backend always integrates one ray at a time.
    std::size_t max_rays_per_batch = 0;
    /// How the batched backends split one integrate() call (one frame) into batches. Batched CRM computes
    /// every factor of a batch from the means before it (crm.md §2), so neighbouring rays of one batch,
    /// which cross the same voxels, do not see each other's evidence.
    ///  - true: interleaved across the frame: of B batches, batch b holds the frame's measurements b,
    ///    b + B, b + 2B, … (a pose-sample group is one measurement, never split). Each batch is a sparse
    ///    sample of the whole frame and later batches see what earlier ones established, as sequential
    ///    CRM's later rays do.
    ///  - false: consecutive runs of max_rays_per_batch rays, in input order.
    /// Default true: at the same batch size interleaved batches stay closer to sequential CRM (HKU at
    /// 0.1 m: a third to two thirds fewer voxels whose state differs), and on dense depth images they
    /// raise held-out ray consistency from 0.21 to 0.50 (Middlebury) and from 0.38 to 0.59 (TUM), for
    /// more voxel visits per frame (docs/performance.md, "Batched against sequential CRM"). One ray per
    /// batch, or a frame that fits one batch, is the same either way; the sequential backend ignores it.
    bool interleave_batches = true;
    /// Frame evidence: how much one frame (the rays of one integrate() call: one scan, one image) may
    /// say about one voxel (crm.md §2, "Correlated rays"). The rays of a frame share their errors (one
    /// pose, one stereo matcher), and at fine voxels tens of them reach the same voxel.
    ///  - 0: every ray is independent evidence, as in the papers; factors are applied batch by batch.
    ///  - u ≥ 1: the n measurements of a frame that reach a voxel count as one measurement of it, "one of
    ///    them, which one unknown": their factors, each divided by its evidence under the belief before the
    ///    frame, are averaged (crm_frame_factor), and the mean is applied min(n, u) times once the frame's
    ///    ray pass is done. Every factor of the frame is computed from the means before the frame, so the
    ///    frame is also the unit of the sequential backend. With u = 1 the belief after a frame is the mean
    ///    of the beliefs each of its rays alone would have given.
    /// Default 0: u ≥ 1 lowered held-out ray consistency on HKU, TUM and Middlebury (docs/evaluation.md,
    /// "Frame evidence").
    std::uint32_t frame_evidence_rays = 0;
    /// OpenCL device: "" picks $CRMAP_OPENCL_DEVICE, else the first GPU with cl_khr_fp64 (which the
    /// backend needs), else the first GPU, else the first device. A value
    /// is "P:D" (platform and device indices) or a case-insensitive substring of "platform / device".
    std::string opencl_device;
};

/// One ray as the sensors layer forms it: where it starts, where it points, how far to walk, and
/// its measurement with the sensor's forward model (crm_ray's kind, z and σ terms; the step fields
/// are filled by the integrator).
struct RayInput {
    Vec3 origin_world;
    Vec3 direction_world;  ///< unit length (±1e-6)
    double extent_m = 0.0; ///< traverse the voxels crossed by [0, extent_m] along the ray (crm.md §4)
    crm_ray model{};
    /// 0: an independent ray. Otherwise consecutive rays with the same group are the pose samples of
    /// one measurement, combined per IntegratorOptions::pose_samples into one update per voxel.
    std::uint32_t group = 0;
    /// The sample's weight ω_j within its group (> 0; a group's weights sum to 1 within 1e-9, else
    /// integrate() throws ConfigError).
    double weight = 1.0;
};

/// What one call did. Counts add up over calls with +=.
struct IntegrationStats {
    std::size_t rays = 0;             ///< rays integrated (returns + no-returns)
    std::size_t returns = 0;          ///< rays with a return inside the sensor's range
    std::size_t no_returns = 0;       ///< rays that carved free space only
    std::size_t points_skipped = 0;   ///< input points not integrated (non-finite, at the origin)
    std::size_t voxel_updates = 0;    ///< factors applied to beliefs
    std::size_t updates_skipped = 0;  ///< factors skipped because an evidence sum vanished (crm.md §4)
    std::size_t voxels_created = 0;   ///< voxels allocated with the prior
    std::size_t voxels_touched = 0;   ///< Σ over batches of distinct voxels updated (K2 work items)
    std::size_t measurements = 0;     ///< independent rays plus pose-sample groups
    double seconds = 0.0;             ///< wall time of the call
    /// Wall time by pipeline stage (architecture.md): voxel traversal, voxel allocation, grouping of
    /// steps by voxel, the ray pass K1 and the belief pass K2. For opencl, ray_pass_s is the time the
    /// device ran K1, from its profiling timestamps, and belief_pass_s the rest of the device call,
    /// transfers included; where the device keeps a copy of the map and runs whole batches, the first
    /// three are the device's stages too, each waited for.
    double traverse_s = 0.0, allocate_s = 0.0, bucket_s = 0.0, ray_pass_s = 0.0, belief_pass_s = 0.0;
    /// Bytes the opencl backend moved between host and device in the call (every buffer filled or read
    /// back through a mapping; 0 on the host backends). On a discrete GPU these cross the bus.
    std::size_t device_bytes_in = 0, device_bytes_out = 0;

    IntegrationStats& operator+=(const IntegrationStats& o);
};

/// One factor applied to one voxel: f(m) ∝ a·m + b (crm.md §2 step 5; a + b ≥ 0, b ≥ 0, not both 0).
struct AppliedFactor {
    VoxelIndex voxel;
    crm_factor factor;
};

/// Receives the factors an integration applied, one call per batch, in the batch's ray order (with frame
/// evidence: one call per frame, each voxel's frame factor as often as it was applied): the
/// evidence of this integrator's own rays, for a delta encoder (map sharing). Called on the thread that
/// called integrate(), after the batch's beliefs were updated. Integrator::apply_factors never calls it,
/// so evidence received from other robots is never passed on as one's own.
using FactorSink = std::function<void(const AppliedFactor* factors, std::size_t count)>;

namespace detail {
class OpenClBackend;
struct Batch;
struct FrameEvidence;
}

class Integrator {
public:
    /// Binds to `map`, which must outlive the integrator (with the opencl backend the destructor copies
    /// the device's updates back into the map). Throws ConfigError on bad options and
    /// BackendError if Backend::OpenCL was asked for and no usable OpenCL device exists (Auto then
    /// falls back to Cpu, and fallback_reason() says why).
    explicit Integrator(Map& map, IntegratorOptions options = IntegratorOptions{});
    ~Integrator();
    Integrator(const Integrator&) = delete;
    Integrator& operator=(const Integrator&) = delete;

    const IntegratorOptions& options() const { return options_; }
    Map& map() { return map_; }
    /// The backend that runs (Auto resolved).
    Backend backend() const { return backend_; }
    /// Why Auto did not pick OpenCL ("" otherwise).
    const std::string& fallback_reason() const { return fallback_reason_; }
    /// The OpenCL platform and device in use ("" for host backends).
    std::string device_name() const;
    /// Bytes the opencl backend holds in OpenCL buffers of its own, beside the map's memory
    /// (Map::memory_usage): on a device with its own memory the map's copy there; on every device the
    /// device index of the voxels (whole batches on the device), the largest batch's scratch and the
    /// tables. Buffers over the map's own host memory (in place) are not counted. 0 for host backends.
    std::size_t device_memory_bytes() const;

    /// Integrates `rays` in order. Every ray is validated first (finite origin inside the index
    /// range, unit direction, finite non-negative extent, a known kind with finite positive model
    /// terms); on any invalid ray a ConfigError naming it is thrown and the map is not changed.
    /// `report_to_sink` false keeps these rays' factors from the factor sink: for rays that are not this
    /// robot's own evidence (a teammate's scan).
    IntegrationStats integrate(const std::vector<RayInput>& rays, bool report_to_sink = true);

    /// Sets (or, with an empty function, clears) the sink that integrate() reports its factors to.
    /// With the opencl backend the factors are read back from the device once per batch.
    void set_factor_sink(FactorSink sink);

    /// Multiplies voxels' beliefs by given factors (evidence from elsewhere: another robot's delta),
    /// creating missing voxels with the prior, each voxel's factors in the given order, with the map's
    /// own K2 (crm_update_voxel for its storage) on this integrator's backend (the device for opencl,
    /// so a resident map stays resident). Every factor is validated first (finite,
    /// a + b ≥ 0, b ≥ 0, max(a + b, b) > 0, voxel inside the index range) and the voxel budget checked;
    /// on failure a ConfigError or CapacityError is thrown and the map is not changed. The factor sink is
    /// not called. Returns voxel_updates, updates_skipped, voxels_created and voxels_touched.
    IntegrationStats apply_factors(const AppliedFactor* factors, std::size_t count);

private:
    Map& map_;
    IntegratorOptions options_;
    Backend backend_ = Backend::Sequential;
    std::string fallback_reason_;
    std::unique_ptr<detail::OpenClBackend> opencl_;
    std::unique_ptr<detail::Batch> batch_;  // the pipeline's arrays, reused from call to call
    std::unique_ptr<detail::FrameEvidence> frame_;  // a frame's evidence per voxel (frame_evidence_rays)
    FactorSink sink_;
    std::vector<AppliedFactor> sink_buffer_;  // one batch's factors for the sink
    void report_factors(const detail::Batch& batch);
    // The OpenCL program is built for the map's number of levels: a map assigned since with another
    // number gets a backend built for it (the same device) before it is touched.
    void match_map_levels();
};

}  // namespace crmap
