// Fuzzes crmap::sensors::parse_xyz.
#include "crmap/sensors/parse.h"
#include "fuzz_common.h"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
    return fuzz_one(data, size, [](const std::string& b) { crmap::sensors::parse_xyz(b, "fuzz"); });
}
