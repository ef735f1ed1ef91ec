// Which voxels a ray segment crosses, as the integrator sees them: Amanatides & Woo's 3D DDA in the
// cell-centred index convention of crmap/map.h (voxel (i, j, k) is centred at (i, j, k) · s). This is
// the traversal every backend's integration runs (crm.md §2), so a caller gets exactly the voxels, in
// the order and with the distances, that an integrated ray of the same origin, direction and extent
// reaches (and creates, where the map has not stored them yet).
//
// Header-only, for speed (a callback per voxel, inlined). The library compiles it with
// -ffp-contract=off; code that includes it with floating-point contraction on (clang's default) may see
// distances that differ from the integrator's in the last bit.
#pragma once

#include <cmath>
#include <cstddef>
#include <limits>

#include "crmap/geometry.h"
#include "crmap/kernels/crm_math.h"
#include "crmap/map.h"

namespace crmap {

/// The continuous voxel coordinate of a world coordinate x_m along one axis, for inv_voxel_size_per_m
/// = 1 / voxel edge: x / s + ½, whose floor is the index of the voxel that holds x (the cell-centred
/// convention of crmap/map.h, floor(p/s + ½), as Map::index_of states it).
inline double shifted_index_coordinate(double x_m, double inv_voxel_size_per_m) { return x_m * inv_voxel_size_per_m + 0.5; }

/// The most voxels traverse_voxels visits on a segment of `extent_m` for voxel edge `voxel_size_m`:
/// the segment crosses at most extent_m / voxel_size_m + 1 planes per axis. For sizing buffers ahead
/// of a traversal.
inline std::size_t max_traversal_steps(double extent_m, double voxel_size_m) {
    return std::size_t(crm_max_traversal_steps(extent_m, voxel_size_m));
}

/// Calls emit(voxel, r_m) for every voxel (a VoxelIndex, as Map::index_of names it) that the segment
/// origin_world + t · direction_world, t ∈ [0, extent_m], passes through, in order from the origin,
/// each voxel once; r_m is the distance (m) from the origin to the projection of the voxel's centre on
/// the ray (crm.md §2). The first voxel is Map::index_of(origin_world), the last the voxel that holds
/// the segment's end. At most max_traversal_steps(extent_m, voxel_size_m) calls. The DDA itself is
/// crm_dda_begin / crm_dda_next of crmap/kernels/crm_math.h, which the opencl backend's device
/// traversal runs too.
///
/// Preconditions, which Integrator::integrate checks of every ray (throwing ConfigError) and this
/// function does not: voxel_size_m > 0, direction_world a unit vector, extent_m finite and ≥ 0, and
/// both ends of the segment finite and within the map's ±2^30-voxel index range. The result is
/// undefined otherwise.
template <class Emit>
void traverse_voxels(const Vec3& origin_world, const Vec3& direction_world, double extent_m, double voxel_size_m,
                     Emit&& emit) {
    crm_dda t;
    crm_dda_begin(&t, origin_world.x, origin_world.y, origin_world.z, direction_world.x, direction_world.y,
                  direction_world.z, extent_m, voxel_size_m);
    int ijk[3];
    double r_m;
    while (crm_dda_next(&t, ijk, &r_m)) emit(VoxelIndex{ijk[0], ijk[1], ijk[2]}, r_m);
}

}  // namespace crmap
