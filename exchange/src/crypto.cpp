// libsodium's one-time initialisation (crypto.h).
#include "crypto.h"

#include <sodium.h>

#include <mutex>

#include "crmap/errors.h"

namespace crmap {
namespace exchange {
namespace crypto {

void ensure_sodium() {
    static std::once_flag once;
    std::call_once(once, [] {
        if (sodium_init() < 0) throw BackendError("libsodium failed to initialise");
    });
}

}  // namespace crypto
}  // namespace exchange
}  // namespace crmap
