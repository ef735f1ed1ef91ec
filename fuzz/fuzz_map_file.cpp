// Fuzzes Map::load on arbitrary files: the checksum trailer must reject them before OpenVDB parses.
#include "crmap/map.h"
#include "fuzz_common.h"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
    static const std::string path = scratch_path("map");
    return fuzz_one(data, size, [](const std::string& b) {
        write_file(path, b);
        crmap::Map::load(path);
    });
}
