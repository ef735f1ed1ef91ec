// LiDAR and other range sensors: the forward model of crm.md §3 and the point-cloud frontends that
// turn one sweep into rays for the engine.
#pragma once

#include <vector>

#include "crmap/geometry.h"
#include "crmap/integrator.h"

namespace crmap {
namespace sensors {

/// Range-sensor forward model (crm.md §3):
///   p(z | c = l) = (1 − ε) N(z; r_l, σ_eff²) + ε / z_max,   p(z | c = ∞) = ε / z_max,
/// with σ_r(z) = sigma_m + sigma_per_m · z and σ_eff² = σ_r² + s²/12 for voxel edge s (ours: a σ
/// below the voxel size would make the cause posterior jump between neighbouring voxels). A small
/// copyable value; defaults suit a spinning or solid-state LiDAR at centimetre noise.
struct LidarModel {
    double sigma_m = 0.03;        ///< range noise σ at zero range (m), > 0
    double sigma_per_m = 0.0;     ///< growth of σ with range (m per m), ≥ 0
    double max_range_m = 30.0;    ///< z_max (m): returns at or beyond it are no-returns carving to it
    double spurious_rate = 0.01;  ///< ε in (0, 1): share of returns not caused by the voxel they hit

    /// Throws ConfigError naming the first invalid field.
    void validate() const;
    /// σ_eff at measured range z for voxel edge s (m).
    double sigma_eff_m(double range_m, double voxel_size_m) const;
    /// The kernel's forward model for a return at range z (crm.md §3).
    crm_ray return_model(double range_m, double voxel_size_m) const;
    /// How far a return at range z is traversed: min(z_max, z + 4σ_eff + one voxel diagonal)
    /// (crm.md §4; beyond that the factor is 1 to ~1e-4).
    double return_extent_m(double range_m, double voxel_size_m) const;
};

/// The world points (packed x y z, in the plane z = 0) of a planar scan taken at (x_m, y_m) with heading
/// theta_rad: beam n points at theta_rad + first_angle_rad + n·angle_step_rad. Readings at or beyond
/// `no_return_at_m` (a laser's no-return value; infinity: none) are placed just beyond `max_range_m` along
/// their beam (a ten-thousandth of it), so that a LidarModel of that max range treats them as no-returns
/// whatever the rounding of the point. Throws ConfigError unless max_range_m is finite and > 0 and
/// no_return_at_m > 0.
std::vector<double> planar_scan_points_world(double x_m, double y_m, double theta_rad, double first_angle_rad,
                                             double angle_step_rad, const std::vector<double>& ranges_m,
                                             double no_return_at_m, double max_range_m);

/// Forms the rays of one sweep of points measured from one origin (world frame). Points at or
/// beyond max_range_m become no-returns along their direction, carving to max_range_m; non-finite
/// points and points at the origin are skipped and counted in *skipped. An empty cloud gives no rays,
/// as a cloud of skipped points does (a sensor facing open sky, a filter that kept nothing). Throws
/// ConfigError if the model or origin is invalid, or a finite point's distance from the origin
/// overflows (an origin or point far outside any map).
std::vector<RayInput> lidar_rays(const LidarModel& model, const PointSpan& points_world, const Vec3& origin_world,
                                 double voxel_size_m, std::size_t* skipped);

/// The rays of a sensor-frame cloud taken at pose T_world_sensor (the sensor at the frame's origin):
/// lidar_rays of the points moved into the world frame. Throws ConfigError if the pose is not a finite
/// rigid transform, or as lidar_rays does.
std::vector<RayInput> scan_rays(const LidarModel& model, const PointSpan& points_sensor, const Pose& T_world_sensor,
                                double voxel_size_m, std::size_t* skipped);

/// Integrates a cloud of world-frame points measured from origin_world (crm.md §2–§4).
IntegrationStats integrate_points(Integrator& integrator, const PointSpan& points_world, const Vec3& origin_world,
                                  const LidarModel& model);

/// Integrates a cloud in the sensor frame taken at pose T_world_sensor (the sensor sits at the
/// frame's origin). Throws ConfigError if the pose is not a finite rigid transform.
IntegrationStats integrate_scan(Integrator& integrator, const PointSpan& points_sensor, const Pose& T_world_sensor,
                                const LidarModel& model);

}  // namespace sensors
}  // namespace crmap
