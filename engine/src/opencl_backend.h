// The OpenCL backend: K1 and K2 of the batched pipeline on an OpenCL device, compiled by its driver
// from the embedded kernels/ sources (PoCL on CPUs; PoCL's CUDA driver or a vendor driver on GPUs),
// against a copy of the map's per-voxel arrays that stays on the device between batches.
// Internal to the engine. In a build without OpenCL the constructor throws BackendError.
#pragma once

#include <cstdint>
#include <memory>
#include <string>

#include "pipeline.h"

struct _cl_mem;  // OpenCL's buffer type, as CL/cl.h declares it

namespace crmap {
namespace detail {

// cl_mem without the OpenCL headers.
using cl_mem_handle = ::_cl_mem*;

class OpenClBackend : public DeviceCopy {
public:
    /// Picks a device (see IntegratorOptions::opencl_device), builds the program for `levels` levels.
    /// Throws BackendError with the driver's message (and build log) on any failure, including a
    /// device without fp64 (the ray pass needs cl_khr_fp64).
    OpenClBackend(const std::string& device_spec, int levels);
    /// Hands an attached map back to the host with every update (pull, then detach).
    ~OpenClBackend() override;
    OpenClBackend(const OpenClBackend&) = delete;
    OpenClBackend& operator=(const OpenClBackend&) = delete;

    /// "platform / device".
    std::string device_name() const;
    /// The number of levels the program was built for.
    int levels() const;

    /// The device `device_spec` picks, found without building anything (Backend::Auto's first look):
    /// its name and whether it is a CPU device. Throws BackendError as the constructor does when there
    /// is none.
    struct Probe {
        std::string name;
        bool cpu = false;
    };
    static Probe probe(const std::string& device_spec);

    /// Bytes this backend has moved between host and device since it was made: every buffer the host
    /// fills or uploads counts to_device, every buffer it reads back counts from_device (the pulls of
    /// a resident map included). On a CPU device (PoCL) mapped buffers are zero-copy; on a GPU these
    /// are the bytes that cross the bus.
    struct Transfers {
        std::uint64_t to_device = 0, from_device = 0;
    };
    Transfers transfers() const;

    /// Bytes of the OpenCL buffers this backend holds of its own (Integrator::device_memory_bytes).
    std::size_t memory_bytes() const;

    /// One bucketed batch against the device-resident map (the resident map: `map` is attached on first
    /// use with a full upload and stays attached, MapImpl::device): the voxels the host created since
    /// the last batch made on the device from the prior, K1 from the resident means, K2 in place on every
    /// touched voxel in every storage, and with the lean tier the promotions (histogram slots handed out
    /// by the host in ascending voxel order, as promote_voxels does). With a device copy, rays, steps and
    /// the grouping go in and the promotion flags come back; in place the kernels use the batch's own
    /// arrays. A skip count and, with `read_factors`, K1's factors (into batch.factors) come back.
    /// Returns the seconds the device ran K1 (part of the call's time).
    double run(MapImpl& map, Batch& batch, BatchCounts& counts, bool read_factors);

    /// Whether batches of independent rays run whole on the device (run_rays): with a device copy of the
    /// map (a device without host-unified memory, or $CRMAP_OPENCL_COPY_MAP), and in place on a GPU that
    /// shares the host's memory (or wherever $CRMAP_OPENCL_DEVICE_PIPELINE is set).
    bool whole_batches() const;

    /// What a device batch did, by stage (device pipeline).
    struct PipelineStats {
        double traverse_s = 0, allocate_s = 0, bucket_s = 0, ray_pass_s = 0, belief_pass_s = 0;
        std::size_t voxels_touched = 0;
    };
    /// One batch of independent rays (validated, group 0), whole on the device (crm_pipeline.cl):
    /// traversal, grouping by voxel, the voxels' slots from the device index and the new voxels made
    /// there, K1, K2 and the promotions, as the host backends do them, bit for bit. The rays (48 bytes
    /// each, with the batch's distinct origins and forward models) go in; counters come back. With a
    /// device copy the host's index and arrays learn of the new voxels and updates at its next pull; in
    /// place the host's arrays are the device's and its index learns the new voxels before the call ends. Returns false, having done nothing, for a batch whose voxels span more than 2^21 voxels along
    /// an axis (the batch's keys hold 21 bits an axis): the caller runs it through the host's stages.
    bool run_rays(MapImpl& map, const RayInput* rays, std::size_t count, BatchCounts& counts, PipelineStats& stats);

    /// As run, for a batch whose factors are given (batch.factors: Integrator::apply_factors): no K1.
    void apply(MapImpl& map, Batch& batch, BatchCounts& counts);

    /// K1 alone from the host's means (the map is not attached): every step's factor into batch.factors.
    void ray_pass(const MapImpl& map, Batch& batch);

    /// DeviceCopy: copies the pages the device updated since the last pull back into the attached map.
    void pull(const MapImpl& map) override;
    /// DeviceCopy: detaches `map` (nothing is copied).
    void forget(const MapImpl& map) override;

    struct State;

private:
    std::unique_ptr<State> s_;
    void attach(MapImpl& map);
    void wrap(MapImpl& map, bool tables = true);
    void unwrap();
    // Runs a batch's device work on `map`: attached (a device copy) or wrapped (in place) around it; a
    // failure waits for the device and lets the wrappers go before it propagates.
    template <class Work>
    void on_map(MapImpl& map, const Batch* batch, Work&& work);
    void abandon() noexcept;
    // After a failed batch: its promotions that did not run put back (the voxels compact again, their
    // cached means refreshed, the unowned records dropped).
    void settle_promotions();
    // Copy mode: the slots and pool records a batch updates, for the next pull: record[k] (−1: none), or
    // first_record + k where record is null.
    void mark_dirty(const MapImpl& map, const std::int32_t* slot, std::size_t n, const std::int32_t* record,
                    std::size_t first_record = 0);
    void grow(MapImpl& map, const Batch* batch);
    void make_prior_voxels(const MapImpl& map, std::size_t first, std::size_t count);
    void upload_index(const MapImpl& map);
    void ensure_blocks(std::size_t count);
    void ensure_hash(std::size_t count);
    void adopt_host_voxels(const MapImpl& map, const Batch& batch, std::size_t first_slot);
    void adopt_in_place(const MapImpl& map, const Batch& batch);
    void scan(cl_mem_handle in, std::size_t n, cl_mem_handle out, unsigned at, int level = 0);
    void sort_by_key(cl_mem_handle* keys, cl_mem_handle* vals, std::size_t n, unsigned key_bits, int& at);
    void merge_device_dirty();
    void index_logged_voxels(MapImpl& map, std::size_t first, std::size_t n);
    struct BatchMems;
    void enqueue_k2(MapImpl& map, const BatchMems& m, const std::size_t* bucket);
    void enqueue_k2_mixed(MapImpl& map, const BatchMems& m, std::size_t n_vox);
    void enqueue_promote(MapImpl& map, const BatchMems& m, cl_mem_handle promoted, std::size_t n, std::size_t first);
    std::size_t device_belief_pass(MapImpl& map, const BatchMems& m, std::size_t n_vox);
    void enqueue_ray_pass(const MapImpl& map, const Batch& batch, bool resident);
    void belief_pass(MapImpl& map, Batch& batch, BatchCounts& counts);
    void read_factors(Batch& batch);
};

}  // namespace detail
}  // namespace crmap
