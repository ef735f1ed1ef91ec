// Analytic scenes with exact ground truth and simulated range sensors that scan them. Used by tests,
// by the demo when no real data is present, and by evaluation.
#pragma once

#include <cstdint>
#include <optional>
#include <vector>

#include "crmap/geometry.h"

namespace crmap {
namespace sensors {

/// An axis-aligned box [min, max] (m).
struct Box {
    Vec3 min;
    Vec3 max;
};

/// A vertical cylinder: axis through (x, y), radius, from z_min to z_max (m).
struct Cylinder {
    double x = 0.0, y = 0.0, radius = 0.5, z_min = 0.0, z_max = 1.0;
};

/// A closed room (the space inside `interior`, bounded by solid walls of `wall_thickness_m`) holding
/// solid boxes and cylinders.
struct Scene {
    Box interior;
    double wall_thickness_m = 0.3;
    std::vector<Box> boxes;
    std::vector<Cylinder> cylinders;

    /// A 9.9 × 7.9 × 3 m room centred on the origin (floor at z = −0.05) with a 0.7 m square pillar and
    /// a low crate, all faces on the voxel faces of a 0.1 m map: the analytic scene of the core tests
    /// and of the synthetic demo.
    static Scene box_room_with_pillar();

    /// Distance along the unit direction `d` from `o` (inside the room) to the first surface, or
    /// nothing if none is hit within max_range_m.
    std::optional<double> raycast(const Vec3& o, const Vec3& d, double max_range_m) const;

    /// Ground truth: whether point p is inside solid material (a wall, a box or a cylinder).
    bool occupied(const Vec3& p) const;
};

/// A simulated spinning LiDAR: `rays_azimuth` × `rays_elevation` beams spread evenly over 360° and
/// over [elevation_min_rad, elevation_max_rad], with Gaussian range noise.
struct SimulatedLidar {
    int rays_azimuth = 360;
    int rays_elevation = 16;
    double elevation_min_rad = -0.26;
    double elevation_max_rad = 0.26;
    double range_sigma_m = 0.02;
    double max_range_m = 30.0;

    /// One sweep from `origin_world`: world-frame points (packed xyz, doubles). Beams that hit nothing
    /// within range return a point at exactly max_range_m along the beam (a no-return for the
    /// LiDAR model). Deterministic for a given seed.
    std::vector<double> scan(const Scene& scene, const Vec3& origin_world, std::uint64_t seed) const;
};

}  // namespace sensors
}  // namespace crmap
