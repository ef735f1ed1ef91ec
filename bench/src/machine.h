// What the machine the harness runs on offers and what the run costs it: the memory bandwidth that
// bounds the belief pass and the process's peak resident memory.
#pragma once

#include <cstdint>

namespace crmap {
namespace bench {
namespace detail {

/// In-place read-modify-write bandwidth of this machine over all TBB threads (bytes/s): the best of 5
/// passes of x = x·a + b over 512 MiB, counting the bytes read and written.
double rmw_bandwidth_bytes_per_s();

/// The process's peak resident memory (bytes), from /proc/self/status (VmHWM); 0 if unavailable.
std::uint64_t peak_resident_bytes();

/// The resident memory one stretch of work adds at its peak: start() hands free heap memory back to the
/// system, notes the resident bytes (VmRSS) and resets the kernel's peak to them (writing 5 to
/// /proc/self/clear_refs, Linux 4.0 and later); added() is the peak since then less the bytes at the
/// start. Resetting the peak forgets the process's earlier one, so process_peak() keeps it.
class PeakResident {
public:
    /// Begins a stretch; false (and added() 0) where the peak cannot be reset.
    bool start();
    /// The peak resident bytes the stretch added so far; 0 when start() failed.
    std::uint64_t added();
    /// The process's peak resident memory over its whole life so far (bytes; 0 if unavailable).
    std::uint64_t process_peak();

private:
    std::uint64_t before_ = 0, earlier_peak_ = 0;
    bool fresh_ = false;
};

}  // namespace detail
}  // namespace bench
}  // namespace crmap
