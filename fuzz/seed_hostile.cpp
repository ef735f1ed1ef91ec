// Writes the crafted hostile cases (hostile_cases.h) into the seed corpora: DIR/<target>/<name>.
#include <sys/stat.h>

#include <cstdio>
#include <fstream>
#include <string>

#include "hostile_cases.h"

int main(int argc, char** argv) {
    if (argc != 2) {
        std::fprintf(stderr, "usage: fuzz_seed_hostile CORPUS_DIR\n");
        return 2;
    }
    const std::string dir = argv[1];
    for (const crmap_hostile::Case& c : crmap_hostile::cases()) {
        ::mkdir((dir + "/" + c.fuzz_target).c_str(), 0755);
        std::ofstream(dir + "/" + c.fuzz_target + "/hostile_" + c.name, std::ios::binary | std::ios::trunc)
            .write(c.bytes.data(), std::streamsize(c.bytes.size()));
    }
    return 0;
}
