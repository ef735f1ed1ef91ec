// The map-file checksum (crmap/checksum.h): it is the value a saved map's trailer holds for the
// data before it (the OpenVDB part and the belief section) (docs/storage.md, "Map files": magic, length, checksum), it does not depend on
// how the bytes are split between updates, and a changed byte or length changes it.
#include <gtest/gtest.h>
#include <unistd.h>

#include <algorithm>
#include <cstdint>
#include <cstdio>
#include <fstream>
#include <random>
#include <sstream>
#include <string>
#include <vector>

#include "crmap/checksum.h"
#include "crmap/map.h"
#include "test_support.h"

namespace {

std::uint64_t checksum_of(const std::string& bytes) {
    crmap::Checksum64 sum;
    sum.update(bytes.data(), bytes.size());
    return sum.finish();
}

TEST(Checksum, IsWhatASavedMapsTrailerHolds) {
    crmap::Map map;
    std::vector<float> belief(std::size_t(map.levels()), 1.0f);
    map.set_belief({{1, 2, 3}, {-4, 5, 6}}, belief.data());
    const std::string dir = crmap_test::temp_dir("checksum"), path = dir + "/map.vdb";
    map.save(path);
    std::string file;
    {
        std::ifstream in(path, std::ios::binary);
        std::ostringstream all;
        all << in.rdbuf();
        file = all.str();
    }
    std::remove(path.c_str());
    ::rmdir(dir.c_str());
    ASSERT_GT(file.size(), 24u);
    const std::size_t checked = file.size() - 24;  // everything before the trailer
    EXPECT_EQ(file.substr(checked, 8), "crmapCK1");
    EXPECT_EQ(crmap_test::little_endian(file, checked + 8, 8), checked);
    EXPECT_EQ(crmap_test::little_endian(file, checked + 16, 8), checksum_of(file.substr(0, checked)));
}

TEST(Checksum, DependsOnTheBytesNotOnHowTheyArrive) {
    std::mt19937_64 rng(3);
    std::string bytes(1000, '\0');
    for (char& c : bytes) c = char(rng() & 0xFF);
    const std::uint64_t whole = checksum_of(bytes);
    for (int trial = 0; trial < 20; ++trial) {
        crmap::Checksum64 sum;
        std::size_t at = 0;
        while (at < bytes.size()) {
            const std::size_t n = std::min<std::size_t>(bytes.size() - at, rng() % 70);
            sum.update(bytes.data() + at, n);
            at += n;
        }
        EXPECT_EQ(sum.finish(), whole) << "trial " << trial;
    }
    std::string flipped = bytes;
    flipped[517] = char(flipped[517] ^ 0x10);
    EXPECT_NE(checksum_of(flipped), whole);
    EXPECT_NE(checksum_of(bytes + std::string(1, '\0')), whole);
    EXPECT_NE(checksum_of(bytes.substr(0, 999)), whole);
}

}  // namespace
