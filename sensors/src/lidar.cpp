#include "crmap/sensors/lidar.h"

#include <cmath>
#include <sstream>

#include "crmap/errors.h"
#include "text_parse.h"

namespace crmap {
namespace sensors {

namespace {

constexpr double kSqrtTwoPi = 2.5066282746310002;

}  // namespace

void LidarModel::validate() const {
    if (!(std::isfinite(sigma_m) && sigma_m > 0.0)) throw ConfigError("LidarModel.sigma_m must be finite and > 0, got " + detail::describe(sigma_m));
    if (!(std::isfinite(sigma_per_m) && sigma_per_m >= 0.0))
        throw ConfigError("LidarModel.sigma_per_m must be finite and >= 0, got " + detail::describe(sigma_per_m));
    if (!(std::isfinite(max_range_m) && max_range_m > 0.0))
        throw ConfigError("LidarModel.max_range_m must be finite and > 0, got " + detail::describe(max_range_m));
    if (!(spurious_rate > 0.0 && spurious_rate < 1.0))
        throw ConfigError("LidarModel.spurious_rate must be in (0, 1), got " + detail::describe(spurious_rate));
}

double LidarModel::sigma_eff_m(double range_m, double s) const {
    const double sigma = sigma_m + sigma_per_m * range_m;
    return std::sqrt(sigma * sigma + s * s / 12.0);
}

crm_ray LidarModel::return_model(double range_m, double s) const {
    const double sigma = sigma_eff_m(range_m, s);
    crm_ray r{};
    r.kind = CRM_RAY_RANGE;
    r.z = range_m;
    r.inv_two_var = 1.0 / (2.0 * sigma * sigma);
    r.gauss_scale = (1.0 - spurious_rate) / (sigma * kSqrtTwoPi);
    r.spurious = spurious_rate / max_range_m;
    return r;
}

double LidarModel::return_extent_m(double range_m, double s) const {
    return std::fmin(max_range_m, range_m + 4.0 * sigma_eff_m(range_m, s) + s * std::sqrt(3.0));
}

std::vector<double> planar_scan_points_world(double x_m, double y_m, double theta_rad, double first_angle_rad,
                                             double angle_step_rad, const std::vector<double>& ranges_m,
                                             double no_return_at_m, double max_range_m) {
    if (!(std::isfinite(max_range_m) && max_range_m > 0.0))
        throw ConfigError("max_range_m must be finite and > 0, got " + detail::describe(max_range_m));
    if (!(no_return_at_m > 0.0))  // +inf: the laser has no no-return value
        throw ConfigError("no_return_at_m must be > 0 (inf: no reading is a no-return), got " + detail::describe(no_return_at_m));
    // A no-return lies a ten-thousandth beyond max_range_m (4 mm at 40 m): exactly at it, the range
    // recomputed from the world point can round to just below it (39.99999999999999 for 40 m) and read as
    // a return there. The margin is above that rounding for double coordinates anywhere in a map and for
    // float32 ones within kilometres of the origin, and below a voxel.
    const double no_return_range_m = max_range_m * (1.0 + 1e-4);
    std::vector<double> points;
    points.reserve(3 * ranges_m.size());
    for (std::size_t n = 0; n < ranges_m.size(); ++n) {
        const double angle = theta_rad + first_angle_rad + double(n) * angle_step_rad;
        const double range = ranges_m[n] >= no_return_at_m ? no_return_range_m : ranges_m[n];
        points.insert(points.end(), {x_m + range * std::cos(angle), y_m + range * std::sin(angle), 0.0});
    }
    return points;
}

std::vector<RayInput> lidar_rays(const LidarModel& model, const PointSpan& points, const Vec3& origin,
                                 double voxel_size_m, std::size_t* skipped) {
    model.validate();
    if (!(std::isfinite(origin.x) && std::isfinite(origin.y) && std::isfinite(origin.z)))
        throw ConfigError("origin_world is not finite");
    std::vector<RayInput> rays;
    rays.reserve(points.size());
    std::size_t n_skipped = 0;
    for (std::size_t n = 0; n < points.size(); ++n) {
        const Vec3 p = points[n];
        const double dx = p.x - origin.x, dy = p.y - origin.y, dz = p.z - origin.z;
        const double range = std::sqrt(dx * dx + dy * dy + dz * dz);
        if (!std::isfinite(range) || !(range > 0.0)) {
            // A finite point whose distance overflows is not a bad point but an origin (or point) far
            // outside any map: an error, not a skip.
            if (std::isfinite(p.x) && std::isfinite(p.y) && std::isfinite(p.z) && !std::isfinite(range))
                throw ConfigError("point " + std::to_string(n) + ": its distance from origin_world overflows (an origin or point far outside any map)");
            ++n_skipped;
            continue;
        }
        RayInput ray;
        ray.origin_world = origin;
        ray.direction_world = {dx / range, dy / range, dz / range};
        if (range >= model.max_range_m) {
            ray.model.kind = CRM_RAY_NO_RETURN;
            ray.model.z = model.max_range_m;
            ray.model.spurious = model.spurious_rate / model.max_range_m;
            ray.extent_m = model.max_range_m;
        } else {
            ray.model = model.return_model(range, voxel_size_m);
            ray.extent_m = model.return_extent_m(range, voxel_size_m);
        }
        rays.push_back(ray);
    }
    if (skipped) *skipped = n_skipped;
    return rays;
}

IntegrationStats integrate_points(Integrator& integrator, const PointSpan& points_world, const Vec3& origin_world,
                                  const LidarModel& model) {
    std::size_t skipped = 0;
    const auto rays = lidar_rays(model, points_world, origin_world, integrator.map().voxel_size_m(), &skipped);
    IntegrationStats stats = integrator.integrate(rays);
    stats.points_skipped += skipped;
    return stats;
}

std::vector<RayInput> scan_rays(const LidarModel& model, const PointSpan& points_sensor, const Pose& T_given,
                                double voxel_size_m, std::size_t* skipped) {
    // A rotation within the pose tolerance (1e-3: float32 sources, printed quaternions) is used as its
    // nearest rotation; beyond it ConfigError names the parameter.
    const Pose T_world_sensor = T_given.orthonormalized("T_world_sensor");
    std::vector<double> world(points_sensor.size() * 3);
    for (std::size_t n = 0; n < points_sensor.size(); ++n) {
        const Vec3 p = T_world_sensor.apply(points_sensor[n]);
        world[3 * n] = p.x;
        world[3 * n + 1] = p.y;
        world[3 * n + 2] = p.z;
    }
    return lidar_rays(model, PointSpan(world.data(), points_sensor.size()), T_world_sensor.t, voxel_size_m, skipped);
}

IntegrationStats integrate_scan(Integrator& integrator, const PointSpan& points_sensor, const Pose& T_world_sensor,
                                const LidarModel& model) {
    std::size_t skipped = 0;
    const auto rays = scan_rays(model, points_sensor, T_world_sensor, integrator.map().voxel_size_m(), &skipped);
    IntegrationStats stats = integrator.integrate(rays);
    stats.points_skipped += skipped;
    return stats;
}

}  // namespace sensors
}  // namespace crmap
