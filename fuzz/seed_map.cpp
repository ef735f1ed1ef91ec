// Writes a small crmap map (the seed of the map-file fuzzers): a few rays into a room.
#include <cstdio>

#include "crmap/integrator.h"
#include "crmap/map.h"
#include "crmap/sensors/lidar.h"

int main(int argc, char** argv) {
    if (argc != 2) {
        std::fprintf(stderr, "usage: fuzz_seed_map OUT.vdb\n");
        return 2;
    }
    crmap::MapOptions o;
    o.levels = 4;
    o.voxel_size_m = 0.5;
    crmap::Map map(o);
    crmap::Integrator integ(map);
    const double pts[] = {2.0, 0.0, 0.0, 0.0, 1.6, 0.3, -1.2, -1.2, 0.0};
    crmap::sensors::integrate_points(integ, crmap::PointSpan(pts, 3), {0, 0, 0}, crmap::sensors::LidarModel{});
    map.save(argv[1]);
    return 0;
}
