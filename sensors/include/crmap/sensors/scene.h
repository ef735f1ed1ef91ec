// Analytic scenes with exact ground truth and simulated range sensors that scan them. Used by tests,
// by the demo when no real data is present, and by evaluation.
#pragma once

#include <cstdint>
#include <optional>
#include <vector>

#include "crmap/geometry.h"
#include "crmap/sensors/camera.h"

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

/// A solid ball (m).
struct Sphere {
    Vec3 center;
    double radius = 0.5;
};

/// A closed room (the space inside `interior`, bounded by solid walls of `wall_thickness_m`) holding
/// solid boxes, cylinders and spheres.
struct Scene {
    Box interior;
    double wall_thickness_m = 0.3;
    std::vector<Box> boxes;
    std::vector<Cylinder> cylinders;
    std::vector<Sphere> spheres;

    /// A 9.9 × 7.9 × 3 m room centred on the origin (floor at z = −0.05) with a 0.7 m square pillar and
    /// a low crate, all faces on the voxel faces of a 0.1 m map: the analytic scene of the core tests
    /// and of the synthetic demo.
    static Scene box_room_with_pillar();

    /// box_room_with_pillar furnished: a table (0.1 m top on four 0.1 m legs), a shelf against a wall,
    /// a 0.45 m ball, and two thin structures off the voxel grid, a 3.5 cm pole from floor to ceiling
    /// and a 4 cm board. The box faces lie on 0.1 m voxel faces; the ball, pole and board do not. The
    /// poses of evaluation_path() keep clear of all of them. The evaluation suite's default scene.
    static Scene furnished_room();
    /// Sensor positions inside furnished_room() (and box_room_with_pillar()), 1.2 m above the floor,
    /// at least 0.3 m from every solid.
    static std::vector<Vec3> evaluation_path();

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

/// A simulated stereo or depth camera: renders the scene's depth (along the optical axis) for every
/// pixel and adds Gaussian noise in disparity, d = f·b / depth + N(0, σ_d²), as a real stereo camera
/// errs (crm.md §3); pixels beyond max_range_m or without a surface read 0 (invalid).
struct SimulatedDepthCamera {
    int width = 160;
    int height = 120;
    double fx = 140.0, fy = 140.0, cx = 79.5, cy = 59.5;
    double baseline_m = 0.1;
    double sigma_disparity_px = 0.5;
    double max_range_m = 8.0;

    /// The depth image (metres, row-major) seen from T_world_camera (optical frame: x right, y down,
    /// z forward). Deterministic for a given seed.
    std::vector<float> render(const Scene& scene, const Pose& T_world_camera, std::uint64_t seed) const;

    /// The camera's own forward model, as its simulation draws it (f, b, σ_d, max range), trusting depths
    /// from `min_range_m`; and its intrinsics.
    StereoModel stereo_model(double min_range_m = 0.3) const;
    PinholeIntrinsics intrinsics() const { return {fx, fy, cx, cy}; }
};

/// The pose of a camera at `position` looking along `forward` with `up` roughly up (world frame), as an
/// optical frame (x right, y down, z forward).
Pose look_at(const Vec3& position, const Vec3& forward, const Vec3& up = {0.0, 0.0, 1.0});

}  // namespace sensors
}  // namespace crmap
