// What the seed writers share: the small map their seeds are made from (a few rays into a room, 4
// levels, 0.5 m voxels), so that seeds stay small and every fuzzer starts from the library's own output.
#pragma once

#include <cstdint>
#include <string>

#include "crmap/checksum.h"
#include "crmap/integrator.h"
#include "crmap/map.h"
#include "crmap/sensors/lidar.h"

/// The seed map's returns (x, y, z packed), from a sensor at the origin.
constexpr double kSeedPoints[] = {2.0, 0.0, 0.0, 0.0, 1.6, 0.3, -1.2, -1.2, 0.0};

inline crmap::Map small_seed_map() {
    crmap::MapOptions o;
    o.levels = 4;
    o.voxel_size_m = 0.5;
    crmap::Map map(o);
    crmap::Integrator integ(map);
    crmap::sensors::integrate_points(integ, crmap::PointSpan(kSeedPoints, 3), {0, 0, 0}, crmap::sensors::LidarModel{});
    return map;
}

/// Where the belief section of a saved map file starts: the offset its footer (the 16 bytes before the
/// 24-byte trailer) records, the length of the OpenVDB part before it (engine/src/map_io.cpp).
inline std::uint64_t section_offset(const std::string& file) {
    std::uint64_t v = 0;
    const std::size_t at = file.size() - 24 - 16;
    for (int i = 7; i >= 0; --i) v = (v << 8) | static_cast<unsigned char>(file[at + std::size_t(i)]);
    return v;
}

/// `body` followed by the 24-byte trailer Map::load verifies (magic "crmapCK1", length, Checksum64,
/// little-endian): only crmap's own checks then stand between a mutated body and a map.
inline std::string with_map_trailer(const std::string& body) {
    crmap::Checksum64 sum;
    sum.update(body.data(), body.size());
    std::string file = body + "crmapCK1";
    for (std::uint64_t v : {std::uint64_t(body.size()), sum.finish()})
        for (int i = 0; i < 8; ++i) file.push_back(char((v >> (8 * i)) & 0xFF));
    return file;
}
