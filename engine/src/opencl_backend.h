// The OpenCL backend: K1 and K2 of the batched pipeline on an OpenCL device, compiled by its driver
// from the embedded kernels/ sources (PoCL on CPUs; PoCL's CUDA driver or a vendor driver on GPUs).
// Internal to the engine. In a build without OpenCL the constructor throws BackendError.
#pragma once

#include <cstdint>
#include <memory>
#include <string>

#include "pipeline.h"

namespace crmap {
namespace detail {

class OpenClBackend {
public:
    /// Picks a device (see IntegratorOptions::opencl_device), builds the program for `levels` levels.
    /// Throws BackendError with the driver's message (and build log) on any failure, including a
    /// device without fp64 (the ray pass needs cl_khr_fp64).
    OpenClBackend(const std::string& device_spec, int levels);
    ~OpenClBackend();
    OpenClBackend(const OpenClBackend&) = delete;
    OpenClBackend& operator=(const OpenClBackend&) = delete;

    /// "platform / device".
    std::string device_name() const;

    /// Bytes this backend has moved between host and device since it was made: every buffer the host
    /// fills (mapped for writing) counts to_device, every buffer it reads back (mapped for reading)
    /// counts from_device. On a CPU device (PoCL) mappings are zero-copy; on a GPU they are the bytes
    /// that cross the bus.
    struct Transfers {
        std::uint64_t to_device = 0, from_device = 0;
    };
    Transfers transfers() const;

    /// K1 and K2 of one bucketed batch on the device; beliefs, means and variances written back.
    /// Runs K1 and K2 for a batch; with `read_factors`, K1's factors are copied back into batch.factors.
    void run(MapImpl& map, Batch& batch, BatchCounts& counts, bool read_factors);

    /// K1 alone for a batch: the factors of every step computed on the device into batch.factors.
    void ray_pass(const MapImpl& map, Batch& batch);

    struct State;

private:
    std::unique_ptr<State> s_;
    void enqueue_ray_pass(const MapImpl& map, const Batch& batch);
};

}  // namespace detail
}  // namespace crmap
