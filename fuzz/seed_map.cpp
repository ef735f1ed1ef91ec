// Writes a small crmap map (the seed of the map-file fuzzers): a few rays into a room; and, when asked,
// the two seeds of fuzz_map_section made from its belief section (that target's input forms) and a
// wider map (wide_seed_map) for fuzz_map_file_parsed.
#include <zstd.h>

#include <cstdio>
#include <fstream>
#include <iterator>

#include "seed_common.h"

int main(int argc, char** argv) {
    if (argc < 2 || argc > 4) {
        std::fprintf(stderr, "usage: fuzz_seed_map OUT.vdb [SECTION_SEED_DIR [WIDE.vdb]]\n");
        return 2;
    }
    const crmap::Map map = small_seed_map();
    map.save(argv[1]);
    if (argc == 4) wide_seed_map().save(argv[3]);
    if (argc >= 3) {
        std::ifstream in(argv[1], std::ios::binary);
        const std::string file((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
        const std::size_t start = std::size_t(section_offset(file)), end = file.size() - 24 - 16;
        const std::string section = file.substr(start, end - start);
        std::ofstream(std::string(argv[2]) + "/as_saved", std::ios::binary) << '\0' << section;
        // The same with each chunk's records uncompressed, behind their length.
        std::string raw_form = section.substr(0, 32);
        for (std::size_t at = 32; at + 12 <= section.size();) {
            std::size_t packed = 0;
            for (int i = 3; i >= 0; --i) packed = (packed << 8) | static_cast<unsigned char>(section[at + 8 + std::size_t(i)]);
            const std::string frame = section.substr(at + 12, packed);
            std::string records(std::size_t(ZSTD_getFrameContentSize(frame.data(), frame.size())), '\0');
            records.resize(ZSTD_decompress(&records[0], records.size(), frame.data(), frame.size()));
            raw_form += section.substr(at, 8);
            for (int i = 0; i < 4; ++i) raw_form.push_back(char((records.size() >> (8 * i)) & 0xFF));
            raw_form += records;
            at += 12 + packed;
        }
        std::ofstream(std::string(argv[2]) + "/records", std::ios::binary) << '\1' << raw_form;
    }
    return 0;
}
