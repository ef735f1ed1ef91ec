// Writes the seeds of fuzz_ply into DIR: a small map exported by the library (binary little-endian,
// x y z, colour, mean, std, state), the same kind of cloud written by hand as ascii (with a face
// element) and as big-endian doubles, a header whose vertex count the file cannot hold, and a header
// line that begins with blanks.
#include <cstdio>
#include <cstring>
#include <fstream>
#include <string>

#include "crmap/sensors/export.h"
#include "seed_common.h"

namespace {

void write(const std::string& path, const std::string& bytes) {
    std::ofstream(path, std::ios::binary | std::ios::trunc).write(bytes.data(), std::streamsize(bytes.size()));
}

std::string be64(double v) {
    unsigned char b[8];
    std::memcpy(b, &v, 8);  // little-endian host (x86-64, AArch64): reversed into big-endian order
    return {char(b[7]), char(b[6]), char(b[5]), char(b[4]), char(b[3]), char(b[2]), char(b[1]), char(b[0])};
}

}  // namespace

int main(int argc, char** argv) {
    if (argc != 2) {
        std::fprintf(stderr, "usage: fuzz_seed_ply CORPUS_DIR\n");
        return 2;
    }
    const std::string dir = argv[1];
    const crmap::Map map = small_seed_map();
    crmap::sensors::export_ply(map, dir + "/export.ply");
    write(dir + "/ascii.ply",
          "ply\nformat ascii 1.0\ncomment by fuzz_seed_ply\nelement vertex 3\nproperty float x\nproperty float y\n"
          "property float z\nproperty uchar intensity\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n"
          "2 0 0 7\n0 1.6 0.3 7\n-1.2 -1.2 0 7\n3 0 1 2\n");
    std::string be = "ply\nformat binary_big_endian 1.0\nelement vertex 3\nproperty double x\nproperty double y\n"
                     "property double z\nend_header\n";
    for (double v : kSeedPoints) be += be64(v);
    write(dir + "/big_endian_double.ply", be);
    write(dir + "/claims_too_many.ply",
          "ply\nformat binary_little_endian 1.0\nelement vertex 1000000000\nproperty float x\nproperty float y\n"
          "property float z\nend_header\n" + std::string(24, '\0'));
    // PCL aborted on an obj_info line after blanks; crmap refuses such headers before PCL reads them.
    write(dir + "/blank_obj_info.ply",
          "ply\nformat ascii 1.0\n obj_info is_cyberware_data 0\nelement vertex 1\nproperty float x\nproperty float y\n"
          "property float z\nend_header\n1 2 3\n");
    return 0;
}
