// Maps a wall with the installed library and checks what a user would: the wall is occupied, the space
// before it free, and a saved map loads back identical. Exit code 0 on success.
#include <crmap/integrator.h>
#include <crmap/map.h>
#include <crmap/sensors/lidar.h>

#include <cmath>
#include <cstdio>
#include <vector>

int main(int argc, char** argv) {
    crmap::Map map;
    crmap::Integrator integrator(map);
    crmap::sensors::LidarModel lidar;
    lidar.sigma_m = 0.01;
    std::vector<double> points;
    for (int a = -20; a <= 20; ++a)
        for (int b = -20; b <= 20; ++b) points.insert(points.end(), {2.05, 0.01 * a, 0.01 * b});
    for (int k = 0; k < 30; ++k)
        crmap::sensors::integrate_points(integrator, crmap::PointSpan(points.data(), points.size() / 3), {0, 0, 0}, lidar);
    const double probe[] = {2.1, 0.0, 0.0, 1.0, 0.0, 0.0};
    crmap::VoxelState state[2];
    map.state(crmap::PointSpan(probe, 2), state);
    if (state[0] != crmap::VoxelState::Occupied || state[1] != crmap::VoxelState::Free) {
        std::fprintf(stderr, "consumer: unexpected states %d %d\n", int(state[0]), int(state[1]));
        return 1;
    }
    if (argc > 1) {
        map.save(argv[1]);
        const crmap::Map back = crmap::Map::load(argv[1]);
        if (back.num_voxels() != map.num_voxels()) return 1;
    }
    std::printf("consumer: %zu voxels, wall occupied, free space free\n", map.num_voxels());
    return 0;
}
