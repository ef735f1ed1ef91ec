// The integration pipeline of architecture.md, as stages over one batch of rays. Every backend runs
// the same stages on the host (traversal, allocation, bucketing) and the same K1/K2 math
// (kernels/crm_math.h); they differ only in where K1 and K2 run.
#pragma once

#include <openvdb/openvdb.h>

#include <cstddef>
#include <cstdint>
#include <limits>
#include <new>
#include <vector>

#include "crmap/integrator.h"
#include "crmap/kernels/crm_types.h"
#include "map_impl.h"

namespace crmap {
namespace detail {

/// step_unit of a step that belongs to an independent ray.
constexpr crm_u32 kNoUnit = 0xFFFFFFFFu;

/// Allocates on page boundaries, so that an OpenCL device that shares the host's memory can use a batch's
/// array in place (CL_MEM_USE_HOST_PTR wants the device's base-address alignment: 128 bytes on PoCL, a
/// page at most on the drivers crmap has met) instead of a copy of it each batch.
template <class T>
struct PageAlignedAllocator {
    using value_type = T;
    static constexpr std::size_t kAlignment = 4096;
    PageAlignedAllocator() = default;
    template <class U>
    PageAlignedAllocator(const PageAlignedAllocator<U>&) noexcept {}
    T* allocate(std::size_t n) {
        if (n > std::numeric_limits<std::size_t>::max() / sizeof(T)) throw std::bad_array_new_length();
        return static_cast<T*>(::operator new(n * sizeof(T), std::align_val_t(kAlignment)));
    }
    void deallocate(T* p, std::size_t) noexcept { ::operator delete(p, std::align_val_t(kAlignment)); }
    template <class U>
    bool operator==(const PageAlignedAllocator<U>&) const noexcept {
        return true;
    }
    template <class U>
    bool operator!=(const PageAlignedAllocator<U>&) const noexcept {
        return false;
    }
};

/// A batch array that a device sharing the host's memory uses in place (see PageAlignedAllocator).
template <class T>
using DeviceShared = std::vector<T, PageAlignedAllocator<T>>;

/// One batch's arrays, reused from batch to batch.
struct Batch {
    DeviceShared<crm_ray> rays;            // per ray: forward model and step range
    std::vector<std::uint32_t> ray_group;  // per ray: RayInput::group
    std::vector<double> ray_weight;        // per ray: RayInput::weight
    std::vector<double> slope;             // per step: ω_j A_jl of a pose-sample ray (crm_ray_slopes)
    std::vector<crm_u32> step_unit;        // per step: its pose-sample group's unit, kNoUnit if none
    std::vector<double> unit_evidence;     // per unit: E = Σ_j ω_j η_j of a group
    std::size_t none_steps = 0;            // steps marked CRM_NONE_B by the last ray pass
    struct Chunk {                       // traversal output of consecutive rays: the first `size` entries
        std::vector<openvdb::Coord> keys;
        std::vector<crm_step> steps;
        std::vector<crm_u32> fresh;      // its steps whose voxel is new, ascending, within the chunk
        std::size_t size = 0;
    };
    std::vector<Chunk> chunk;
    std::vector<std::uint64_t> chunk_begin;  // per chunk: where its steps start in the batch
    std::vector<std::uint64_t> fresh_begin;  // per chunk: where its new steps start in `fresh`
    std::vector<openvdb::Coord> keys;    // per step: voxel
    DeviceShared<crm_step> steps;        // per step: slot (−1 until allocated) and r_l
    std::vector<crm_u32> fresh;          // the steps with slot −1 (new voxels), ascending
    std::vector<double> scratch;         // per step: 2 doubles for K1
    std::vector<crm_factor> factors;     // per step: its voxel's factor (K1's output)
    DeviceShared<crm_u32> order;         // step indices grouped by voxel, ray order within a voxel
    DeviceShared<std::int32_t> voxel_slot;  // per touched voxel, ascending slot order
    DeviceShared<crm_u32> voxel_begin;   // per touched voxel + 1: its range in `order`
    std::vector<crm_u32> tier_taken;     // per touched voxel: factors its compact record took (lean tier)
    DeviceShared<unsigned char> tier_promote;  // per touched voxel: 1 if it is promoted to a histogram
    std::vector<crm_u32> promoted;       // the touched voxels promoted in this batch, ascending
    std::vector<std::int32_t> voxel_record;  // opencl: per touched voxel, its histogram's pool record before
                                             // the batch (−1 while compact)
    std::uint64_t topology_before = 0;   // the map's topology and size before allocate_new_voxels made
    std::size_t size_before = 0;         // this batch's voxels (slots size_before onwards)
    std::vector<std::uint64_t> sort_keys;  // radix-sort buffers: (slot << 32) | step index
    std::vector<std::uint64_t> sort_tmp;

    std::size_t num_steps() const { return steps.size(); }
    std::size_t num_voxels() const { return voxel_slot.size(); }
};

/// The evidence of one frame (the rays of one Integrator::integrate call) gathered per voxel for frame
/// evidence (IntegratorOptions::frame_evidence_rays): every factor normalised at the voxel's mean before
/// the frame (crm_normalised_terms) and summed, one measurement at a time. Reused from frame to frame.
struct FrameEvidence {
    std::vector<std::int32_t> entry_of_slot;  // per map slot: its entry in this frame, −1 if none
    std::vector<std::int32_t> slot;           // per entry: the voxel's slot
    std::vector<openvdb::Coord> key;          // per entry: the voxel
    std::vector<double> sum_a, sum_b;         // per entry: Σ â, Σ b̂ over its measurements
    std::vector<crm_u32> count;               // per entry: measurements that reached it with evidence

    /// Forgets the last frame (touching only its entries).
    void clear();
    std::size_t size() const { return slot.size(); }
};

/// Adds a batch's factors (its ray pass done, the map's means still those before the frame) to `frame`.
/// A measurement is an independent ray, or a pose-sample group: a group's factors on one voxel combine
/// to first order, 1 + Σ_j (f̂_j − 1), which is its marginal factor when it has one factor there.
/// Returns the steps whose ray's evidence vanished (skip markers), which the frame does not count.
std::size_t gather_frame_evidence(const MapImpl& map, const Batch& batch, FrameEvidence& frame, bool parallel);

/// Turns the frame into a batch for belief_pass_host: each voxel's mean factor (crm_frame_factor)
/// min(count, rays) times, grouped by voxel in ascending slot order.
void frame_evidence_batch(const FrameEvidence& frame, std::uint32_t rays, Batch& batch, bool parallel);

/// Counters a batch adds to.
struct BatchCounts {
    std::size_t voxel_updates = 0;
    std::size_t updates_skipped = 0;
    std::size_t voxels_created = 0;
};

/// Traverses rays [begin, end) (crm.md §2: each voxel once per ray, in order), filling rays, keys and
/// steps with the slots of voxels that exist (−1 for new ones, listed in `fresh`). Parallel over rays
/// when `parallel`.
void traverse_batch(const MapImpl& map, const RayInput* rays, std::size_t count, bool parallel, Batch& batch);

/// Creates the voxels of the steps listed in `fresh` (slot −1; each voxel once, with the prior, in
/// first-touch order) and fills in those steps' slots.
void allocate_new_voxels(MapImpl& map, Batch& batch, BatchCounts& counts, bool parallel);

/// Groups the steps by voxel: a stable sort by slot, so each voxel's factors stay in ray order.
/// Fills order, voxel_slot and voxel_begin, and sizes scratch and factors.
void bucket_by_voxel(Batch& batch, bool parallel);

/// Whether the batch holds pose-sample groups (RayInput::group ≠ 0).
bool has_groups(const Batch& batch);

/// K1 on the host: every ray's factors from the means before the batch; pose-sample groups combined
/// per `combination` into one factor per voxel (the group's other steps on it marked CRM_NONE_B).
void ray_pass_host(const MapImpl& map, Batch& batch, bool parallel, SampleCombination combination);

/// K2 on the host: every touched voxel's factors applied in order, mean and variance refreshed. With the
/// lean tier, compact voxels absorb their simple factors and are promoted (promote_voxels) at the first
/// factor that is not simple or when their error bound passes the tolerance.
void belief_pass_host(MapImpl& map, Batch& batch, bool parallel, BatchCounts& counts);

/// The lean tier's promotions of a batch (batch.tier_promote, batch.tier_taken as the belief pass left
/// them): histogram slots in ascending voxel order, the compact belief materialised into each, and the
/// factors it did not take applied there. Returns the factors skipped.
std::size_t promote_voxels(MapImpl& map, Batch& batch, bool parallel);

}  // namespace detail
}  // namespace crmap
