#include "opencl_backend.h"

#define CL_TARGET_OPENCL_VERSION 120
#include <CL/cl.h>
#include <tbb/blocked_range.h>
#include <tbb/parallel_for.h>

#include <algorithm>
#include <cctype>
#include <cstdlib>
#include <cstring>
#include <functional>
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
    bool gpu;
    std::size_t platform_index, device_index;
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
                           (type & CL_DEVICE_TYPE_GPU) != 0, p, d});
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

}  // namespace

struct OpenClBackend::State {
    Candidate device{};
    int levels = 0;
    cl_context ctx = nullptr;
    cl_command_queue queue = nullptr;
    cl_program program = nullptr;
    cl_kernel k1 = nullptr;
    cl_kernel k2[3] = {nullptr, nullptr, nullptr};  // K2 per storage mode (float32, float16, log8)
    std::size_t k1_multiple = 1, k2_multiple[3] = {1, 1, 1};
    Buffer rays, steps, step_mean, scratch, order, factors, beliefs, voxel_begin, levels_buf, mean_out, var_out, skipped;
    Buffer log8_table;  // crm_log8_table, uploaded once
    OpenClBackend::Transfers moved;

    ~State() {
        if (k1) clReleaseKernel(k1);
        for (cl_kernel k : k2)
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
    const std::string ext = device_info(s.device.device, CL_DEVICE_EXTENSIONS);
    if (ext.find("cl_khr_fp64") == std::string::npos)
        throw BackendError("opencl backend: " + s.device.name + " has no cl_khr_fp64; the ray pass runs in double (crm.md §4)");
    cl_int err = CL_SUCCESS;
    s.ctx = clCreateContext(nullptr, 1, &s.device.device, nullptr, nullptr, &err);
    check(err, "clCreateContext on " + s.device.name);
    s.queue = clCreateCommandQueue(s.ctx, s.device.device, 0, &err);
    check(err, "clCreateCommandQueue on " + s.device.name);
    const char* src = kKernelSource;
    s.program = clCreateProgramWithSource(s.ctx, 1, &src, nullptr, &err);
    check(err, "clCreateProgramWithSource");
    // The source hash is part of the options so that driver program caches never serve stale binaries.
    const std::string options = "-cl-std=CL1.2 -DCRM_N=" + std::to_string(levels) + " -DCRM_SOURCE_SHA256_" +
                                std::string(kKernelSourceHash).substr(0, 16);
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
    make_kernel("crm_k2", s.k2[0], s.k2_multiple[0]);
    make_kernel("crm_k2_f16", s.k2[1], s.k2_multiple[1]);
    make_kernel("crm_k2_log8", s.k2[2], s.k2_multiple[2]);
    fill_buffer<float>(s.queue, s.ctx, s.log8_table, CRM_LOG8_TABLE, "log8 table", s.moved,
                       [&](float* p) { std::memcpy(p, detail::log8_table(), CRM_LOG8_TABLE * sizeof(float)); });
    std::vector<float> lv(static_cast<std::size_t>(levels));
    for (int j = 0; j < levels; ++j) lv[std::size_t(j)] = crm_level(j, levels);
    fill_buffer<float>(s.queue, s.ctx, s.levels_buf, lv.size(), "levels", s.moved,
                       [&](float* p) { std::memcpy(p, lv.data(), lv.size() * sizeof(float)); });
}

OpenClBackend::~OpenClBackend() = default;

std::string OpenClBackend::device_name() const { return s_->device.name; }

OpenClBackend::Transfers OpenClBackend::transfers() const { return s_->moved; }

namespace {

// One work-item per element, in work-groups of the kernel's preferred size multiple (queried from the
// driver, never assumed); the kernels ignore the padding work-items.
void launch(cl_command_queue q, cl_kernel k, std::size_t n, std::size_t local, const char* what) {
    const std::size_t global = (n + local - 1) / local * local;
    check(clEnqueueNDRangeKernel(q, k, 1, nullptr, &global, &local, 0, nullptr, nullptr), what);
}

template <class T>
void arg(cl_kernel k, cl_uint i, const T& v, const char* what) {
    check(clSetKernelArg(k, i, sizeof(T), &v), what);
}

}  // namespace

namespace {

void parallel(std::size_t count, const std::function<void(std::size_t)>& body) {
    tbb::parallel_for(tbb::blocked_range<std::size_t>(0, count, 4096), [&](const tbb::blocked_range<std::size_t>& r) {
        for (std::size_t i = r.begin(); i < r.end(); ++i) body(i);
    });
}

}  // namespace

void OpenClBackend::enqueue_ray_pass(const MapImpl& map, const Batch& b) {
    State& s = *s_;
    const std::size_t n_steps = b.num_steps(), n_rays = b.rays.size();
    fill_buffer<crm_ray>(s.queue, s.ctx, s.rays, n_rays, "rays", s.moved,
                         [&](crm_ray* p) { std::memcpy(p, b.rays.data(), n_rays * sizeof(crm_ray)); });
    // K1 reads the means gathered per step; its steps index them by their own position.
    fill_buffer<crm_step>(s.queue, s.ctx, s.steps, n_steps, "steps", s.moved, [&](crm_step* p) {
        parallel(n_steps, [&](std::size_t k) { p[k] = crm_step{std::int32_t(k), b.steps[k].r_m}; });
    });
    fill_buffer<float>(s.queue, s.ctx, s.step_mean, n_steps, "means", s.moved, [&](float* p) {
        parallel(n_steps, [&](std::size_t k) { p[k] = map.mean[std::size_t(b.steps[k].slot)]; });
    });
    s.scratch.reserve(s.ctx, 2 * n_steps * sizeof(double));
    s.factors.reserve(s.ctx, n_steps * sizeof(crm_factor));
    const cl_uint rays_u = cl_uint(n_rays);
    arg(s.k1, 0, s.rays.mem, "crm_k1 arguments");
    arg(s.k1, 1, rays_u, "crm_k1 arguments");
    arg(s.k1, 2, s.steps.mem, "crm_k1 arguments");
    arg(s.k1, 3, s.step_mean.mem, "crm_k1 arguments");
    arg(s.k1, 4, s.scratch.mem, "crm_k1 arguments");
    arg(s.k1, 5, s.factors.mem, "crm_k1 arguments");
    launch(s.queue, s.k1, n_rays, s.k1_multiple, "crm_k1 launch");
}

void OpenClBackend::ray_pass(const MapImpl& map, Batch& b) {
    State& s = *s_;
    enqueue_ray_pass(map, b);
    const std::size_t n_steps = b.num_steps();
    b.factors.resize(n_steps);
    const auto* f =
        static_cast<const crm_factor*>(s.factors.map(s.queue, n_steps * sizeof(crm_factor), CL_MAP_READ, "factors", s.moved));
    std::memcpy(b.factors.data(), f, n_steps * sizeof(crm_factor));
    s.factors.unmap(s.queue, const_cast<crm_factor*>(f), "factors");
    b.none_steps = 0;
}

void OpenClBackend::run(MapImpl& map, Batch& b, BatchCounts& counts, bool read_factors) {
    State& s = *s_;
    const std::size_t n_steps = b.num_steps(), n_vox = b.num_voxels();
    enqueue_ray_pass(map, b);
    fill_buffer<crm_u32>(s.queue, s.ctx, s.order, n_steps, "voxel order", s.moved,
                         [&](crm_u32* p) { std::memcpy(p, b.order.data(), n_steps * sizeof(crm_u32)); });
    fill_buffer<crm_u32>(s.queue, s.ctx, s.voxel_begin, n_vox + 1, "voxel ranges", s.moved,
                         [&](crm_u32* p) { std::memcpy(p, b.voxel_begin.data(), (n_vox + 1) * sizeof(crm_u32)); });
    // Beliefs travel in the map's storage (float32 masses, float16 or log8 codes); K2 decodes and encodes.
    const std::size_t rec = map.pool.record_bytes();
    fill_buffer<unsigned char>(s.queue, s.ctx, s.beliefs, n_vox * rec, "beliefs", s.moved, [&](unsigned char* p) {
        parallel(n_vox, [&](std::size_t v) { std::memcpy(p + v * rec, map.pool.bytes(std::size_t(b.voxel_slot[v])), rec); });
    });
    const int mode = map.pool.storage() == BeliefStorage::Float16 ? 1 : map.pool.storage() == BeliefStorage::Log8 ? 2 : 0;
    cl_kernel k2 = s.k2[mode];
    s.mean_out.reserve(s.ctx, n_vox * sizeof(float));
    s.var_out.reserve(s.ctx, n_vox * sizeof(float));
    s.skipped.reserve(s.ctx, n_vox * sizeof(int));

    const cl_uint vox_u = cl_uint(n_vox);
    arg(k2, 0, s.beliefs.mem, "crm_k2 arguments");
    arg(k2, 1, vox_u, "crm_k2 arguments");
    arg(k2, 2, s.voxel_begin.mem, "crm_k2 arguments");
    arg(k2, 3, s.order.mem, "crm_k2 arguments");
    arg(k2, 4, s.factors.mem, "crm_k2 arguments");
    arg(k2, 5, s.levels_buf.mem, "crm_k2 arguments");
    arg(k2, 6, s.mean_out.mem, "crm_k2 arguments");
    arg(k2, 7, s.var_out.mem, "crm_k2 arguments");
    arg(k2, 8, s.skipped.mem, "crm_k2 arguments");
    if (mode == 2) arg(k2, 9, s.log8_table.mem, "crm_k2 arguments");
    launch(s.queue, k2, n_vox, s.k2_multiple[mode], "crm_k2 launch");

    // Blocking maps wait for the kernels; results go back into the pool and the caches.
    const auto* beliefs =
        static_cast<const unsigned char*>(s.beliefs.map(s.queue, n_vox * rec, CL_MAP_READ, "beliefs", s.moved));
    const auto* mean = static_cast<const float*>(s.mean_out.map(s.queue, n_vox * sizeof(float), CL_MAP_READ, "means", s.moved));
    const auto* var =
        static_cast<const float*>(s.var_out.map(s.queue, n_vox * sizeof(float), CL_MAP_READ, "variances", s.moved));
    const auto* skip =
        static_cast<const int*>(s.skipped.map(s.queue, n_vox * sizeof(int), CL_MAP_READ, "skip counts", s.moved));
    parallel(n_vox, [&](std::size_t v) {
        const auto slot = std::size_t(b.voxel_slot[v]);
        std::memcpy(map.pool.bytes(slot), beliefs + v * rec, rec);
        map.mean[slot] = mean[v];
        if (map.caches_variance()) map.var[slot] = var[v];  // the compact kernels write no variance
    });
    std::size_t skipped = 0;
    for (std::size_t v = 0; v < n_vox; ++v) skipped += std::size_t(skip[v]);
    s.beliefs.unmap(s.queue, const_cast<unsigned char*>(beliefs), "beliefs");
    s.mean_out.unmap(s.queue, const_cast<float*>(mean), "means");
    s.var_out.unmap(s.queue, const_cast<float*>(var), "variances");
    s.skipped.unmap(s.queue, const_cast<int*>(skip), "skip counts");
    if (read_factors) {
        b.factors.resize(n_steps);
        const auto* f =
        static_cast<const crm_factor*>(s.factors.map(s.queue, n_steps * sizeof(crm_factor), CL_MAP_READ, "factors", s.moved));
        std::memcpy(b.factors.data(), f, n_steps * sizeof(crm_factor));
        s.factors.unmap(s.queue, const_cast<crm_factor*>(f), "factors");
    }
    counts.updates_skipped += skipped;
    counts.voxel_updates += n_steps - skipped;
}

}  // namespace detail
}  // namespace crmap
