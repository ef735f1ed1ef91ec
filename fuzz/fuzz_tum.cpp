// Fuzzes crmap::sensors::detail::parse_tum_association.
#include "fuzz_common.h"
#include "parsers.h"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
    return fuzz_one(data, size, [](const std::string& b) { crmap::sensors::detail::parse_tum_association(b, "fuzz", "/nonexistent"); });
}
