// Voxel traversal of a ray segment (Amanatides & Woo's 3D DDA) in the cell-centred index convention
// of map_impl.h. Internal to the engine.
#pragma once

#include <openvdb/openvdb.h>

#include <cmath>
#include <limits>

#include "crmap/geometry.h"
#include "map_impl.h"

namespace crmap {
namespace detail {

/// The most voxels traverse_voxels visits on a segment of `extent_m`: it crosses at most L/s + 1 planes
/// per axis.
inline std::size_t max_traversal_steps(double extent_m, double voxel_size_m) {
    return std::size_t(3 * (static_cast<long long>(extent_m * (1.0 / voxel_size_m)) + 2));
}

/// Calls emit(coord, r_m) for every voxel that the segment origin + t·direction, t ∈ [0, extent_m],
/// passes through, in order from the origin, each voxel once; r_m is the distance from the origin
/// to the projection of the voxel's centre on the ray (crm.md §2). `direction` is a unit vector.
template <class Emit>
void traverse_voxels(const Vec3& origin, const Vec3& direction, double extent_m, double voxel_size_m, Emit&& emit) {
    const double inv_s = 1.0 / voxel_size_m;
    const double o[3] = {origin.x, origin.y, origin.z};
    const double d[3] = {direction.x, direction.y, direction.z};
    int ijk[3];
    int step[3];
    double t_max[3];
    double t_delta[3];
    const double inf = std::numeric_limits<double>::infinity();
    for (int a = 0; a < 3; ++a) {
        const double u = shifted_index_coordinate(o[a], inv_s);
        ijk[a] = int(std::floor(u));
        if (d[a] > 0.0) {
            step[a] = 1;
            t_delta[a] = voxel_size_m / d[a];
            t_max[a] = (double(ijk[a]) + 1.0 - u) * t_delta[a];
        } else if (d[a] < 0.0) {
            step[a] = -1;
            t_delta[a] = -voxel_size_m / d[a];
            t_max[a] = (u - double(ijk[a])) * t_delta[a];
        } else {
            step[a] = 0;
            t_delta[a] = inf;
            t_max[a] = inf;
        }
    }
    const std::size_t max_steps = max_traversal_steps(extent_m, voxel_size_m);
    for (std::size_t n = 0; n < max_steps; ++n) {
        const double r = (double(ijk[0]) * voxel_size_m - o[0]) * d[0] + (double(ijk[1]) * voxel_size_m - o[1]) * d[1] +
                         (double(ijk[2]) * voxel_size_m - o[2]) * d[2];
        emit(openvdb::Coord(ijk[0], ijk[1], ijk[2]), r);
        int a = 0;
        if (t_max[1] < t_max[a]) a = 1;
        if (t_max[2] < t_max[a]) a = 2;
        if (!(t_max[a] <= extent_m)) break;
        ijk[a] += step[a];
        t_max[a] += t_delta[a];
    }
}

}  // namespace detail
}  // namespace crmap
