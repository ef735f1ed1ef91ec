// What the seed writers share: the small map their seeds are made from (a few rays into a room, 4
// levels, 0.5 m voxels), so that seeds stay small and every fuzzer starts from the library's own output.
#pragma once

#include <cstdint>
#include <string>

#include "crmap/integrator.h"
#include "crmap/map.h"
#include "crmap/sensors/lidar.h"
#include "../tests/cpp/map_file_bytes.h"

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

// The map-file byte helpers the tests use (section_offset, with_map_trailer).
using crmap_test::section_offset;
using crmap_test::with_map_trailer;
