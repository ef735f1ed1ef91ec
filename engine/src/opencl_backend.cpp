#include "opencl_backend.h"

#define CL_TARGET_OPENCL_VERSION 120
#include <CL/cl.h>
#include <tbb/blocked_range.h>
#include <tbb/parallel_for.h>

#include <algorithm>
#include <atomic>
#include <cctype>
#include <cstdlib>
#include <cstring>
#include <functional>
#include <map>
#include <mutex>
#include <string>
#include <vector>

#include "crmap/errors.h"
#include "crmap/kernels/crm_math.h"

namespace crmap {
namespace detail {

extern const char* const kKernelSource;
extern const char* const kKernelSourceHash;

namespace {

// The OpenCL error codes a driver reports at run time, by name.
std::string cl_error_name(cl_int err) {
    switch (err) {
        case CL_DEVICE_NOT_FOUND: return "CL_DEVICE_NOT_FOUND";
        case CL_DEVICE_NOT_AVAILABLE: return "CL_DEVICE_NOT_AVAILABLE";
        case CL_COMPILER_NOT_AVAILABLE: return "CL_COMPILER_NOT_AVAILABLE";
        case CL_MEM_OBJECT_ALLOCATION_FAILURE: return "CL_MEM_OBJECT_ALLOCATION_FAILURE";
        case CL_OUT_OF_RESOURCES: return "CL_OUT_OF_RESOURCES";
        case CL_OUT_OF_HOST_MEMORY: return "CL_OUT_OF_HOST_MEMORY";
        case CL_BUILD_PROGRAM_FAILURE: return "CL_BUILD_PROGRAM_FAILURE";
        case CL_MAP_FAILURE: return "CL_MAP_FAILURE";
        case CL_INVALID_VALUE: return "CL_INVALID_VALUE";
        case CL_INVALID_DEVICE: return "CL_INVALID_DEVICE";
        case CL_INVALID_CONTEXT: return "CL_INVALID_CONTEXT";
        case CL_INVALID_COMMAND_QUEUE: return "CL_INVALID_COMMAND_QUEUE";
        case CL_INVALID_MEM_OBJECT: return "CL_INVALID_MEM_OBJECT";
        case CL_INVALID_BUILD_OPTIONS: return "CL_INVALID_BUILD_OPTIONS";
        case CL_INVALID_KERNEL_ARGS: return "CL_INVALID_KERNEL_ARGS";
        case CL_INVALID_WORK_GROUP_SIZE: return "CL_INVALID_WORK_GROUP_SIZE";
        case CL_INVALID_BUFFER_SIZE: return "CL_INVALID_BUFFER_SIZE";
        case CL_INVALID_GLOBAL_WORK_SIZE: return "CL_INVALID_GLOBAL_WORK_SIZE";
        case -1001: return "CL_PLATFORM_NOT_FOUND_KHR";
        default: return "OpenCL error " + std::to_string(err);
    }
}

void check(cl_int err, const std::string& what) {
    if (err != CL_SUCCESS) throw BackendError("opencl backend: " + what + " failed: " + cl_error_name(err));
}

std::string platform_info(cl_platform_id p, cl_platform_info what) {
    std::size_t n = 0;
    clGetPlatformInfo(p, what, 0, nullptr, &n);
    std::string s(n, '\0');
    clGetPlatformInfo(p, what, n, &s[0], nullptr);
    while (!s.empty() && s.back() == '\0') s.pop_back();
    return s;
}

std::string device_info(cl_device_id d, cl_device_info what) {
    std::size_t n = 0;
    clGetDeviceInfo(d, what, 0, nullptr, &n);
    std::string s(n, '\0');
    clGetDeviceInfo(d, what, n, &s[0], nullptr);
    while (!s.empty() && s.back() == '\0') s.pop_back();
    return s;
}

std::string lower(std::string s) {
    for (char& c : s) c = char(std::tolower(static_cast<unsigned char>(c)));
    return s;
}

struct Candidate {
    cl_platform_id platform;
    cl_device_id device;
    std::string name;
    bool gpu, cpu;  // CL_DEVICE_TYPE_GPU, CL_DEVICE_TYPE_CPU
    std::size_t platform_index, device_index;
    bool fp64;  // cl_khr_fp64, which the ray pass needs
};

std::vector<Candidate> list_devices() {
    cl_uint n_platforms = 0;
    const cl_int err = clGetPlatformIDs(0, nullptr, &n_platforms);
    if (err != CL_SUCCESS || n_platforms == 0)
        throw BackendError("opencl backend: no OpenCL platform found (install an ICD, e.g. Debian's pocl-opencl-icd)");
    std::vector<cl_platform_id> platforms(n_platforms);
    check(clGetPlatformIDs(n_platforms, platforms.data(), nullptr), "clGetPlatformIDs");
    std::vector<Candidate> out;
    for (std::size_t p = 0; p < platforms.size(); ++p) {
        cl_uint n_devices = 0;
        if (clGetDeviceIDs(platforms[p], CL_DEVICE_TYPE_ALL, 0, nullptr, &n_devices) != CL_SUCCESS) continue;
        std::vector<cl_device_id> devices(n_devices);
        clGetDeviceIDs(platforms[p], CL_DEVICE_TYPE_ALL, n_devices, devices.data(), nullptr);
        for (std::size_t d = 0; d < devices.size(); ++d) {
            cl_device_type type = 0;
            clGetDeviceInfo(devices[d], CL_DEVICE_TYPE, sizeof type, &type, nullptr);
            out.push_back({platforms[p], devices[d],
                           platform_info(platforms[p], CL_PLATFORM_NAME) + " / " + device_info(devices[d], CL_DEVICE_NAME),
                           (type & CL_DEVICE_TYPE_GPU) != 0, (type & CL_DEVICE_TYPE_CPU) != 0, p, d,
                           device_info(devices[d], CL_DEVICE_EXTENSIONS).find("cl_khr_fp64") != std::string::npos});
        }
    }
    if (out.empty()) throw BackendError("opencl backend: OpenCL platforms exist but expose no device");
    return out;
}

Candidate pick_device(std::string spec) {
    const auto all = list_devices();
    if (spec.empty()) {
        const char* env = std::getenv("CRMAP_OPENCL_DEVICE");
        if (env) spec = env;
    }
    if (spec.empty()) {
        // The first GPU that can run the ray pass (a machine may hold an integrated GPU without fp64
        // beside a discrete one with it); else the first GPU, whose lack of fp64 the caller then reports.
        for (const auto& c : all)
            if (c.gpu && c.fp64) return c;
        for (const auto& c : all)
            if (c.gpu) return c;
        return all.front();
    }
    const auto colon = spec.find(':');
    if (colon != std::string::npos && colon > 0 &&
        std::all_of(spec.begin(), spec.end(), [](char c) { return std::isdigit(static_cast<unsigned char>(c)) || c == ':'; })) {
        const std::size_t p = std::stoul(spec.substr(0, colon)), d = std::stoul(spec.substr(colon + 1));
        for (const auto& c : all)
            if (c.platform_index == p && c.device_index == d) return c;
    } else {
        for (const auto& c : all)
            if (lower(c.name).find(lower(spec)) != std::string::npos) return c;
    }
    std::string names;
    for (const auto& c : all)
        names += "\n  " + std::to_string(c.platform_index) + ":" + std::to_string(c.device_index) + "  " + c.name;
    throw BackendError("opencl backend: no device matches '" + spec + "'; devices:" + names);
}

// A grow-only buffer in host-accessible memory (CL_MEM_ALLOC_HOST_PTR), filled and read through
// clEnqueueMapBuffer: zero-copy on CPU devices (PoCL), pinned memory for DMA on discrete GPUs.
struct Buffer {
    cl_mem mem = nullptr;
    std::size_t bytes = 0;
    ~Buffer() {
        if (mem) clReleaseMemObject(mem);
    }
    void reserve(cl_context ctx, std::size_t need) {
        if (need <= bytes && mem) return;
        if (mem) clReleaseMemObject(mem);
        mem = nullptr;
        bytes = std::max<std::size_t>(need + need / 2, 4096);
        cl_int err = CL_SUCCESS;
        mem = clCreateBuffer(ctx, CL_MEM_READ_WRITE | CL_MEM_ALLOC_HOST_PTR, bytes, nullptr, &err);
        check(err, "clCreateBuffer of " + std::to_string(bytes) + " bytes");
    }
    // Blocking map of the first `size` bytes; `flags` CL_MAP_READ (counted from the device) or
    // CL_MAP_WRITE_INVALIDATE_REGION (counted to the device).
    void* map(cl_command_queue q, std::size_t size, cl_map_flags flags, const char* what, OpenClBackend::Transfers& moved) {
        (flags == CL_MAP_READ ? moved.from_device : moved.to_device) += size;
        cl_int err = CL_SUCCESS;
        void* p = clEnqueueMapBuffer(q, mem, CL_TRUE, flags, 0, std::max<std::size_t>(size, 1), 0, nullptr, nullptr, &err);
        check(err, std::string("mapping of ") + what);
        return p;
    }
    void unmap(cl_command_queue q, void* p, const char* what) {
        check(clEnqueueUnmapMemObject(q, mem, p, 0, nullptr, nullptr), std::string("unmapping of ") + what);
    }
};

// Fills a buffer of `count` T through a mapping: fill(T* dst).
template <class T, class Fill>
void fill_buffer(cl_command_queue q, cl_context ctx, Buffer& b, std::size_t count, const char* what,
                 OpenClBackend::Transfers& moved, Fill&& fill) {
    b.reserve(ctx, count * sizeof(T));
    T* p = static_cast<T*>(b.map(q, count * sizeof(T), CL_MAP_WRITE_INVALIDATE_REGION, what, moved));
    fill(p);
    b.unmap(q, p, what);
}

// A map array indexed by slot on the device (CL_MEM_READ_WRITE device memory): doubles when it must grow,
// keeping its contents with a device-side copy, within the device's largest allocation. Holds the few
// bytes per voxel every batch reads by slot (means, variances, compact records, histogram index).
struct DeviceArray {
    cl_mem mem = nullptr;
    std::size_t bytes = 0;
    bool wraps_host = false;  // over host memory the map owns (wrap), not memory of its own
    ~DeviceArray() {
        if (mem) clReleaseMemObject(mem);
    }
    void release() {
        if (mem) clReleaseMemObject(mem);
        mem = nullptr;
        bytes = 0;
        wraps_host = false;
    }
    // The bytes it holds of its own (0 over host memory).
    std::size_t own_bytes() const { return wraps_host ? 0 : bytes; }
    // The buffer over `size` bytes of host memory at `host` (CL_MEM_USE_HOST_PTR: zero-copy on a device
    // that shares the host's memory); a small buffer of its own when there are none yet.
    void wrap(cl_context ctx, void* host, std::size_t size, const char* what) {
        release();
        cl_int err = CL_SUCCESS;
        mem = size > 0 ? clCreateBuffer(ctx, CL_MEM_READ_WRITE | CL_MEM_USE_HOST_PTR, size, host, &err)
                       : clCreateBuffer(ctx, CL_MEM_READ_WRITE, 4, nullptr, &err);
        check(err, std::string("clCreateBuffer over the map's ") + what);
        bytes = size;
        wraps_host = size > 0;
    }
    // Room for `need` bytes, keeping the first `used`.
    void ensure(cl_context ctx, cl_command_queue q, std::size_t need, std::size_t used, std::size_t max_alloc,
                const char* what) {
        if (need <= bytes && mem) return;
        if (need > max_alloc)
            throw BackendError(std::string("opencl backend: the map's ") + what + " need " + std::to_string(need) +
                               " bytes, more than the device's largest allocation (" + std::to_string(max_alloc) +
                               " bytes); use the cpu backend, or a storage with smaller records");
        const std::size_t grown = std::min(max_alloc, std::max<std::size_t>({need, 2 * bytes, 4096}));
        cl_int err = CL_SUCCESS;
        cl_mem next = clCreateBuffer(ctx, CL_MEM_READ_WRITE, grown, nullptr, &err);
        check(err, std::string("clCreateBuffer of ") + std::to_string(grown) + " bytes for the map's " + what);
        if (mem && used > 0) {
            err = clEnqueueCopyBuffer(q, mem, next, 0, 0, used, 0, nullptr, nullptr);
            if (err != CL_SUCCESS) clReleaseMemObject(next);
            check(err, std::string("copying the map's ") + what + " into a larger buffer");
        }
        if (mem) clReleaseMemObject(mem);
        mem = next;
        bytes = grown;
        wraps_host = false;
    }
};

// The belief pool on the device: fixed pages of `records` records, each its own buffer, added as the pool
// grows, so growing never copies (the pool is most of a map's bytes). A kernel that updates histograms
// runs once per page it touches.
struct DevicePages {
    std::vector<cl_mem> pages;
    std::size_t records = 0;  // records per page
    std::size_t page_bytes = 0;
    bool wraps_host = false;  // over the host pool's pages (wrap), not memory of its own
    ~DevicePages() { release(); }
    void release() {
        for (cl_mem m : pages) clReleaseMemObject(m);
        pages.clear();
        wraps_host = false;
    }
    std::size_t own_bytes() const { return wraps_host ? 0 : pages.size() * page_bytes; }
    // Buffers over the host pool's pages not wrapped yet (zero-copy: records = BeliefPool::kPageVoxels).
    void wrap(cl_context ctx, BeliefPool& pool) {
        while (pages.size() < pool.num_pages()) {
            cl_int err = CL_SUCCESS;
            cl_mem m = clCreateBuffer(ctx, CL_MEM_READ_WRITE | CL_MEM_USE_HOST_PTR, pool.page_bytes(),
                                      pool.page(pages.size()), &err);
            check(err, "clCreateBuffer over a page of the map's beliefs");
            pages.push_back(m);
            wraps_host = true;
        }
    }
    // Room for `count` records (page_bytes each page).
    void ensure(cl_context ctx, std::size_t count) {
        while (pages.size() * records < count) {
            cl_int err = CL_SUCCESS;
            cl_mem m = clCreateBuffer(ctx, CL_MEM_READ_WRITE, page_bytes, nullptr, &err);
            check(err, "clCreateBuffer of a belief page (" + std::to_string(page_bytes) + " bytes)");
            pages.push_back(m);
        }
    }
};

// Records per device page: 2^20 (210 MB of float32 histograms of 50 levels) or $CRMAP_OPENCL_PAGE_RECORDS
// (tests use small pages to cross page boundaries), fewer where the device's largest allocation is smaller.
std::size_t device_page_records(std::size_t record_bytes, std::size_t max_alloc) {
    std::size_t want = std::size_t(1) << 20;
    if (const char* env = std::getenv("CRMAP_OPENCL_PAGE_RECORDS")) want = std::size_t(std::max(1L, std::atol(env)));
    const std::size_t fit = std::min(want, max_alloc / record_bytes);
    if (fit == 0)
        throw BackendError("opencl backend: the device's largest allocation (" + std::to_string(max_alloc) +
                           " bytes) is smaller than one belief record");
    return fit;
}

// Calls copy(lo, hi, page, offset) for the pieces of pool records [lo, hi) that are contiguous on both
// sides: inside one host page (BeliefPool) and one device page of `device_records` records.
template <class Copy>
void for_pool_pieces(std::size_t lo, std::size_t hi, std::size_t device_records, Copy&& copy) {
    for (std::size_t a = lo; a < hi;) {
        const std::size_t b = std::min({hi, (a / BeliefPool::kPageVoxels + 1) * BeliefPool::kPageVoxels,
                                        (a / device_records + 1) * device_records});
        copy(a, b, a / device_records, a % device_records);
        a = b;
    }
}

// Slots per page of the dirty bitmaps: a host read copies back the pages a batch touched since the last
// read (4,096 slots: 16 KiB of means, 800 KiB of float32 histograms).
constexpr std::size_t kDirtyShift = 12;
// How many work-items ahead K2 prefetches on a CPU device (the host's belief pass: 6 voxels). On PoCL
// here, 8 took 10-20 % off the belief pass against none; 4, 16, and the histogram index fetched twice as
// far ahead did no better (60 HKU keyframes at 0.1 m, two rounds).
constexpr int kCpuPrefetchAhead = 8;
// Voxels per chunk where the host reads a batch's voxels' histogram index (to bucket them by pool page,
// or for a device copy's dirty pages), and how far ahead it fetches the index.
constexpr std::size_t kBucketChunk = 16384, kBucketPrefetch = 16;

// A kernel's event, released when it goes; seconds() is the time the device ran it (from the queue's
// profiling timestamps), once it has finished.
struct KernelEvent {
    cl_event e = nullptr;
    KernelEvent() = default;
    KernelEvent(const KernelEvent&) = delete;
    KernelEvent& operator=(const KernelEvent&) = delete;
    ~KernelEvent() { reset(); }
    void reset() {
        if (e) clReleaseEvent(e);
        e = nullptr;
    }
    // 0 where the driver gives no timestamps: a statistic, not worth failing a batch for.
    double seconds() const {
        cl_ulong start = 0, end = 0;
        if (!e || clGetEventProfilingInfo(e, CL_PROFILING_COMMAND_START, sizeof start, &start, nullptr) != CL_SUCCESS ||
            clGetEventProfilingInfo(e, CL_PROFILING_COMMAND_END, sizeof end, &end, nullptr) != CL_SUCCESS)
            return 0.0;
        return end > start ? double(end - start) * 1e-9 : 0.0;
    }
};

// A test hook for the failure paths: with CRMAP_OPENCL_FAIL_AT=POINT:N the Nth time a backend reaches
// POINT throws BackendError there, as a device error would (tests/cpp/test_backends.cpp,
// Backends.ABatchThatFailsPartWayLeavesTheMapWhole). POINT is new_voxels (a whole batch on the device:
// its new voxels made, their slots not yet committed) or promote (before a page of promotions is
// enqueued). `reached` counts per backend.
void failure_point(const char* point, std::map<std::string, long>& reached) {
    const char* env = std::getenv("CRMAP_OPENCL_FAIL_AT");
    if (!env || !*env) return;
    const std::string spec(env), name(point);
    if (spec.compare(0, name.size() + 1, name + ":") != 0) return;
    if (++reached[name] == std::atol(spec.c_str() + name.size() + 1))
        throw BackendError(std::string("opencl backend: failure injected at ") + point + " (CRMAP_OPENCL_FAIL_AT)");
}

// The device pipeline (crm_pipeline.cl).
// Elements per work-item of the pipeline's scans and radix passes (CRM_CHUNK of crm_pipeline.cl, which
// the host defines when it builds the program).
constexpr std::size_t kChunk = 256;
constexpr std::size_t kRadixDigits = 256;
// Slots of one block of the device index (8^3: an OpenVDB leaf of the host's index grid).
constexpr std::size_t kBlockVoxels = 512;
// The pipeline's counters (read back after the stages that size the next ones).
enum Counter : cl_uint { kSteps = 0, kVoxels = 1, kNewVoxels = 2, kNewBlocks = 3, kPromoted = 4, kCounters = 8 };
// How many of the batch's distinct origins and models a ray is matched against, most recent first.
constexpr std::size_t kRecent = 8;
// The batch keys' bits per axis: 3 · 21 fit 64.
constexpr unsigned kMaxKeyBits = 21;

std::size_t chunks_of(std::size_t n) { return (n + kChunk - 1) / kChunk; }

// Bits that hold every value below `count`.
unsigned bits_below(std::size_t count) {
    unsigned bits = 1;
    while (bits < 64 && std::uint64_t(count) > (std::uint64_t(1) << bits)) ++bits;
    return bits;
}

// Fills `bytes` bytes of a buffer from `offset` with a 4-byte pattern.
void fill_words(cl_command_queue q, cl_mem mem, std::size_t offset, std::size_t bytes, cl_int value, const char* what) {
    if (bytes == 0) return;
    check(clEnqueueFillBuffer(q, mem, &value, sizeof value, offset, bytes, 0, nullptr, nullptr), std::string("filling ") + what);
}

// The index of `item` among the last kRecent entries of `list`, appended when it is not there.
template <class T, class Same>
cl_uint recent_index(std::vector<T>& list, const T& item, Same&& same) {
    for (std::size_t k = list.size(), seen = 0; k > 0 && seen < kRecent; --k, ++seen)
        if (same(list[k - 1], item)) return cl_uint(k - 1);
    list.push_back(item);
    return cl_uint(list.size() - 1);
}

}  // namespace

struct OpenClBackend::State {
    Candidate device{};
    int levels = 0;
    std::size_t max_alloc = 0;  // CL_DEVICE_MAX_MEM_ALLOC_SIZE
    // The map's arrays used in place (a device with CL_DEVICE_HOST_UNIFIED_MEMORY, unless
    // $CRMAP_OPENCL_COPY_MAP): wrapped for each batch, no copy, nothing resident; else the resident copy below.
    bool zero_copy = false;
    // Whether batches of independent rays run whole on the device (the device pipeline): always with a
    // device copy; in place on a GPU, or where $CRMAP_OPENCL_DEVICE_PIPELINE asks (a CPU device runs the
    // host's stages faster on the host).
    bool whole_batches = false;
    cl_context ctx = nullptr;
    cl_command_queue queue = nullptr;
    cl_program program = nullptr;
    cl_kernel k1 = nullptr, k2 = nullptr, k2_mixed = nullptr, promote = nullptr, init = nullptr, init_records = nullptr;
    std::size_t k1_multiple = 1, k2_multiple = 1, k2_mixed_multiple = 1, promote_multiple = 1, init_multiple = 1;
    std::size_t init_records_max = 1;  // crm_init_records' largest work-group
    // Per-batch buffers.
    Buffer rays, steps, step_mean, scratch, order, factors, voxel_slot, voxel_begin, voxel_index, taken, promote_flags,
        promoted;
    // In place (zero_copy), a batch's own arrays wrapped for its kernels instead of copied into (or read
    // back from) the buffers above (batch_array), released with the map's wrappers; `base_align` is the
    // device's base-address alignment in bytes, which a wrapped array must meet.
    DeviceArray batch_rays, batch_steps, batch_order, batch_voxel_slot, batch_voxel_begin, batch_promote;
    std::size_t base_align = 0;
    DeviceArray skipped;  // K2's count of skipped factors (an atomic add: device memory, not the host's)
    Buffer levels_buf, log8_table;  // uploaded once
    OpenClBackend::Transfers moved;

    // The resident map: the attached map's per-voxel arrays (MapImpl's pool, mean, var, compact, hist),
    // the device's copy of them authoritative for the dirty pages until pulled; the host keeps the index
    // grid, the sizes and the histogram index (hist is mirrored here for the kernels).
    const MapImpl* attached = nullptr;
    DevicePages pool;
    DeviceArray mean, var, compact, hist;
    Buffer prior_record, tier_table;
    std::size_t voxels = 0, histograms = 0;  // slots and pool records the device holds
    std::vector<unsigned char> dirty_slots, dirty_pool;  // per page of 2^kDirtyShift slots / pool records
    std::atomic<bool> dirty{false};
    std::mutex pull_mutex;

    KernelEvent k1_done;  // the last K1 launch
    std::map<std::string, long> failure_points;  // the test hook's counts (failure_point)
    // The lean tier's promotions of the batch in flight, until it ends: pool records [first, first + count)
    // of `map`, record first + k for the k-th promoted voxel, whose slot is slots[k] (a host-staged batch)
    // or voxel_slot[listed[k]] in the device's arrays (a whole batch on the device). crm_promote writes
    // each one's histogram index; settle_promotions puts a failed batch's promotions that did not run back.
    struct Promotions {
        MapImpl* map = nullptr;
        std::size_t first = 0, count = 0, voxels = 0;
        std::vector<std::int32_t> slots;
        cl_mem listed = nullptr, voxel_slot = nullptr;
    } promotions;

    // The device pipeline (copy mode: rays in, counters out; crm_pipeline.cl). The device index of the
    // attached map: `blocks` blocks of 8^3 slots (block_slots, block_keys) found through a hash of
    // `table_capacity` entries (table_key, table_id); the keys of the voxels the device made since the
    // host's last pull (key_log[k]: slot log_first + k); the pages a batch touched (device bitmaps of
    // 4,096 slots / records a page, merged into dirty_slots / dirty_pool at the next pull).
    cl_kernel scan_sums = nullptr, scan_partials = nullptr, scan_apply = nullptr, count_steps = nullptr,
              traverse = nullptr, radix_count = nullptr, radix_scatter = nullptr, voxel_heads = nullptr,
              voxel_ranges = nullptr, rehash = nullptr, lookup = nullptr, insert_blocks = nullptr,
              assign_voxels = nullptr, step_slots = nullptr, mark_dirty_k = nullptr, page_starts = nullptr,
              voxel_order = nullptr, widen_flags = nullptr, list_flagged = nullptr, adopt = nullptr;
    std::size_t pipeline_multiple = 1;
    DeviceArray block_slots, block_keys, table_key, table_id, key_log, dev_dirty_slots, dev_dirty_pool;
    std::size_t blocks = 0, table_capacity = 0, log_first = 0, dev_dirty_slot_pages = 0, dev_dirty_pool_pages = 0;
    // The map the device index describes, and at which of its topologies (MapImpl::topology): in place,
    // the index outlives the batch's wrappers and is rebuilt when the host changed the map's voxels.
    const MapImpl* indexed = nullptr;
    std::uint64_t indexed_topology = 0;
    // The pipeline's per-batch arrays, in device memory (only counters and the rays cross).
    DeviceArray d_counts, d_begin, d_partial[3], d_counters, d_keys[2], d_vals[2], d_radix, d_head, d_rank, d_voxel_key,
        d_voxel_slot, d_voxel_begin, d_is_new, d_new_rank, d_is_new_block, d_block_rank, d_rays, d_steps, d_scratch,
        d_factors, d_order_keys[2], d_order_vals[2], d_page, d_taken, d_promote, d_flag, d_promoted, d_adopt, d_rays_in,
        d_origins, d_models;

    // Room for `bytes` in a device array whose contents need not survive (a batch's scratch).
    void temporary(DeviceArray& a, std::size_t bytes, const char* what) {
        a.ensure(ctx, queue, std::max<std::size_t>(bytes, 4), 0, max_alloc, what);
    }
    // Lets go of the buffers that hold the map's arrays (copy mode) or wrap them (in place).
    void release_map_buffers() {
        pool.release();
        for (DeviceArray* a : {&mean, &var, &compact, &hist, &batch_rays, &batch_steps, &batch_order, &batch_voxel_slot,
                               &batch_voxel_begin, &batch_promote})
            a->release();
    }
    // The bytes of the buffers it holds of its own: a device copy of the map, the device index, the
    // batches' scratch, the tables; not the host memory it wraps in place.
    std::size_t own_bytes() const {
        std::size_t n = pool.own_bytes();
        for (const Buffer* b : {&rays, &steps, &step_mean, &scratch, &order, &factors, &voxel_slot, &voxel_begin, &voxel_index,
                                &taken, &promote_flags, &promoted, &levels_buf, &log8_table, &prior_record, &tier_table})
            n += b->bytes;
        for (const DeviceArray* a :
             {&skipped, &mean, &var, &compact, &hist, &block_slots, &block_keys, &table_key, &table_id, &key_log,
              &dev_dirty_slots, &dev_dirty_pool, &d_counts, &d_begin, &d_partial[0], &d_partial[1], &d_partial[2],
              &d_counters, &d_keys[0], &d_keys[1], &d_vals[0], &d_vals[1], &d_radix, &d_head, &d_rank, &d_voxel_key,
              &d_voxel_slot, &d_voxel_begin, &d_is_new, &d_new_rank, &d_is_new_block, &d_block_rank, &d_rays, &d_steps,
              &d_scratch, &d_factors, &d_order_keys[0], &d_order_keys[1], &d_order_vals[0], &d_order_vals[1], &d_page,
              &d_taken, &d_promote, &d_flag, &d_promoted, &d_adopt, &d_rays_in, &d_origins, &d_models})
            n += a->own_bytes();
        return n;
    }
    // Lets go of the device index and the copy mode's dirty bitmaps.
    void release_index() {
        for (DeviceArray* a : {&block_slots, &block_keys, &table_key, &table_id, &key_log, &dev_dirty_slots, &dev_dirty_pool})
            a->release();
        blocks = table_capacity = log_first = dev_dirty_slot_pages = dev_dirty_pool_pages = 0;
        indexed = nullptr;
        indexed_topology = 0;
    }
    ~State() {
        k1_done.reset();
        for (cl_kernel k : {k1, k2, k2_mixed, promote, init, init_records, scan_sums, scan_partials, scan_apply, count_steps, traverse,
                            radix_count, radix_scatter, voxel_heads, voxel_ranges, rehash, lookup, insert_blocks,
                            assign_voxels, step_slots, mark_dirty_k, page_starts, voxel_order, widen_flags, list_flagged, adopt})
            if (k) clReleaseKernel(k);
        if (program) clReleaseProgram(program);
        if (queue) clReleaseCommandQueue(queue);
        if (ctx) clReleaseContext(ctx);
    }
};

OpenClBackend::OpenClBackend(const std::string& spec, int levels) : s_(std::make_unique<State>()) {
    State& s = *s_;
    s.device = pick_device(spec);
    s.levels = levels;
    if (!s.device.fp64)
        throw BackendError("opencl backend: " + s.device.name + " has no cl_khr_fp64; the ray pass runs in double (crm.md §4)");
    cl_ulong max_alloc = 0;
    check(clGetDeviceInfo(s.device.device, CL_DEVICE_MAX_MEM_ALLOC_SIZE, sizeof max_alloc, &max_alloc, nullptr),
          "clGetDeviceInfo(CL_DEVICE_MAX_MEM_ALLOC_SIZE)");
    s.max_alloc = std::size_t(max_alloc);
    cl_bool unified = CL_FALSE;
    check(clGetDeviceInfo(s.device.device, CL_DEVICE_HOST_UNIFIED_MEMORY, sizeof unified, &unified, nullptr),
          "clGetDeviceInfo(CL_DEVICE_HOST_UNIFIED_MEMORY)");
    // A switch in the environment is on when set to anything but "" or "0".
    auto env_on = [](const char* name) {
        const char* v = std::getenv(name);
        return v && *v && std::string(v) != "0";
    };
    s.zero_copy = unified == CL_TRUE && !env_on("CRMAP_OPENCL_COPY_MAP");
    cl_uint base_align_bits = 0;
    check(clGetDeviceInfo(s.device.device, CL_DEVICE_MEM_BASE_ADDR_ALIGN, sizeof base_align_bits, &base_align_bits, nullptr),
          "clGetDeviceInfo(CL_DEVICE_MEM_BASE_ADDR_ALIGN)");
    s.base_align = std::max<std::size_t>(1, base_align_bits / 8);
    s.whole_batches = !s.zero_copy || s.device.gpu || env_on("CRMAP_OPENCL_DEVICE_PIPELINE");
    cl_int err = CL_SUCCESS;
    s.ctx = clCreateContext(nullptr, 1, &s.device.device, nullptr, nullptr, &err);
    check(err, "clCreateContext on " + s.device.name);
    // In order (each kernel sees the last one's writes), with profiling: K1's device time is reported apart.
    s.queue = clCreateCommandQueue(s.ctx, s.device.device, CL_QUEUE_PROFILING_ENABLE, &err);
    check(err, "clCreateCommandQueue on " + s.device.name);
    const char* src = kKernelSource;
    s.program = clCreateProgramWithSource(s.ctx, 1, &src, nullptr, &err);
    check(err, "clCreateProgramWithSource");
    // The source hash is part of the options so that driver program caches never serve stale binaries.
    // A CPU device runs a work-group's work-items in turn: K2 prefetches the beliefs it will need next, as
    // the host's belief pass does (crm_kernels.cl).
    const std::string options = "-cl-std=CL1.2 -DCRM_N=" + std::to_string(levels) + " -DCRM_SOURCE_SHA256_" +
                                std::string(kKernelSourceHash).substr(0, 16) +
                                " -DCRM_CHUNK=" + std::to_string(kChunk) +
                                (s.device.cpu ? " -DCRM_PREFETCH_AHEAD=" + std::to_string(kCpuPrefetchAhead) : std::string());
    err = clBuildProgram(s.program, 1, &s.device.device, options.c_str(), nullptr, nullptr);
    if (err != CL_SUCCESS) {
        std::size_t n = 0;
        clGetProgramBuildInfo(s.program, s.device.device, CL_PROGRAM_BUILD_LOG, 0, nullptr, &n);
        std::string log(n, '\0');
        clGetProgramBuildInfo(s.program, s.device.device, CL_PROGRAM_BUILD_LOG, n, &log[0], nullptr);
        throw BackendError("opencl backend: building the kernels for " + s.device.name + " failed: " + cl_error_name(err) +
                           "; build log:\n" + log);
    }
    // Each kernel with the work-group multiple the driver prefers, within its maximum size.
    const char* local_env = std::getenv("CRMAP_OPENCL_LOCAL_SIZE");
    auto make_kernel = [&](const char* name, cl_kernel& kernel, std::size_t& multiple) {
        kernel = clCreateKernel(s.program, name, &err);
        check(err, std::string("clCreateKernel ") + name);
        std::size_t max_size = 1;
        clGetKernelWorkGroupInfo(kernel, s.device.device, CL_KERNEL_PREFERRED_WORK_GROUP_SIZE_MULTIPLE, sizeof(std::size_t),
                                 &multiple, nullptr);
        clGetKernelWorkGroupInfo(kernel, s.device.device, CL_KERNEL_WORK_GROUP_SIZE, sizeof(std::size_t), &max_size, nullptr);
        multiple = std::clamp<std::size_t>(multiple, 1, std::max<std::size_t>(1, max_size));
        if (local_env) multiple = std::size_t(std::max(1, std::atoi(local_env)));
    };
    make_kernel("crm_k1", s.k1, s.k1_multiple);
    make_kernel("crm_k2_resident", s.k2, s.k2_multiple);
    if (s.device.cpu) make_kernel("crm_k2_mixed", s.k2_mixed, s.k2_mixed_multiple);  // enqueue_k2_mixed
    make_kernel("crm_promote", s.promote, s.promote_multiple);
    make_kernel("crm_init_voxels", s.init, s.init_multiple);
    std::size_t init_records_multiple = 1;  // a 2D launch: whole records a work-group
    make_kernel("crm_init_records", s.init_records, init_records_multiple);
    clGetKernelWorkGroupInfo(s.init_records, s.device.device, CL_KERNEL_WORK_GROUP_SIZE, sizeof(std::size_t),
                             &s.init_records_max, nullptr);
    // The device pipeline's kernels, launched with the smallest preferred multiple among them.
    s.pipeline_multiple = 0;
    for (auto [name, kernel] : std::initializer_list<std::pair<const char*, cl_kernel*>>{
             {"crm_scan_sums", &s.scan_sums}, {"crm_scan_partials", &s.scan_partials}, {"crm_scan_apply", &s.scan_apply},
             {"crm_count_steps", &s.count_steps}, {"crm_traverse", &s.traverse}, {"crm_radix_count", &s.radix_count},
             {"crm_radix_scatter", &s.radix_scatter}, {"crm_voxel_heads", &s.voxel_heads},
             {"crm_voxel_ranges", &s.voxel_ranges}, {"crm_rehash", &s.rehash}, {"crm_lookup_voxels", &s.lookup},
             {"crm_insert_blocks", &s.insert_blocks}, {"crm_assign_voxels", &s.assign_voxels},
             {"crm_step_slots", &s.step_slots}, {"crm_mark_dirty", &s.mark_dirty_k}, {"crm_page_starts", &s.page_starts},
             {"crm_voxel_order", &s.voxel_order}, {"crm_widen_flags", &s.widen_flags}, {"crm_list_flagged", &s.list_flagged},
             {"crm_adopt_voxels", &s.adopt}}) {
        std::size_t multiple = 1;
        make_kernel(name, *kernel, multiple);
        s.pipeline_multiple = s.pipeline_multiple == 0 ? multiple : std::min(s.pipeline_multiple, multiple);
    }
    s.skipped.ensure(s.ctx, s.queue, sizeof(cl_int), 0, s.max_alloc, "skip count");
    fill_buffer<float>(s.queue, s.ctx, s.log8_table, CRM_LOG8_TABLE, "log8 table", s.moved,
                       [&](float* p) { std::memcpy(p, detail::log8_table(), CRM_LOG8_TABLE * sizeof(float)); });
    std::vector<float> lv(static_cast<std::size_t>(levels));
    for (int j = 0; j < levels; ++j) lv[std::size_t(j)] = crm_level(j, levels);
    fill_buffer<float>(s.queue, s.ctx, s.levels_buf, lv.size(), "levels", s.moved,
                       [&](float* p) { std::memcpy(p, lv.data(), lv.size() * sizeof(float)); });
}

OpenClBackend::Probe OpenClBackend::probe(const std::string& spec) {
    const Candidate c = pick_device(spec);
    return {c.name, c.cpu};
}

OpenClBackend::~OpenClBackend() {
    // Hands the map back with every update: the host holds the only copy from now on. A device lost
    // at this point leaves the host's values of the last pull (a destructor cannot report it).
    if (!s_ || !s_->attached) return;
    const MapImpl* map = s_->attached;
    try {
        pull(*map);
    } catch (const BackendError&) {
    }
    if (map->device == this) map->device = nullptr;
    s_->attached = nullptr;
}

std::string OpenClBackend::device_name() const { return s_->device.name; }
int OpenClBackend::levels() const { return s_->levels; }

OpenClBackend::Transfers OpenClBackend::transfers() const { return s_->moved; }
std::size_t OpenClBackend::memory_bytes() const { return s_->own_bytes(); }

namespace {

// One work-item per element, in work-groups of the kernel's preferred size multiple (queried from the
// driver, never assumed); the kernels ignore the padding work-items.
void launch(cl_command_queue q, cl_kernel k, std::size_t n, std::size_t local, const char* what, cl_event* done = nullptr) {
    if (n == 0) return;
    const std::size_t global = (n + local - 1) / local * local;
    check(clEnqueueNDRangeKernel(q, k, 1, nullptr, &global, &local, 0, nullptr, done), what);
}

// Sets a kernel's arguments in order.
struct Args {
    cl_kernel k;
    const char* what;
    cl_uint i = 0;
    template <class T>
    Args& operator()(const T& v) {
        check(clSetKernelArg(k, i++, sizeof(T), &v), what);
        return *this;
    }
};

void parallel(std::size_t count, const std::function<void(std::size_t)>& body) {
    tbb::parallel_for(tbb::blocked_range<std::size_t>(0, count, 4096), [&](const tbb::blocked_range<std::size_t>& r) {
        for (std::size_t i = r.begin(); i < r.end(); ++i) body(i);
    });
}

int storage_code(BeliefStorage storage) {
    return storage == BeliefStorage::Float16 ? 1 : storage == BeliefStorage::Log8 ? 2 : 0;
}

void write_buffer(cl_command_queue q, cl_mem mem, std::size_t offset, std::size_t bytes, const void* src, const char* what,
                  OpenClBackend::Transfers& moved) {
    if (bytes == 0) return;
    moved.to_device += bytes;
    check(clEnqueueWriteBuffer(q, mem, CL_TRUE, offset, bytes, src, 0, nullptr, nullptr), std::string("upload of ") + what);
}

// Makes the host's bytes of a buffer over host memory (CL_MEM_USE_HOST_PTR) current with what the kernels
// wrote, once they have run: a blocking map for reading, then its unmap (nothing moves where the memory is
// shared).
void make_host_current(cl_command_queue q, cl_mem mem, std::size_t bytes, const char* what) {
    if (!mem || bytes == 0) return;
    cl_int err = CL_SUCCESS;
    void* p = clEnqueueMapBuffer(q, mem, CL_TRUE, CL_MAP_READ, 0, bytes, 0, nullptr, nullptr, &err);
    check(err, std::string("mapping ") + what + " after a batch");
    check(clEnqueueUnmapMemObject(q, mem, p, 0, nullptr, nullptr), std::string("unmapping ") + what);
}

void read_buffer(cl_command_queue q, cl_mem mem, std::size_t offset, std::size_t bytes, void* dst, const char* what,
                 OpenClBackend::Transfers& moved) {
    if (bytes == 0) return;
    moved.from_device += bytes;
    check(clEnqueueReadBuffer(q, mem, CL_TRUE, offset, bytes, dst, 0, nullptr, nullptr), std::string("read-back of ") + what);
}

}  // namespace

void OpenClBackend::attach(MapImpl& map) {
    State& s = *s_;
    if (s.attached == &map && map.device == this) return;
    if (map.device) map.release_device();  // another device's copy: back to the host first
    if (const MapImpl* old = s.attached) {   // a map this backend held before: hand it back
        pull(*old);
        if (old->device == this) old->device = nullptr;
        forget(*old);
    }
    // A full upload: from now on the device's copy is the one batches update.
    const std::size_t n = map.size(), rec = map.pool.record_bytes();
    s.voxels = s.histograms = 0;
    s.pool.release();
    s.pool.records = device_page_records(rec, s.max_alloc);
    s.pool.page_bytes = s.pool.records * rec;
    s.pool.ensure(s.ctx, map.pool.size());
    s.mean.ensure(s.ctx, s.queue, std::max<std::size_t>(n * sizeof(float), 1), 0, s.max_alloc, "means");
    if (map.caches_variance()) s.var.ensure(s.ctx, s.queue, std::max<std::size_t>(n * sizeof(float), 1), 0, s.max_alloc, "variances");
    if (map.tiered()) {
        s.compact.ensure(s.ctx, s.queue, std::max<std::size_t>(n * sizeof(crm_compact), 1), 0, s.max_alloc, "compact records");
        s.hist.ensure(s.ctx, s.queue, std::max<std::size_t>(n * sizeof(std::int32_t), 1), 0, s.max_alloc, "histogram index");
    }
    for_pool_pieces(0, map.pool.size(), s.pool.records, [&](std::size_t a, std::size_t b, std::size_t page, std::size_t at) {
        write_buffer(s.queue, s.pool.pages[page], at * rec, (b - a) * rec, map.pool.bytes(a), "beliefs", s.moved);
    });
    write_buffer(s.queue, s.mean.mem, 0, n * sizeof(float), map.mean.data(), "means", s.moved);
    if (map.caches_variance()) write_buffer(s.queue, s.var.mem, 0, n * sizeof(float), map.var.data(), "variances", s.moved);
    if (map.tiered()) {
        write_buffer(s.queue, s.compact.mem, 0, n * sizeof(crm_compact), map.compact.data(), "compact records", s.moved);
        write_buffer(s.queue, s.hist.mem, 0, n * sizeof(std::int32_t), map.hist.data(), "histogram index", s.moved);
        fill_buffer<float>(s.queue, s.ctx, s.tier_table, map.tier_table.size(), "tier table", s.moved,
                           [&](float* p) { std::memcpy(p, map.tier_table.data(), map.tier_table.size() * sizeof(float)); });
    }
    fill_buffer<unsigned char>(s.queue, s.ctx, s.prior_record, rec, "prior record", s.moved,
                               [&](unsigned char* p) { std::memcpy(p, map.prior_record.data(), rec); });
    s.voxels = n;
    s.histograms = map.pool.size();
    s.dirty_slots.clear();
    s.dirty_pool.clear();
    s.dirty.store(false);
    upload_index(map);
    s.attached = &map;
    map.device = this;
}

void OpenClBackend::grow(MapImpl& map, const Batch* batch) {
    // The voxels the host created for this batch, made on the device from the prior and entered into the
    // device index.
    State& s = *s_;
    const std::size_t n = map.size(), first = s.voxels;
    if (n <= first) return;
    make_prior_voxels(map, first, n - first);
    if (batch) adopt_host_voxels(map, *batch, first);
    s.voxels = s.log_first = n;
    if (!map.tiered()) s.histograms = n;
}

namespace {

// Whether the kernels can use a batch's array at `p` where it lies: where the map is used in place (the
// device shares the host's memory) and `p` meets the device's alignment.
bool usable_in_place(const OpenClBackend::State& s, const void* p) {
    return s.zero_copy && reinterpret_cast<std::uintptr_t>(p) % s.base_align == 0;
}

// A batch's array `v` (its first `count` elements) as a buffer the kernels read: usable in place, the
// array itself, wrapped until the batch ends (`view`, released with the map's wrappers); else a copy in
// `staging`, counted as moved to the device.
template <class T, class A>
cl_mem batch_array(OpenClBackend::State& s, DeviceArray& view, Buffer& staging, const std::vector<T, A>& v, std::size_t count,
                   const char* what) {
    if (usable_in_place(s, v.data())) {
        view.wrap(s.ctx, const_cast<T*>(v.data()), count * sizeof(T), what);
        return view.mem;
    }
    fill_buffer<T>(s.queue, s.ctx, staging, count, what, s.moved, [&](T* p) {
        if (count > 0) std::memcpy(p, v.data(), count * sizeof(T));
    });
    return staging.mem;
}

}  // namespace

void OpenClBackend::enqueue_ray_pass(const MapImpl& map, const Batch& b, bool resident) {
    State& s = *s_;
    const std::size_t n_steps = b.num_steps(), n_rays = b.rays.size();
    cl_mem rays = nullptr, steps = nullptr;
    if (resident) {
        // K1 reads the resident means by slot; the batch's rays and steps as they are.
        rays = batch_array(s, s.batch_rays, s.rays, b.rays, n_rays, "rays");
        steps = batch_array(s, s.batch_steps, s.steps, b.steps, n_steps, "steps");
    } else {
        fill_buffer<crm_ray>(s.queue, s.ctx, s.rays, n_rays, "rays", s.moved,
                             [&](crm_ray* p) { std::memcpy(p, b.rays.data(), n_rays * sizeof(crm_ray)); });
        // K1 reads means the host gathered per step; its steps index them by their own position.
        fill_buffer<crm_step>(s.queue, s.ctx, s.steps, n_steps, "steps", s.moved, [&](crm_step* p) {
            parallel(n_steps, [&](std::size_t k) { p[k] = crm_step{std::int32_t(k), b.steps[k].r_m}; });
        });
        fill_buffer<float>(s.queue, s.ctx, s.step_mean, n_steps, "means", s.moved, [&](float* p) {
            parallel(n_steps, [&](std::size_t k) { p[k] = map.mean[std::size_t(b.steps[k].slot)]; });
        });
        rays = s.rays.mem;  // as the fills left them: a buffer that had to grow is a new one
        steps = s.steps.mem;
    }
    s.scratch.reserve(s.ctx, 2 * n_steps * sizeof(double));
    s.factors.reserve(s.ctx, n_steps * sizeof(crm_factor));
    const cl_uint rays_u = cl_uint(n_rays);
    Args{s.k1, "crm_k1 arguments"}(rays)(rays_u)(steps)(resident ? s.mean.mem : s.step_mean.mem)(s.scratch.mem)(
        s.factors.mem);
    s.k1_done.reset();
    launch(s.queue, s.k1, n_rays, s.k1_multiple, "crm_k1 launch", &s.k1_done.e);
}

void OpenClBackend::read_factors(Batch& b) {
    State& s = *s_;
    const std::size_t n_steps = b.num_steps();
    b.factors.resize(n_steps);
    read_buffer(s.queue, s.factors.mem, 0, n_steps * sizeof(crm_factor), b.factors.data(), "factors", s.moved);
}

void OpenClBackend::ray_pass(const MapImpl& map, Batch& b) {
    enqueue_ray_pass(map, b, false);
    read_factors(b);
    b.none_steps = 0;
}


void OpenClBackend::wrap(MapImpl& map, bool tables) {
    State& s = *s_;
    const std::size_t n = map.size();
    s.pool.release();
    s.pool.records = BeliefPool::kPageVoxels;
    s.pool.page_bytes = map.pool.page_bytes();
    s.pool.wrap(s.ctx, map.pool);
    s.mean.wrap(s.ctx, map.mean.data(), n * sizeof(float), "means");
    if (map.caches_variance()) s.var.wrap(s.ctx, map.var.data(), n * sizeof(float), "variances");
    if (map.tiered()) {
        s.compact.wrap(s.ctx, map.compact.data(), n * sizeof(crm_compact), "compact records");
        s.hist.wrap(s.ctx, map.hist.data(), n * sizeof(std::int32_t), "histogram index");
        if (tables)
            fill_buffer<float>(s.queue, s.ctx, s.tier_table, map.tier_table.size(), "tier table", s.moved, [&](float* p) {
                std::memcpy(p, map.tier_table.data(), map.tier_table.size() * sizeof(float));
            });
    }
    s.voxels = n;
    s.histograms = map.pool.size();
}

void OpenClBackend::unwrap() {
    State& s = *s_;
    // The map's bytes made current on the host; then the wrappers go, so that the host may change its
    // arrays until the next batch.
    for (cl_mem m : s.pool.pages) make_host_current(s.queue, m, s.pool.page_bytes, "the map's pool");
    for (DeviceArray* a : {&s.mean, &s.var, &s.compact, &s.hist}) make_host_current(s.queue, a->mem, a->bytes, "the map's arrays");
    check(clFinish(s.queue), "clFinish after a batch");
    s.release_map_buffers();
}

void OpenClBackend::abandon() noexcept {
    State& s = *s_;
    clFinish(s.queue);  // whatever was enqueued has run (or the device is lost) before the host goes on
    if (s.zero_copy) {
        try {
            settle_promotions();
        } catch (...) {  // the device is lost: the host keeps what the promotions left
        }
        s.release_map_buffers();
        s.release_index();  // it may hold a batch half made: rebuilt at the next batch
        return;
    }
    // A device copy that a batch failed on may hold a batch half made (voxels in the device index beyond
    // the counts the host knows): what the counts cover comes back, and the copy goes; the next batch
    // uploads the map again.
    const MapImpl* map = s.attached;
    if (!map) return;
    try {
        pull(*map);
        settle_promotions();
    } catch (...) {
    }
    s.promotions = {};
    if (map->device == this) map->device = nullptr;
    forget(*map);
}

// A batch failed with promotions in flight (its device work finished, and a device copy pulled): the
// promoted voxels whose crm_promote ran keep their histograms; the others stay compact, holding the
// factors their records absorbed, with the cached mean refreshed from the record; the pool drops the
// records after the last one a voxel holds.
void OpenClBackend::settle_promotions() {
    State& s = *s_;
    State::Promotions p = std::move(s.promotions);
    s.promotions = {};
    if (!p.map || p.count == 0) return;
    MapImpl& map = *p.map;
    if (p.slots.empty()) {  // the device's list: voxel k's slot, through the batch's voxel slots
        std::vector<cl_uint> listed(p.count);
        std::vector<std::int32_t> voxel_slot(p.voxels);
        read_buffer(s.queue, p.listed, 0, p.count * sizeof(cl_uint), listed.data(), "promoted voxels", s.moved);
        read_buffer(s.queue, p.voxel_slot, 0, p.voxels * sizeof(std::int32_t), voxel_slot.data(), "voxel slots", s.moved);
        p.slots.resize(p.count);
        for (std::size_t k = 0; k < p.count; ++k) p.slots[k] = voxel_slot[listed[k]];
    }
    std::size_t kept = 0;  // records up to the last one a voxel holds
    for (std::size_t k = 0; k < p.count; ++k) {
        const std::size_t slot = std::size_t(p.slots[k]);
        if (map.hist[slot] == std::int32_t(p.first + k)) {
            kept = k + 1;
            continue;
        }
        map.hist[slot] = -1;
        map.mean[slot] = map.compact_mean(map.compact[slot]);
    }
    map.pool.truncate(p.first + kept);
}

template <class Work>
void OpenClBackend::on_map(MapImpl& map, const Batch* batch, Work&& work) {
    try {
        if (s_->zero_copy) {
            map.release_device();  // another backend's device copy back first: the batch works on the host's arrays
            wrap(map);
            if (batch) adopt_in_place(map, *batch);
        } else {
            attach(map);
            grow(map, batch);
        }
        work();
        if (s_->zero_copy) unwrap();
    } catch (...) {
        // The wrappers go even when a batch fails, so that the host may change or free its arrays.
        abandon();
        throw;
    }
}

double OpenClBackend::run(MapImpl& map, Batch& b, BatchCounts& counts, bool read_back_factors) {
    on_map(map, &b, [&] {
        enqueue_ray_pass(map, b, true);
        b.none_steps = 0;  // K1 marks none steps only in pose-sample groups, which run on the host
        belief_pass(map, b, counts);  // ends with a blocking read: K1 has run
        if (read_back_factors) read_factors(b);
    });
    return s_->k1_done.seconds();
}

void OpenClBackend::apply(MapImpl& map, Batch& b, BatchCounts& counts) {
    on_map(map, &b, [&] {
        State& s = *s_;
        const std::size_t n_steps = b.num_steps();
        fill_buffer<crm_factor>(s.queue, s.ctx, s.factors, n_steps, "factors", s.moved,
                                [&](crm_factor* p) { std::memcpy(p, b.factors.data(), n_steps * sizeof(crm_factor)); });
        belief_pass(map, b, counts);
    });
}

// The device arrays of a batch's belief pass: grouped by voxel (on the host or the device), its factors,
// the touched voxels by pool page, and K2's per-voxel outputs for the lean tier.
struct OpenClBackend::BatchMems {
    cl_mem voxel_slot, voxel_begin, order, factors, voxel_index, taken, promote;
};

namespace {

// The map's side of K2's arguments: its storage and modes, and the buffers of the map's arrays; buffers
// a mode does not use are bound to one it has (the kernels never touch them).
struct K2Map {
    cl_int storage, caches_var, tiered;
    double tolerance;
    cl_mem var, compact, hist, table;
};
K2Map k2_map(const MapImpl& map, const OpenClBackend::State& s) {
    const bool tiered = map.tiered(), caches_var = map.caches_variance();
    return {storage_code(map.pool.storage()),
            caches_var ? 1 : 0,
            tiered ? 1 : 0,
            map.options.compact_tolerance,
            caches_var ? s.var.mem : s.mean.mem,
            tiered ? s.compact.mem : s.mean.mem,
            tiered ? s.hist.mem : s.mean.mem,
            tiered ? s.tier_table.mem : s.levels_buf.mem};
}

}  // namespace

// K2, one launch per pool page: page p's voxels are voxel_index[bucket[p] .. bucket[p + 1]), compact voxels
// (page = number of pages) last.
void OpenClBackend::enqueue_k2(MapImpl& map, const BatchMems& m, const std::size_t* bucket) {
    State& s = *s_;
    const K2Map k = k2_map(map, s);
    const std::size_t n_pages = s.pool.pages.size(), records = s.pool.records;
    for (std::size_t page = 0; page <= n_pages; ++page) {
        const std::size_t count = bucket[page + 1] - bucket[page];
        if (count == 0) continue;
        const cl_uint page_first = cl_uint(page < n_pages ? page * records : 0), index_first = cl_uint(bucket[page]),
                      count_u = cl_uint(count);
        const cl_mem page_mem = page < n_pages ? s.pool.pages[page] : s.mean.mem;
        Args{s.k2, "crm_k2_resident arguments"}(page_mem)(page_first)(k.storage)(s.mean.mem)(k.var)(k.caches_var)(k.compact)(
            k.hist)(k.tiered)(k.tolerance)(m.voxel_index)(index_first)(count_u)(m.voxel_slot)(m.voxel_begin)(m.order)(m.factors)(
            s.levels_buf.mem)(k.table)(s.log8_table.mem)(m.taken)(m.promote)(s.skipped.mem);
        launch(s.queue, s.k2, count, s.k2_multiple, "crm_k2_resident launch");
    }
}

// K2 on a CPU device: every touched voxel in one pass, CRM_K2_MIXED_VOXELS a work-item, histograms and
// compact records alike (crm_k2_mixed), as the host's belief pass visits them; no list by page. Each
// launch takes up to eight pool pages (a map of more pages, one launch per eight, every launch reading
// each voxel's histogram index).
void OpenClBackend::enqueue_k2_mixed(MapImpl& map, const BatchMems& m, std::size_t n_vox) {
    State& s = *s_;
    if (n_vox == 0) return;
    const K2Map k = k2_map(map, s);
    const std::size_t n_pages = s.pool.pages.size();
    const cl_uint records = cl_uint(s.pool.records), voxels = cl_uint(n_vox);
    constexpr std::size_t kPagesPerLaunch = 8;
    for (std::size_t first = 0; first == 0 || first < n_pages; first += kPagesPerLaunch) {
        const std::size_t in_launch = std::min(kPagesPerLaunch, n_pages - std::min(first, n_pages));
        Args args{s.k2_mixed, "crm_k2_mixed arguments"};
        for (std::size_t p = 0; p < kPagesPerLaunch; ++p) args(p < in_launch ? s.pool.pages[first + p] : s.mean.mem);
        args(cl_uint(first))(cl_uint(in_launch))(records)(k.storage)(s.mean.mem)(k.var)(k.caches_var)(k.compact)(k.hist)(
            k.tiered)(k.tolerance)(voxels)(m.voxel_slot)(m.voxel_begin)(m.order)(m.factors)(s.levels_buf.mem)(k.table)(
            s.log8_table.mem)(m.taken)(m.promote)(s.skipped.mem);
        launch(s.queue, s.k2_mixed, (n_vox + CRM_K2_MIXED_VOXELS - 1) / CRM_K2_MIXED_VOXELS, s.k2_mixed_multiple, "crm_k2_mixed launch");
    }
}

// The lean tier's promotions: promoted voxel k (touched voxel promoted[k], ascending) gets pool record
// first + k, one launch per page the records fall in.
void OpenClBackend::enqueue_promote(MapImpl& map, const BatchMems& m, cl_mem promoted, std::size_t n, std::size_t first) {
    State& s = *s_;
    const cl_int storage = storage_code(map.pool.storage());
    const std::size_t records = s.pool.records;
    const cl_uint first_u = cl_uint(first), rec_u = cl_uint(map.pool.record_bytes());
    for (std::size_t k = 0; k < n;) {
        const std::size_t page = (first + k) / records;
        const std::size_t end = std::min(n, (page + 1) * records - first);
        const cl_uint page_first = cl_uint(page * records), k_first = cl_uint(k), count = cl_uint(end - k);
        Args{s.promote, "crm_promote arguments"}(s.pool.pages[page])(page_first)(storage)(rec_u)(s.mean.mem)(s.compact.mem)(
            s.hist.mem)(k_first)(count)(promoted)(first_u)(m.voxel_slot)(m.voxel_begin)(m.order)(m.factors)(s.levels_buf.mem)(
            s.tier_table.mem)(s.log8_table.mem)(m.taken)(s.skipped.mem);
        failure_point("promote", s.failure_points);
        launch(s.queue, s.promote, end - k, s.promote_multiple, "crm_promote launch");
        k = end;
    }
}

void OpenClBackend::belief_pass(MapImpl& map, Batch& b, BatchCounts& counts) {
    State& s = *s_;
    const std::size_t n_steps = b.num_steps(), n_vox = b.num_voxels();
    const cl_mem order = batch_array(s, s.batch_order, s.order, b.order, n_steps, "voxel order"),
                 voxel_begin = batch_array(s, s.batch_voxel_begin, s.voxel_begin, b.voxel_begin, n_vox + 1, "voxel ranges"),
                 voxel_slot = batch_array(s, s.batch_voxel_slot, s.voxel_slot, b.voxel_slot, n_vox, "voxel slots");
    fill_words(s.queue, s.skipped.mem, 0, sizeof(cl_int), 0, "the skip count");
    const bool tiered = map.tiered();
    // The lean tier's promotion flags, written by K2 into the batch's own array where it can (in place).
    cl_mem promote_flags = s.skipped.mem;
    bool flags_in_place = false;
    if (tiered) {
        s.taken.reserve(s.ctx, n_vox * sizeof(crm_u32));
        b.tier_promote.resize(n_vox);
        flags_in_place = usable_in_place(s, b.tier_promote.data());
        if (flags_in_place) {
            s.batch_promote.wrap(s.ctx, b.tier_promote.data(), n_vox, "promotion flags");
            promote_flags = s.batch_promote.mem;
        } else {
            s.promote_flags.reserve(s.ctx, n_vox);
            promote_flags = s.promote_flags.mem;
        }
    }
    const BatchMems mems{voxel_slot, voxel_begin, order, s.factors.mem, s.voxel_index.mem,
                         tiered ? s.taken.mem : s.skipped.mem, promote_flags};
    // Each touched voxel's histogram record before the batch (−1: compact), read by slot out of order:
    // fetched ahead, as the belief pass does.
    auto read_records = [&](std::size_t lo, std::size_t hi) {
        for (std::size_t v = lo; v < hi; ++v) {
            if (tiered && v + kBucketPrefetch < hi) __builtin_prefetch(&map.hist[std::size_t(b.voxel_slot[v + kBucketPrefetch])]);
            b.voxel_record[v] = map.hist_slot(std::size_t(b.voxel_slot[v]));
        }
    };
    const std::size_t n_chunks = (n_vox + kBucketChunk - 1) / kBucketChunk;
    std::vector<std::size_t> bucket;  // page p's voxels: [bucket[p], bucket[p + 1]), compact voxels last
    if (s.device.cpu) {
        // A CPU device takes the voxels as they come (enqueue_k2_mixed); only a device copy needs their
        // records, for the pages the host must copy back.
        if (!s.zero_copy) {
            b.voxel_record.resize(n_vox);
            tbb::parallel_for(std::size_t(0), n_chunks, [&](std::size_t c) {
                read_records(c * kBucketChunk, std::min(n_vox, (c + 1) * kBucketChunk));
            });
        }
    } else {
        // The touched voxels by the page of their histogram, one K2 launch per page: counted and placed in
        // chunks of voxels in parallel, each page's voxels in ascending order.
        const std::size_t n_pages = s.pool.pages.size(), records = s.pool.records, n_buckets = n_pages + 1;
        auto page_of = [&](std::int32_t h) { return h < 0 ? n_pages : std::size_t(h) / records; };
        b.voxel_record.resize(n_vox);
        std::vector<std::size_t> at(n_chunks * n_buckets, 0);  // per chunk and page: its count, then its first place
        tbb::parallel_for(std::size_t(0), n_chunks, [&](std::size_t c) {
            const std::size_t lo = c * kBucketChunk, hi = std::min(n_vox, lo + kBucketChunk);
            read_records(lo, hi);
            for (std::size_t v = lo; v < hi; ++v) ++at[c * n_buckets + page_of(b.voxel_record[v])];
        });
        bucket.assign(n_buckets + 1, n_vox);
        for (std::size_t p = 0, place = 0; p < n_buckets; ++p) {
            bucket[p] = place;
            for (std::size_t c = 0; c < n_chunks; ++c) {
                const std::size_t count = at[c * n_buckets + p];
                at[c * n_buckets + p] = place;
                place += count;
            }
        }
        fill_buffer<crm_u32>(s.queue, s.ctx, s.voxel_index, n_vox, "voxels by page", s.moved, [&](crm_u32* index) {
            tbb::parallel_for(std::size_t(0), n_chunks, [&](std::size_t c) {
                std::size_t* next = &at[c * n_buckets];
                for (std::size_t v = c * kBucketChunk, hi = std::min(n_vox, v + kBucketChunk); v < hi; ++v)
                    index[next[page_of(b.voxel_record[v])]++] = crm_u32(v);
            });
        });
    }
    // What the host must copy back before it next reads these voxels (a device copy), marked before the
    // kernels run, so that a batch that fails part-way is still read back as far as it went.
    mark_dirty(map, b.voxel_slot.data(), n_vox, b.voxel_record.data());
    if (s.device.cpu)
        enqueue_k2_mixed(map, mems, n_vox);
    else
        enqueue_k2(map, mems, bucket.data());
    if (tiered) {
        // Promotions: the host hands out histogram records in ascending voxel order, as promote_voxels
        // does, and the device materialises them, one launch per page they fall in.
        if (flags_in_place)
            make_host_current(s.queue, promote_flags, n_vox, "promotion flags");  // waits for K2
        else
            read_buffer(s.queue, promote_flags, 0, n_vox, b.tier_promote.data(), "promotion flags", s.moved);
        b.promoted.clear();
        for (std::size_t v = 0; v < n_vox; ++v)  // K2 clears the flag of every voxel with a histogram
            if (b.tier_promote[v]) b.promoted.push_back(crm_u32(v));
        if (!b.promoted.empty()) {
            std::vector<std::int32_t> slots(b.promoted.size());
            for (std::size_t k = 0; k < slots.size(); ++k) slots[k] = b.voxel_slot[b.promoted[k]];
            // The device's records first (its memory may be full), then the host's; crm_promote writes each
            // voxel's histogram index as it fills the record.
            if (!s.zero_copy) s.pool.ensure(s.ctx, map.pool.size() + slots.size());
            const std::size_t first_promoted = map.pool.grow(slots.size());
            if (s.zero_copy) s.pool.wrap(s.ctx, map.pool);  // the host's new pages
            s.histograms = map.pool.size();
            s.promotions = {&map, first_promoted, slots.size(), n_vox, slots, nullptr, nullptr};
            mark_dirty(map, slots.data(), slots.size(), nullptr, first_promoted);
            fill_buffer<crm_u32>(s.queue, s.ctx, s.promoted, b.promoted.size(), "promoted voxels", s.moved,
                                 [&](crm_u32* p) { std::memcpy(p, b.promoted.data(), b.promoted.size() * sizeof(crm_u32)); });
            enqueue_promote(map, mems, s.promoted.mem, b.promoted.size(), first_promoted);
        }
    }
    cl_int skipped = 0;
    read_buffer(s.queue, s.skipped.mem, 0, sizeof skipped, &skipped, "skip count", s.moved);  // waits for the kernels
    s.promotions = {};

    counts.updates_skipped += std::size_t(skipped);
    counts.voxel_updates += n_steps - std::size_t(skipped) - b.none_steps;
}

void OpenClBackend::mark_dirty(const MapImpl& map, const std::int32_t* slot, std::size_t n, const std::int32_t* record,
                               std::size_t first_record) {
    State& s = *s_;
    if (s.zero_copy || n == 0) return;
    const std::size_t slot_pages = (map.size() >> kDirtyShift) + 1, pool_pages = (map.pool.size() >> kDirtyShift) + 1;
    s.dirty_slots.resize(std::max(s.dirty_slots.size(), slot_pages), 0);
    s.dirty_pool.resize(std::max(s.dirty_pool.size(), pool_pages), 0);
    for (std::size_t k = 0; k < n; ++k) {
        s.dirty_slots[std::size_t(slot[k]) >> kDirtyShift] = 1;
        const std::int64_t r = record ? std::int64_t(record[k]) : std::int64_t(first_record + k);
        if (r >= 0) s.dirty_pool[std::size_t(r) >> kDirtyShift] = 1;
    }
    s.dirty.store(true, std::memory_order_release);
}

void OpenClBackend::pull(const MapImpl& map) {
    State& s = *s_;
    if (s.attached != &map || !s.dirty.load(std::memory_order_acquire)) return;
    std::lock_guard<std::mutex> lock(s.pull_mutex);
    if (!s.dirty.load(std::memory_order_relaxed)) return;
    // The host's arrays are a cache of the device's here: const readers bring them up to date (the
    // threading contract keeps writers out meanwhile; the mutex orders concurrent readers).
    MapImpl& host = const_cast<MapImpl&>(map);
    const std::size_t rec = host.pool.record_bytes();
    // The voxels the device made since the last pull: into the index grid under the slots the device gave
    // them (their values come with the dirty pages below, which hold every voxel a batch touched).
    if (s.voxels > host.size()) {
        const std::size_t first = host.size(), n = s.voxels - first;
        index_logged_voxels(host, first, n);
        host.add_prior_voxels(n, true);
        s.log_first = s.voxels;
    }
    if (s.histograms > host.pool.size()) host.pool.grow(s.histograms - host.pool.size());
    merge_device_dirty();
    // Runs of dirty pages [p, q), copied back array by array.
    auto for_runs = [](const std::vector<unsigned char>& dirty, std::size_t limit, auto&& copy) {
        for (std::size_t p = 0; p < dirty.size();) {
            if (!dirty[p]) {
                ++p;
                continue;
            }
            std::size_t q = p;
            while (q < dirty.size() && dirty[q]) ++q;
            const std::size_t lo = p << kDirtyShift, hi = std::min(limit, q << kDirtyShift);
            if (lo < hi) copy(lo, hi);
            p = q;
        }
    };
    // The beliefs first: a read that fails part-way then leaves no histogram index pointing at a record
    // not copied yet.
    for_runs(s.dirty_pool, s.histograms, [&](std::size_t lo, std::size_t hi) {
        for_pool_pieces(lo, hi, s.pool.records, [&](std::size_t a, std::size_t b, std::size_t page, std::size_t at) {
            read_buffer(s.queue, s.pool.pages[page], at * rec, (b - a) * rec, host.pool.bytes(a), "beliefs", s.moved);
        });
    });
    for_runs(s.dirty_slots, s.voxels, [&](std::size_t lo, std::size_t hi) {
        read_buffer(s.queue, s.mean.mem, lo * sizeof(float), (hi - lo) * sizeof(float), host.mean.data() + lo, "means", s.moved);
        if (host.caches_variance())
            read_buffer(s.queue, s.var.mem, lo * sizeof(float), (hi - lo) * sizeof(float), host.var.data() + lo, "variances",
                        s.moved);
        if (host.tiered()) {
            read_buffer(s.queue, s.compact.mem, lo * sizeof(crm_compact), (hi - lo) * sizeof(crm_compact),
                        host.compact.data() + lo, "compact records", s.moved);
            // The device hands out the histograms of its batches' promotions.
            read_buffer(s.queue, s.hist.mem, lo * sizeof(std::int32_t), (hi - lo) * sizeof(std::int32_t), host.hist.data() + lo,
                        "histogram index", s.moved);
        }
    });
    std::fill(s.dirty_slots.begin(), s.dirty_slots.end(), 0);
    std::fill(s.dirty_pool.begin(), s.dirty_pool.end(), 0);
    s.dirty.store(false, std::memory_order_release);
}

void OpenClBackend::forget(const MapImpl& map) {
    State& s = *s_;
    if (s.attached != &map) return;
    s.attached = nullptr;
    s.voxels = s.histograms = 0;
    s.dirty_slots.clear();
    s.dirty_pool.clear();
    s.dirty.store(false);
    s.release_map_buffers();  // the device's memory back
    s.release_index();
}

// ---- The device pipeline (copy mode; crm_pipeline.cl) --------------------------------------------

bool OpenClBackend::whole_batches() const { return s_->whole_batches; }

// Exclusive prefix sums of n uints (in → out, which may be in), the total into counter `at`: the sums of
// chunks of kChunk, their own prefix sums (one work-item for at most kChunk of them, else the same scan
// one level up, so no work-item walks more than kChunk values), then each chunk's.
void OpenClBackend::scan(cl_mem in, std::size_t n, cl_mem out, unsigned at, int level) {
    State& s = *s_;
    const std::size_t chunks = chunks_of(n);
    DeviceArray& partial = s.d_partial[level];  // n < 2^32: three levels suffice
    s.temporary(partial, chunks * sizeof(cl_uint), "scan partials");
    const cl_uint n_u = cl_uint(n), chunks_u = cl_uint(chunks), at_u = cl_uint(at);
    Args{s.scan_sums, "crm_scan_sums arguments"}(in)(n_u)(partial.mem);
    launch(s.queue, s.scan_sums, chunks, s.pipeline_multiple, "crm_scan_sums launch");
    if (chunks > kChunk) {
        scan(partial.mem, chunks, partial.mem, at, level + 1);
    } else {
        Args{s.scan_partials, "crm_scan_partials arguments"}(partial.mem)(chunks_u)(s.d_counters.mem)(at_u);
        launch(s.queue, s.scan_partials, 1, 1, "crm_scan_partials launch");
    }
    Args{s.scan_apply, "crm_scan_apply arguments"}(in)(n_u)(partial.mem)(out);
    launch(s.queue, s.scan_apply, chunks, s.pipeline_multiple, "crm_scan_apply launch");
}

// Sorts the n (key, value) pairs in keys[at], vals[at] by the low key_bits bits of the key, stably, 8 bits
// a pass, between the two buffers of each; `at` says which buffer holds the result.
void OpenClBackend::sort_by_key(cl_mem* keys, cl_mem* vals, std::size_t n, unsigned key_bits, int& at) {
    State& s = *s_;
    const std::size_t chunks = chunks_of(n);
    s.temporary(s.d_radix, chunks * kRadixDigits * sizeof(cl_uint), "radix counts");
    const cl_uint n_u = cl_uint(n), chunks_u = cl_uint(chunks);
    for (unsigned shift = 0; shift < key_bits; shift += 8) {
        const cl_uint shift_u = shift;
        Args{s.radix_count, "crm_radix_count arguments"}(keys[at])(n_u)(shift_u)(chunks_u)(s.d_radix.mem);
        launch(s.queue, s.radix_count, chunks, s.pipeline_multiple, "crm_radix_count launch");
        scan(s.d_radix.mem, chunks * kRadixDigits, s.d_radix.mem, kCounters - 1);  // in place
        Args{s.radix_scatter, "crm_radix_scatter arguments"}(keys[at])(vals[at])(n_u)(shift_u)(chunks_u)(s.d_radix.mem)(
            keys[1 - at])(vals[1 - at]);
        launch(s.queue, s.radix_scatter, chunks, s.pipeline_multiple, "crm_radix_scatter launch");
        at = 1 - at;
    }
}

// Room in the device index for `count` blocks (the new ones' slots −1), and a hash for them (ensure_hash).
void OpenClBackend::ensure_blocks(std::size_t count) {
    State& s = *s_;
    const std::size_t slot_bytes = kBlockVoxels * sizeof(cl_int);
    if (count > s.blocks) {
        s.block_slots.ensure(s.ctx, s.queue, count * slot_bytes, s.blocks * slot_bytes, s.max_alloc, "device index blocks");
        s.block_keys.ensure(s.ctx, s.queue, count * sizeof(cl_int4), s.blocks * sizeof(cl_int4), s.max_alloc,
                            "device index block keys");
        fill_words(s.queue, s.block_slots.mem, s.blocks * slot_bytes, (count - s.blocks) * slot_bytes, -1, "new index blocks");
    }
    ensure_hash(count);
}

// A hash at most half full for `count` blocks; a grown one is rebuilt on the device from the keys of the
// blocks the index holds.
void OpenClBackend::ensure_hash(std::size_t count) {
    State& s = *s_;
    if (s.table_capacity > 0 && 2 * count <= s.table_capacity) return;
    std::size_t capacity = 1024;
    while (capacity < 4 * count) capacity *= 2;
    if (capacity > std::size_t(1) << 31)
        throw BackendError("opencl backend: the device index would need more than 2^31 hash entries");
    s.table_key.release();
    s.table_id.release();
    s.table_key.ensure(s.ctx, s.queue, capacity * sizeof(cl_int4), 0, s.max_alloc, "device index hash keys");
    s.table_id.ensure(s.ctx, s.queue, capacity * sizeof(cl_int), 0, s.max_alloc, "device index hash");
    fill_words(s.queue, s.table_id.mem, 0, capacity * sizeof(cl_int), -1, "the device index hash");
    s.table_capacity = capacity;
    const cl_uint zero = 0, blocks_u = cl_uint(s.blocks), mask = cl_uint(capacity - 1);
    Args{s.rehash, "crm_rehash arguments"}(s.block_keys.mem)(zero)(blocks_u)(s.table_key.mem)(s.table_id.mem)(mask);
    launch(s.queue, s.rehash, s.blocks, s.pipeline_multiple, "crm_rehash launch");
}

// The device index of `map` as the host holds it (attached, or used in place after the host changed its
// voxels): one block per leaf of the host's index grid, the old index let go.
void OpenClBackend::upload_index(const MapImpl& map) {
    State& s = *s_;
    s.release_index();
    std::vector<cl_int4> keys;
    std::vector<cl_int> slots;
    for (auto leaf = map.index->tree().cbeginLeaf(); leaf; ++leaf) {
        const openvdb::Coord o = leaf->origin();  // a multiple of 8
        keys.push_back(cl_int4{{o.x() / 8, o.y() / 8, o.z() / 8, 0}});
        for (openvdb::Index k = 0; k < kBlockVoxels; ++k) slots.push_back(leaf->isValueOn(k) ? leaf->getValue(k) : -1);
    }
    const std::size_t slot_bytes = kBlockVoxels * sizeof(cl_int);
    s.block_slots.ensure(s.ctx, s.queue, keys.size() * slot_bytes, 0, s.max_alloc, "device index blocks");
    s.block_keys.ensure(s.ctx, s.queue, keys.size() * sizeof(cl_int4), 0, s.max_alloc, "device index block keys");
    write_buffer(s.queue, s.block_keys.mem, 0, keys.size() * sizeof(cl_int4), keys.data(), "device index block keys", s.moved);
    write_buffer(s.queue, s.block_slots.mem, 0, slots.size() * sizeof(cl_int), slots.data(), "device index blocks", s.moved);
    s.blocks = keys.size();
    ensure_hash(s.blocks);  // built from the keys just uploaded
    s.log_first = map.size();
    s.indexed = &map;
    s.indexed_topology = map.topology;
}

// Voxels [first, first + count) made on the device from the prior (their records too, without the tier).
void OpenClBackend::make_prior_voxels(const MapImpl& map, std::size_t first, std::size_t count) {
    State& s = *s_;
    const std::size_t n = first + count, rec = map.pool.record_bytes();
    s.mean.ensure(s.ctx, s.queue, n * sizeof(float), first * sizeof(float), s.max_alloc, "means");
    if (map.caches_variance()) s.var.ensure(s.ctx, s.queue, n * sizeof(float), first * sizeof(float), s.max_alloc, "variances");
    if (map.tiered()) {
        s.compact.ensure(s.ctx, s.queue, n * sizeof(crm_compact), first * sizeof(crm_compact), s.max_alloc, "compact records");
        s.hist.ensure(s.ctx, s.queue, n * sizeof(std::int32_t), first * sizeof(std::int32_t), s.max_alloc, "histogram index");
    } else {
        s.pool.ensure(s.ctx, n);  // s.histograms follows s.voxels when the caller commits them
    }
    const cl_uint first_u = cl_uint(first), count_u = cl_uint(count);
    const cl_int tiered = map.tiered() ? 1 : 0, caches_var = map.caches_variance() ? 1 : 0;
    Args{s.init, "crm_init_voxels arguments"}(first_u)(count_u)(tiered)(s.mean.mem)(map.caches_variance() ? s.var.mem : s.mean.mem)(
        caches_var)(map.tiered() ? s.compact.mem : s.mean.mem)(map.tiered() ? s.hist.mem : s.mean.mem)(map.prior_mean)(
        map.prior_var);
    launch(s.queue, s.init, count, s.init_multiple, "crm_init_voxels launch");
    // Without the tier each new voxel's histogram (pool record = slot), one launch per page.
    for (std::size_t a = first; a < n && !map.tiered();) {
        const std::size_t page = a / s.pool.records, b = std::min(n, (page + 1) * s.pool.records);
        const cl_uint record_first = cl_uint(a - page * s.pool.records), records = cl_uint(b - a), rec_u = cl_uint(rec);
        Args{s.init_records, "crm_init_records arguments"}(s.pool.pages[page])(record_first)(records)(rec_u)(s.prior_record.mem);
        // Work-item (word, record); a work-group holds whole records, about 256 words.
        const std::size_t words = rec % 4 == 0 ? rec / 4 : rec;
        const std::size_t per_group = std::max<std::size_t>(1, std::min(s.init_records_max / words, 256 / words + 1));
        const std::size_t local[2] = {words, per_group}, global[2] = {words, (b - a + per_group - 1) / per_group * per_group};
        const bool fits = words <= s.init_records_max;  // else the driver's work-groups
        check(clEnqueueNDRangeKernel(s.queue, s.init_records, 2, nullptr, global, fits ? local : nullptr, 0, nullptr, nullptr),
              "crm_init_records launch");
        a = b;
    }
}

bool OpenClBackend::run_rays(MapImpl& map, const RayInput* in, std::size_t count, BatchCounts& counts, PipelineStats& st) {
    State& s = *s_;
    const double vs = map.options.voxel_size_m, inv = 1.0 / vs;
    // Where the batch's voxels can lie: the voxels of every segment's ends, two voxels wider (the DDA's
    // last voxel is the end's, up to rounding), with the base on a block corner.
    std::int64_t lo[3] = {INT64_MAX, INT64_MAX, INT64_MAX}, hi[3] = {INT64_MIN, INT64_MIN, INT64_MIN};
    std::uint64_t bound = 0;
    for (std::size_t i = 0; i < count; ++i) {
        const RayInput& r = in[i];
        const double o[3] = {r.origin_world.x, r.origin_world.y, r.origin_world.z};
        const double d[3] = {r.direction_world.x, r.direction_world.y, r.direction_world.z};
        for (int a = 0; a < 3; ++a)
            for (const double x : {o[a], o[a] + d[a] * r.extent_m}) {
                const auto v = std::int64_t(std::floor(shifted_index_coordinate(x, inv)));
                lo[a] = std::min(lo[a], v - 2);
                hi[a] = std::max(hi[a], v + 2);
            }
        bound += max_traversal_steps(r.extent_m, vs);
    }
    if (count == 0) return true;
    // The scans run over whole chunks of steps, counted in 32 bits.
    if (bound > std::uint64_t(UINT32_MAX) - kChunk)
        throw ConfigError("a batch may cross more than 2^32 - 256 voxel steps; lower max_rays_per_batch");
    cl_int base[3];
    unsigned bits = 3;  // at least a block's offset
    for (int a = 0; a < 3; ++a) {
        base[a] = cl_int((lo[a] >= 0 ? lo[a] : lo[a] - 7) / 8 * 8);
        bits = std::max(bits, bits_below(std::size_t(hi[a] - base[a]) + 1));
    }
    if (bits > kMaxKeyBits) return false;

    const auto t0 = std::chrono::steady_clock::now();
    auto last = t0;
    auto lap = [&](double& into) {
        check(clFinish(s.queue), "clFinish in the device pipeline");
        const auto now = std::chrono::steady_clock::now();
        into += std::chrono::duration<double>(now - last).count();
        last = now;
    };
    std::uint32_t counters[kCounters] = {};
    auto read_counters = [&](cl_uint first, cl_uint n) {
        read_buffer(s.queue, s.d_counters.mem, first * sizeof(cl_uint), n * sizeof(cl_uint), counters + first, "counters",
                    s.moved);
    };
    const std::size_t n_rays = count;
    const cl_uint rays_u = cl_uint(n_rays);

    on_map(map, nullptr, [&] {
        if (s.zero_copy && (s.indexed != &map || s.indexed_topology != map.topology)) {
            upload_index(map);  // in place, of the map as the host holds it now
        }
        s.temporary(s.d_counters, kCounters * sizeof(cl_uint), "counters");
        // The rays in: 48 bytes each, with the batch's distinct origins and forward models, copied into
        // device memory once (both traversal passes read them).
        std::vector<crm_ray_in> rays(n_rays);
        std::vector<crm_ray> models;
        std::vector<Vec3> origin_list;
        for (std::size_t i = 0; i < n_rays; ++i) {
            const RayInput& r = in[i];
            crm_ray model = r.model;
            model.z = 0.0;
            model.step_begin = model.step_count = 0;
            model.reserved = 0;
            rays[i].direction[0] = r.direction_world.x;
            rays[i].direction[1] = r.direction_world.y;
            rays[i].direction[2] = r.direction_world.z;
            rays[i].extent_m = r.extent_m;
            rays[i].z = r.model.z;
            rays[i].origin = recent_index(origin_list, r.origin_world,
                                          [](const Vec3& a, const Vec3& b) { return a.x == b.x && a.y == b.y && a.z == b.z; });
            rays[i].model =
                recent_index(models, model, [](const crm_ray& a, const crm_ray& b) { return std::memcmp(&a, &b, sizeof a) == 0; });
        }
        std::vector<double> origins;
        for (const Vec3& o : origin_list) origins.insert(origins.end(), {o.x, o.y, o.z});
        s.temporary(s.d_rays_in, n_rays * sizeof(crm_ray_in), "rays");
        s.temporary(s.d_origins, origins.size() * sizeof(double), "ray origins");
        s.temporary(s.d_models, models.size() * sizeof(crm_ray), "ray models");
        write_buffer(s.queue, s.d_rays_in.mem, 0, n_rays * sizeof(crm_ray_in), rays.data(), "rays", s.moved);
        write_buffer(s.queue, s.d_origins.mem, 0, origins.size() * sizeof(double), origins.data(), "ray origins", s.moved);
        write_buffer(s.queue, s.d_models.mem, 0, models.size() * sizeof(crm_ray), models.data(), "ray models", s.moved);

        // Traversal: steps counted per ray, laid out by a prefix sum, then written.
        s.temporary(s.d_counts, n_rays * sizeof(cl_uint), "step counts");
        s.temporary(s.d_begin, n_rays * sizeof(cl_uint), "step ranges");
        Args{s.count_steps, "crm_count_steps arguments"}(s.d_rays_in.mem)(rays_u)(s.d_origins.mem)(vs)(s.d_counts.mem);
        launch(s.queue, s.count_steps, n_rays, s.pipeline_multiple, "crm_count_steps launch");
        scan(s.d_counts.mem, n_rays, s.d_begin.mem, kSteps);
        read_counters(kSteps, 1);
        const std::size_t n_steps = counters[kSteps];
        const cl_uint steps_u = cl_uint(n_steps), bits_u = bits;
        for (int k = 0; k < 2; ++k) {
            s.temporary(s.d_keys[k], n_steps * sizeof(cl_ulong), "step keys");
            s.temporary(s.d_vals[k], n_steps * sizeof(cl_uint), "step order");
        }
        s.temporary(s.d_rays, n_rays * sizeof(crm_ray), "rays");
        s.temporary(s.d_steps, n_steps * sizeof(crm_step), "steps");
        Args{s.traverse, "crm_traverse arguments"}(s.d_rays_in.mem)(rays_u)(s.d_origins.mem)(s.d_models.mem)(vs)(s.d_begin.mem)(
            base[0])(base[1])(base[2])(bits_u)(s.d_rays.mem)(s.d_steps.mem)(s.d_keys[0].mem)(s.d_vals[0].mem);
        launch(s.queue, s.traverse, n_rays, s.pipeline_multiple, "crm_traverse launch");
        lap(st.traverse_s);

        // Grouping: a stable sort by voxel key, then the touched voxels and their ranges.
        int at = 0;
        cl_mem step_keys[2] = {s.d_keys[0].mem, s.d_keys[1].mem}, step_vals[2] = {s.d_vals[0].mem, s.d_vals[1].mem};
        sort_by_key(step_keys, step_vals, n_steps, 3 * bits, at);
        cl_mem keys = s.d_keys[at].mem, order = s.d_vals[at].mem;
        s.temporary(s.d_head, n_steps * sizeof(cl_uint), "voxel heads");
        s.temporary(s.d_rank, n_steps * sizeof(cl_uint), "voxel ranks");
        Args{s.voxel_heads, "crm_voxel_heads arguments"}(keys)(steps_u)(s.d_head.mem);
        launch(s.queue, s.voxel_heads, n_steps, s.pipeline_multiple, "crm_voxel_heads launch");
        scan(s.d_head.mem, n_steps, s.d_rank.mem, kVoxels);
        read_counters(kVoxels, 1);
        const std::size_t n_vox = counters[kVoxels];
        const cl_uint vox_u = cl_uint(n_vox), at_voxels = kVoxels;
        s.temporary(s.d_voxel_begin, (n_vox + 1) * sizeof(cl_uint), "voxel ranges");
        s.temporary(s.d_voxel_key, n_vox * sizeof(cl_ulong), "voxel keys");
        Args{s.voxel_ranges, "crm_voxel_ranges arguments"}(keys)(steps_u)(s.d_head.mem)(s.d_rank.mem)(s.d_counters.mem)(
            at_voxels)(s.d_voxel_begin.mem)(s.d_voxel_key.mem);
        launch(s.queue, s.voxel_ranges, n_steps, s.pipeline_multiple, "crm_voxel_ranges launch");
        lap(st.bucket_s);
        st.voxels_touched += n_vox;

        // Slots: looked up in the device index; new voxels (ascending by key) and new blocks made.
        s.temporary(s.d_voxel_slot, n_vox * sizeof(cl_int), "voxel slots");
        for (DeviceArray* a : {&s.d_is_new, &s.d_new_rank, &s.d_is_new_block, &s.d_block_rank})
            s.temporary(*a, n_vox * sizeof(cl_uint), "new voxel flags");
        const cl_uint mask = cl_uint(s.table_capacity - 1);
        Args{s.lookup, "crm_lookup_voxels arguments"}(s.d_voxel_key.mem)(vox_u)(base[0])(base[1])(base[2])(bits_u)(
            s.table_key.mem)(s.table_id.mem)(mask)(s.block_slots.mem)(s.d_voxel_slot.mem)(s.d_is_new.mem)(s.d_is_new_block.mem);
        launch(s.queue, s.lookup, n_vox, s.pipeline_multiple, "crm_lookup_voxels launch");
        scan(s.d_is_new.mem, n_vox, s.d_new_rank.mem, kNewVoxels);
        scan(s.d_is_new_block.mem, n_vox, s.d_block_rank.mem, kNewBlocks);
        read_counters(kNewVoxels, 2);
        const std::size_t n_new = counters[kNewVoxels], n_new_blocks = counters[kNewBlocks];
        if (n_new > 0) {
            const std::size_t first = s.voxels;
            if (first + n_new > std::size_t(INT32_MAX)) throw ConfigError("map is full: more than 2^31 - 1 voxels");
            const std::size_t first_block = s.blocks;
            ensure_blocks(s.blocks + n_new_blocks);
            const cl_uint first_block_u = cl_uint(first_block), mask_now = cl_uint(s.table_capacity - 1);
            Args{s.insert_blocks, "crm_insert_blocks arguments"}(s.d_voxel_key.mem)(vox_u)(base[0])(base[1])(base[2])(bits_u)(
                s.d_is_new_block.mem)(s.d_block_rank.mem)(first_block_u)(s.table_key.mem)(s.table_id.mem)(mask_now)(
                s.block_keys.mem);
            launch(s.queue, s.insert_blocks, n_vox, s.pipeline_multiple, "crm_insert_blocks launch");
            s.blocks += n_new_blocks;
            const std::size_t records_before = map.pool.size();
            try {
                if (s.zero_copy) {
                    // In place the host's arrays grow first (the prior written there) and the device writes
                    // the grown ones; the new voxels' keys go into the host's index as soon as they are known.
                    map.add_prior_voxels(n_new, true);
                    wrap(map, false);
                    s.log_first = first;
                } else {
                    make_prior_voxels(map, first, n_new);
                }
                failure_point("new_voxels", s.failure_points);
                s.key_log.ensure(s.ctx, s.queue, (first + n_new - s.log_first) * sizeof(cl_int4),
                                 (first - s.log_first) * sizeof(cl_int4), s.max_alloc, "new voxel keys");
                const cl_uint first_u = cl_uint(first), log_first_u = cl_uint(s.log_first);
                Args{s.assign_voxels, "crm_assign_voxels arguments"}(s.d_voxel_key.mem)(vox_u)(base[0])(base[1])(base[2])(
                    bits_u)(s.d_is_new.mem)(s.d_new_rank.mem)(first_u)(s.table_key.mem)(s.table_id.mem)(mask_now)(
                    s.block_slots.mem)(s.d_voxel_slot.mem)(s.key_log.mem)(log_first_u);
                launch(s.queue, s.assign_voxels, n_vox, s.pipeline_multiple, "crm_assign_voxels launch");
                // In place the host's index takes the new voxels at once, so that the map stays whole (its
                // arrays hold them already) even if the rest of the batch fails.
                if (s.zero_copy) index_logged_voxels(map, first, n_new);
            } catch (...) {
                // The host's arrays grew for voxels its index never took: they go again (in place; a
                // device copy's host arrays have not grown, and its counts below were not committed).
                if (s.zero_copy) map.truncate_voxels(first, records_before);
                throw;
            }
            s.voxels = first + n_new;
            if (!map.tiered()) s.histograms = s.voxels;
            if (!s.zero_copy) s.dirty.store(true, std::memory_order_release);  // the host's next read learns of them
            counts.voxels_created += n_new;
        }
        Args{s.step_slots, "crm_step_slots arguments"}(order)(steps_u)(s.d_head.mem)(s.d_rank.mem)(s.d_voxel_slot.mem)(
            s.d_steps.mem);
        launch(s.queue, s.step_slots, n_steps, s.pipeline_multiple, "crm_step_slots launch");
        lap(st.allocate_s);

        // K1 from the resident means.
        s.temporary(s.d_scratch, 2 * n_steps * sizeof(double), "ray pass scratch");
        s.temporary(s.d_factors, n_steps * sizeof(crm_factor), "factors");
        Args{s.k1, "crm_k1 arguments"}(s.d_rays.mem)(rays_u)(s.d_steps.mem)(s.mean.mem)(s.d_scratch.mem)(s.d_factors.mem);
        s.k1_done.reset();
        launch(s.queue, s.k1, n_rays, s.k1_multiple, "crm_k1 launch", &s.k1_done.e);

        // K2 and the promotions.
        s.temporary(s.d_taken, n_vox * sizeof(cl_uint), "compact factors taken");
        s.temporary(s.d_promote, n_vox, "promotion flags");
        const BatchMems mems{s.d_voxel_slot.mem, s.d_voxel_begin.mem, order, s.d_factors.mem, nullptr, s.d_taken.mem,
                             s.d_promote.mem};
        const std::size_t skipped = device_belief_pass(map, mems, n_vox);
        counts.updates_skipped += skipped;
        counts.voxel_updates += n_steps - skipped;
        if (s.zero_copy) s.indexed_topology = map.topology;  // the device index holds the batch's voxels
        const auto now = std::chrono::steady_clock::now();
        const double k1_s = s.k1_done.seconds();
        st.ray_pass_s += k1_s;
        st.belief_pass_s += std::max(0.0, std::chrono::duration<double>(now - last).count() - k1_s);
    });
    return true;
}

// K2 of a batch grouped on the device (touched voxels ascending by key) and, with the lean tier, its
// promotions: the same kernels as belief_pass, with the voxels listed by page (on a device other than a
// CPU) and the promotion list made on the device. Returns the factors skipped.
std::size_t OpenClBackend::device_belief_pass(MapImpl& map, const BatchMems& m, std::size_t n_vox) {
    State& s = *s_;
    if (n_vox == 0) return 0;
    const bool tiered = map.tiered();
    const cl_int tiered_i = tiered ? 1 : 0;
    const cl_uint vox_u = cl_uint(n_vox);
    const cl_mem hist = tiered ? s.hist.mem : s.mean.mem;
    fill_words(s.queue, s.skipped.mem, 0, sizeof(cl_int), 0, "the skip count");

    // What the host must copy back before it next reads these voxels (the histogram index before K2);
    // nothing in place.
    if (!s.zero_copy) {
        // Bitmaps of `need` pages, the new ones clear.
        auto bitmap = [&](DeviceArray& a, std::size_t& pages, std::size_t need) {
            if (need <= pages) return;
            a.ensure(s.ctx, s.queue, need * sizeof(cl_uint), pages * sizeof(cl_uint), s.max_alloc, "dirty pages");
            fill_words(s.queue, a.mem, pages * sizeof(cl_uint), (need - pages) * sizeof(cl_uint), 0, "dirty pages");
            pages = need;
        };
        bitmap(s.dev_dirty_slots, s.dev_dirty_slot_pages, (s.voxels >> kDirtyShift) + 1);
        bitmap(s.dev_dirty_pool, s.dev_dirty_pool_pages, (s.histograms >> kDirtyShift) + 1);
        Args{s.mark_dirty_k, "crm_mark_dirty arguments"}(m.voxel_slot)(vox_u)(hist)(tiered_i)(s.dev_dirty_slots.mem)(
            s.dev_dirty_pool.mem);
        launch(s.queue, s.mark_dirty_k, n_vox, s.pipeline_multiple, "crm_mark_dirty launch");
        s.dirty.store(true, std::memory_order_release);
    }

    if (s.device.cpu) {
        enqueue_k2_mixed(map, m, n_vox);  // a CPU device takes the voxels as they come
    } else {
        // The touched voxels by the page of their histogram (compact voxels last), one K2 launch per page, and
        // each page's voxels in ascending slot order, as the host's K2 visits them (the beliefs are read in
        // memory order where the slots are dense): a sort by (page, slot).
        const std::size_t n_pages = s.pool.pages.size(), records = s.pool.records;
        const cl_uint records_u = cl_uint(records), pages_u = cl_uint(n_pages);
        for (int k = 0; k < 2; ++k) {
            s.temporary(s.d_order_keys[k], n_vox * sizeof(cl_ulong), "belief pass order");
            s.temporary(s.d_order_vals[k], n_vox * sizeof(cl_uint), "belief pass order");
        }
        const unsigned slot_bits = bits_below(s.voxels), key_bits = slot_bits + bits_below(n_pages + 1);
        const cl_uint slot_bits_u = slot_bits;
        Args{s.voxel_order, "crm_voxel_order arguments"}(m.voxel_slot)(vox_u)(hist)(tiered_i)(records_u)(pages_u)(slot_bits_u)(
            s.d_order_keys[0].mem)(s.d_order_vals[0].mem);
        launch(s.queue, s.voxel_order, n_vox, s.pipeline_multiple, "crm_voxel_order launch");
        int at = 0;
        cl_mem order_keys[2] = {s.d_order_keys[0].mem, s.d_order_keys[1].mem},
               order_vals[2] = {s.d_order_vals[0].mem, s.d_order_vals[1].mem};
        sort_by_key(order_keys, order_vals, n_vox, key_bits, at);
        BatchMems mems = m;
        mems.voxel_index = order_vals[at];
        s.temporary(s.d_page, (n_pages + 2) * sizeof(cl_uint), "page starts");
        Args{s.page_starts, "crm_page_starts arguments"}(order_keys[at])(vox_u)(slot_bits_u)(pages_u)(s.d_page.mem);
        launch(s.queue, s.page_starts, n_vox, s.pipeline_multiple, "crm_page_starts launch");
        std::vector<cl_uint> bucket(n_pages + 2, 0);  // page p: [bucket[p], bucket[p + 1])
        read_buffer(s.queue, s.d_page.mem, 0, (n_pages + 2) * sizeof(cl_uint), bucket.data(), "page starts", s.moved);
        std::vector<std::size_t> starts(bucket.begin(), bucket.end());
        enqueue_k2(map, mems, starts.data());
    }

    if (tiered) {
        // Promotions: histogram records in ascending voxel order, as promote_voxels does.
        s.temporary(s.d_flag, n_vox * sizeof(cl_uint), "promotion flags");
        Args{s.widen_flags, "crm_widen_flags arguments"}(m.promote)(vox_u)(s.d_flag.mem);
        launch(s.queue, s.widen_flags, n_vox, s.pipeline_multiple, "crm_widen_flags launch");
        scan(s.d_flag.mem, n_vox, s.d_new_rank.mem, kPromoted);
        std::uint32_t promoted = 0;
        read_buffer(s.queue, s.d_counters.mem, kPromoted * sizeof(cl_uint), sizeof promoted, &promoted, "promotion count", s.moved);
        if (promoted > 0) {
            const std::size_t first = s.histograms;
            if (s.zero_copy) {
                map.pool.grow(promoted);  // records the device fills
                s.pool.wrap(s.ctx, map.pool);
            } else {
                s.pool.ensure(s.ctx, first + promoted);
            }
            s.temporary(s.d_promoted, promoted * sizeof(cl_uint), "promoted voxels");
            Args{s.list_flagged, "crm_list_flagged arguments"}(s.d_flag.mem)(vox_u)(s.d_new_rank.mem)(s.d_promoted.mem);
            launch(s.queue, s.list_flagged, n_vox, s.pipeline_multiple, "crm_list_flagged launch");
            // The new records' pages, for the next pull (their slots were marked above).
            const std::size_t pages_now = ((first + promoted) >> kDirtyShift) + 1;
            if (!s.zero_copy) {
                s.dirty_pool.resize(std::max(s.dirty_pool.size(), pages_now), 0);
                for (std::size_t p = first >> kDirtyShift; p < pages_now; ++p) s.dirty_pool[p] = 1;
            }
            // The records are the map's from here: a pull after a launch below failed finds every
            // histogram index the device wrote within them, and settle_promotions puts back the
            // promotions that did not run.
            s.histograms = first + promoted;
            s.promotions = {&map, first, promoted, n_vox, {}, s.d_promoted.mem, m.voxel_slot};
            enqueue_promote(map, m, s.d_promoted.mem, promoted, first);
        }
    }
    cl_int skipped = 0;
    read_buffer(s.queue, s.skipped.mem, 0, sizeof skipped, &skipped, "skip count", s.moved);  // waits for the kernels
    s.promotions = {};
    return std::size_t(skipped);
}

// Voxels [first, map.size()) that the host made for a host-staged batch (their steps in `batch`), entered
// into the device index: the blocks the host's index grid gained (leaves all of whose voxels are new)
// as new blocks, then every new voxel's slot into its block.
void OpenClBackend::adopt_host_voxels(const MapImpl& map, const Batch& batch, std::size_t first) {
    State& s = *s_;
    const std::size_t n = map.size() - first;
    if (n == 0) return;
    std::vector<cl_int4> voxels(n);  // (i, j, k, slot), by slot
    for (std::size_t k = 0; k < batch.steps.size(); ++k) {
        const std::int32_t slot = batch.steps[k].slot;
        if (slot < 0 || std::size_t(slot) < first) continue;
        const openvdb::Coord& c = batch.keys[k];
        voxels[std::size_t(slot) - first] = cl_int4{{c.x(), c.y(), c.z(), slot}};
    }
    // The new voxels by leaf: a leaf is new when it holds no other voxel.
    auto origin = [](const cl_int4& v) { return openvdb::Coord(v.s[0] & ~7, v.s[1] & ~7, v.s[2] & ~7); };
    std::vector<cl_int4> by_leaf = voxels;
    std::sort(by_leaf.begin(), by_leaf.end(), [&](const cl_int4& a, const cl_int4& b) { return origin(a) < origin(b); });
    std::vector<cl_int4> new_blocks;
    for (std::size_t a = 0; a < n;) {
        const openvdb::Coord o = origin(by_leaf[a]);
        std::size_t b = a;
        while (b < n && origin(by_leaf[b]) == o) ++b;
        const auto* leaf = map.index->tree().probeConstLeaf(o);
        if (leaf && leaf->onVoxelCount() == b - a) new_blocks.push_back(cl_int4{{o.x() / 8, o.y() / 8, o.z() / 8, 0}});
        a = b;
    }
    const std::size_t first_block = s.blocks;
    ensure_blocks(s.blocks + new_blocks.size());
    write_buffer(s.queue, s.block_keys.mem, first_block * sizeof(cl_int4), new_blocks.size() * sizeof(cl_int4),
                 new_blocks.data(), "device index block keys", s.moved);
    const cl_uint first_u = cl_uint(first_block), count_u = cl_uint(new_blocks.size()), mask = cl_uint(s.table_capacity - 1);
    Args{s.rehash, "crm_rehash arguments"}(s.block_keys.mem)(first_u)(count_u)(s.table_key.mem)(s.table_id.mem)(mask);
    launch(s.queue, s.rehash, new_blocks.size(), s.pipeline_multiple, "crm_rehash launch");
    s.blocks += new_blocks.size();
    s.temporary(s.d_adopt, n * sizeof(cl_int4), "new voxels");
    write_buffer(s.queue, s.d_adopt.mem, 0, n * sizeof(cl_int4), voxels.data(), "new voxels", s.moved);
    const cl_uint n_u = cl_uint(n);
    Args{s.adopt, "crm_adopt_voxels arguments"}(s.d_adopt.mem)(n_u)(s.table_key.mem)(s.table_id.mem)(mask)(s.block_slots.mem);
    launch(s.queue, s.adopt, n, s.pipeline_multiple, "crm_adopt_voxels launch");
}

// The pages the device pipeline's batches marked, into the host's dirty bitmaps; the device's cleared.
void OpenClBackend::merge_device_dirty() {
    State& s = *s_;
    auto merge = [&](DeviceArray& d, std::size_t pages, std::vector<unsigned char>& into) {
        if (pages == 0) return;
        std::vector<cl_uint> marks(pages);
        read_buffer(s.queue, d.mem, 0, pages * sizeof(cl_uint), marks.data(), "dirty pages", s.moved);
        into.resize(std::max(into.size(), pages), 0);
        for (std::size_t p = 0; p < pages; ++p)
            if (marks[p]) into[p] = 1;
        fill_words(s.queue, d.mem, 0, pages * sizeof(cl_uint), 0, "dirty pages");
    };
    merge(s.dev_dirty_slots, s.dev_dirty_slot_pages, s.dirty_slots);
    merge(s.dev_dirty_pool, s.dev_dirty_pool_pages, s.dirty_pool);
}

// In place: the voxels a host-staged batch made (slots batch.size_before onwards) into a device index
// that described the map just before it; any other change of the map's voxels leaves the index to be
// rebuilt at the next whole batch.
void OpenClBackend::adopt_in_place(const MapImpl& map, const Batch& batch) {
    State& s = *s_;
    if (!s.whole_batches || s.indexed != &map || s.indexed_topology != batch.topology_before) return;
    if (map.size() > batch.size_before) adopt_host_voxels(map, batch, batch.size_before);
    s.indexed_topology = map.topology;
}

// Slots first .. first + n − 1, which the device made (their keys in the key log), into the host's index grid.
void OpenClBackend::index_logged_voxels(MapImpl& map, std::size_t first, std::size_t n) {
    State& s = *s_;
    std::vector<cl_int4> keys(n);
    read_buffer(s.queue, s.key_log.mem, (first - s.log_first) * sizeof(cl_int4), n * sizeof(cl_int4), keys.data(),
                "new voxel keys", s.moved);
    auto acc = map.index->getUnsafeAccessor();
    auto coord = [&](std::size_t k) { return openvdb::Coord(keys[k].s[0], keys[k].s[1], keys[k].s[2]); };
    std::size_t k = 0;
    try {
        for (; k < n; ++k) acc.setValue(coord(k), std::int32_t(first + k));
    } catch (...) {  // out of memory part-way: the grid takes none of them (the caller drops their slots)
        for (std::size_t j = 0; j < k; ++j) acc.setValueOff(coord(j), -1);
        throw;
    }
}

}  // namespace detail
}  // namespace crmap
