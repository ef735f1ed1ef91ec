// Fuzzes the decompressing readers: input starting with bzip2's magic "BZh" is read as a .xyz.bz2,
// anything else as a gzip CARMEN log (.log.gz), under InflateLimits small enough for the fuzzer's
// memory limit.
#include <cstring>

#include "crmap/sensors/datasets.h"
#include "fuzz_common.h"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
    static const std::string bz2 = scratch_path("inflate") + ".xyz.bz2", gz = scratch_path("inflate") + ".log.gz";
    crmap::sensors::InflateLimits limits;
    limits.max_bytes = std::uint64_t(64) << 20;
    return fuzz_one(data, size, [&](const std::string& b) {
        if (b.size() >= 3 && std::memcmp(b.data(), "BZh", 3) == 0) {
            write_file(bz2, b);
            crmap::sensors::read_xyz(bz2, limits);
        } else {
            write_file(gz, b);
            crmap::sensors::read_carmen(gz, limits);
        }
    });
}
