// Fuzzes what Map::load does after the checksum: the input gets a valid crmap trailer appended, so the
// OpenVDB reader and crmap's validation of grids, metadata and beliefs see every mutation.
#include <cstring>

#include "crmap/map.h"
#include "fuzz_common.h"
#include "seed_common.h"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
    static const std::string path = scratch_path("mapparsed");
    return fuzz_one(data, size, [](const std::string& b) {
        write_file(path, with_map_trailer(b));
        crmap::Map::load(path);
    });
}
