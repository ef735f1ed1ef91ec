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

}  // namespace detail
}  // namespace bench
}  // namespace crmap
