// libsodium for crmap_exchange (private): initialised once, before the first MAC, hash or random draw.
#pragma once

namespace crmap {
namespace exchange {
namespace crypto {

/// Initialises libsodium once per process (thread-safe); throws BackendError if it cannot.
void ensure_sodium();

}  // namespace crypto
}  // namespace exchange
}  // namespace crmap
