// Helpers shared by the C++ tests.
#pragma once

#include <cstdlib>
#include <string>
#include <sys/stat.h>
#include <vector>

#include "crmap/map.h"

namespace crmap_test {

/// The real data directory: $CRMAP_DATA, else ../shared/data beside the checkout.
inline std::string data_dir() {
    const char* env = std::getenv("CRMAP_DATA");
    if (env && *env) return env;
    return std::string(CRMAP_SOURCE_DIR) + "/../shared/data";
}

inline bool exists(const std::string& path) {
    struct stat st;
    return ::stat(path.c_str(), &st) == 0;
}

/// Everything observable about a map, for exact comparisons (indices, beliefs, means, stds).
struct MapSnapshot {
    std::vector<crmap::VoxelIndex> index;
    std::vector<float> belief, mean, std;
    bool operator==(const MapSnapshot& o) const {
        return index == o.index && belief == o.belief && mean == o.mean && std == o.std;
    }
};

inline MapSnapshot snapshot(const crmap::Map& map) {
    MapSnapshot s;
    map.for_each_voxel([&](const crmap::VoxelView& v) {
        s.index.push_back(v.index);
        s.belief.insert(s.belief.end(), v.belief, v.belief + map.levels());
        s.mean.push_back(v.mean);
        s.std.push_back(v.std);
    });
    return s;
}

/// A fresh, empty temporary directory.
inline std::string temp_dir(const std::string& tag) {
    std::string tmpl = "/tmp/crmap-test-" + tag + "-XXXXXX";
    std::vector<char> buf(tmpl.begin(), tmpl.end());
    buf.push_back('\0');
    const char* d = ::mkdtemp(buf.data());
    return d ? std::string(d) : std::string();
}

}  // namespace crmap_test
