// Fuzzes what Map::load does after the checksum: the input gets a valid crmap trailer appended, so the
// OpenVDB reader and crmap's validation of grids, metadata and beliefs see every mutation.
#include <cstring>

#include "crmap/checksum.h"
#include "crmap/map.h"
#include "fuzz_common.h"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
    static const std::string path = scratch_path("mapparsed");
    return fuzz_one(data, size, [](const std::string& b) {
        crmap::Checksum64 sum;
        sum.update(b.data(), b.size());
        std::string file = b + "crmapCK1";
        const std::uint64_t fields[2] = {b.size(), sum.finish()};
        for (std::uint64_t v : fields)
            for (int i = 0; i < 8; ++i) file.push_back(char((v >> (8 * i)) & 0xFF));
        write_file(path, file);
        crmap::Map::load(path);
    });
}
