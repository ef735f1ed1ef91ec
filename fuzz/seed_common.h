// What the seed writers share: the small map their seeds are made from (a few rays into a room, 4
// levels, 0.5 m voxels), so that seeds stay small and every fuzzer starts from the library's own output.
#pragma once

#include <cstdint>
#include <string>
#include <vector>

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

/// A map whose OpenVDB part has what the small seed's lacks, in float16 storage: 130 leaves (OpenVDB
/// stores the per-leaf arrays of its delayed-load metadata padded and blosc-compressed from 49 and 7
/// leaves on), 127 of them side by side in one lower node, the others in another lower node and in two
/// more root children, one below the origin.
inline crmap::Map wide_seed_map() {
    crmap::MapOptions o;
    o.levels = 4;
    o.voxel_size_m = 0.5;
    o.storage = crmap::BeliefStorage::Float16;
    crmap::Map map(o);
    std::vector<crmap::VoxelIndex> voxels;
    for (int l = 0; l < 127; ++l) voxels.push_back({8 * (l % 16), 8 * (l / 16), 0});
    voxels.push_back({0, 0, 200});
    voxels.push_back({5000, 0, 0});
    voxels.push_back({-5000, 0, 0});
    const float belief[4] = {0.1f, 0.2f, 0.3f, 0.4f};
    map.set_belief(voxels, belief);
    return map;
}

// The map-file byte helpers the tests use (section_offset, with_map_trailer).
using crmap_test::section_offset;
using crmap_test::with_map_trailer;
