// Fuzzes crmap::sensors::read_ply: crmap's header check (element counts against the bytes after the
// header), then PCL's PLY reader, then the copy of x y z out of PCL's record. Built only with PCL.
#include "crmap/sensors/datasets.h"
#include "fuzz_common.h"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
    static const std::string path = scratch_path("ply");
    return fuzz_one(data, size, [](const std::string& b) {
        write_file(path, b);
        crmap::sensors::read_ply(path);
    });
}
