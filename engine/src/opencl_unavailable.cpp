// The OpenCL backend of a build configured without OpenCL (CRMAP_WITH_OPENCL off or no OpenCL SDK).
#include "crmap/errors.h"
#include "opencl_backend.h"

namespace crmap {
namespace detail {

struct OpenClBackend::State {};

OpenClBackend::OpenClBackend(const std::string&, int) {
    throw BackendError("opencl backend: this build of crmap has no OpenCL support (configure with OpenCL "
                       "headers and an ICD loader, e.g. Debian's ocl-icd-opencl-dev and opencl-headers)");
}
OpenClBackend::~OpenClBackend() = default;
OpenClBackend::Probe OpenClBackend::probe(const std::string&) {
    throw BackendError("opencl backend: this build of crmap has no OpenCL support (configure with OpenCL "
                       "headers and an ICD loader, e.g. Debian's ocl-icd-opencl-dev and opencl-headers)");
}
void OpenClBackend::pull(const MapImpl&) {}
void OpenClBackend::forget(const MapImpl&) {}
void OpenClBackend::apply(MapImpl&, Batch&, BatchCounts&) {}
std::string OpenClBackend::device_name() const { return {}; }
int OpenClBackend::levels() const { return 0; }
OpenClBackend::Transfers OpenClBackend::transfers() const { return {}; }
std::size_t OpenClBackend::memory_bytes() const { return 0; }
double OpenClBackend::run(MapImpl&, Batch&, BatchCounts&, bool) { return 0.0; }
void OpenClBackend::ray_pass(const MapImpl&, Batch&) {}
bool OpenClBackend::whole_batches() const { return false; }
bool OpenClBackend::run_rays(MapImpl&, const RayInput*, std::size_t, BatchCounts&, PipelineStats&) { return false; }

}  // namespace detail
}  // namespace crmap
