// Writes a small crmap map (the seed of the map-file fuzzers): a few rays into a room.
#include <cstdio>

#include "seed_common.h"

int main(int argc, char** argv) {
    if (argc != 2) {
        std::fprintf(stderr, "usage: fuzz_seed_map OUT.vdb\n");
        return 2;
    }
    const crmap::Map map = small_seed_map();
    map.save(argv[1]);
    return 0;
}
