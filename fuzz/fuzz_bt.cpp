// Fuzzes the OctoMap .bt import.
#include "crmap/sensors/octomap_io.h"
#include "fuzz_common.h"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
    static const std::string path = scratch_path("bt");
    return fuzz_one(data, size, [](const std::string& b) {
        write_file(path, b);
        crmap::sensors::import_bt(path);
    });
}
