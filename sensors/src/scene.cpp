#include "crmap/sensors/scene.h"

#include <cmath>
#include <limits>
#include <random>

namespace crmap {
namespace sensors {

namespace {

constexpr double kInf = std::numeric_limits<double>::infinity();

bool inside(const Box& b, const Vec3& p) {
    return p.x >= b.min.x && p.x <= b.max.x && p.y >= b.min.y && p.y <= b.max.y && p.z >= b.min.z && p.z <= b.max.z;
}

// Entry distance of the ray into a solid box (0 if the origin is inside), or +inf.
double ray_box(const Box& b, const Vec3& o, const Vec3& d) {
    double t0 = 0.0, t1 = kInf;
    const double lo[3] = {b.min.x, b.min.y, b.min.z}, hi[3] = {b.max.x, b.max.y, b.max.z};
    const double oo[3] = {o.x, o.y, o.z}, dd[3] = {d.x, d.y, d.z};
    for (int a = 0; a < 3; ++a) {
        if (dd[a] == 0.0) {
            if (oo[a] < lo[a] || oo[a] > hi[a]) return kInf;
            continue;
        }
        double ta = (lo[a] - oo[a]) / dd[a], tb = (hi[a] - oo[a]) / dd[a];
        if (ta > tb) std::swap(ta, tb);
        t0 = std::fmax(t0, ta);
        t1 = std::fmin(t1, tb);
        if (t0 > t1) return kInf;
    }
    return t0;
}

// Distance at which the ray leaves the room's interior box (where the walls begin).
double ray_exit(const Box& b, const Vec3& o, const Vec3& d) {
    double t = kInf;
    const double lo[3] = {b.min.x, b.min.y, b.min.z}, hi[3] = {b.max.x, b.max.y, b.max.z};
    const double oo[3] = {o.x, o.y, o.z}, dd[3] = {d.x, d.y, d.z};
    for (int a = 0; a < 3; ++a) {
        if (dd[a] > 0.0) t = std::fmin(t, (hi[a] - oo[a]) / dd[a]);
        if (dd[a] < 0.0) t = std::fmin(t, (lo[a] - oo[a]) / dd[a]);
    }
    return std::fmax(t, 0.0);
}

double ray_cylinder(const Cylinder& c, const Vec3& o, const Vec3& d) {
    double best = kInf;
    const double ox = o.x - c.x, oy = o.y - c.y;
    const double a = d.x * d.x + d.y * d.y;
    const double b = 2.0 * (ox * d.x + oy * d.y);
    const double cc = ox * ox + oy * oy - c.radius * c.radius;
    if (cc <= 0.0 && o.z >= c.z_min && o.z <= c.z_max) return 0.0;  // origin inside
    if (a > 0.0) {
        const double disc = b * b - 4.0 * a * cc;
        if (disc >= 0.0) {
            const double t = (-b - std::sqrt(disc)) / (2.0 * a);
            const double z = o.z + t * d.z;
            if (t >= 0.0 && z >= c.z_min && z <= c.z_max) best = t;
        }
    }
    if (d.z != 0.0)  // the caps
        for (double zc : {c.z_min, c.z_max}) {
            const double t = (zc - o.z) / d.z;
            const double x = ox + t * d.x, y = oy + t * d.y;
            if (t >= 0.0 && x * x + y * y <= c.radius * c.radius) best = std::fmin(best, t);
        }
    return best;
}

// Entry distance of the ray into a solid ball (0 if the origin is inside), or +inf.
double ray_sphere(const Sphere& sp, const Vec3& o, const Vec3& d) {
    const double ox = o.x - sp.center.x, oy = o.y - sp.center.y, oz = o.z - sp.center.z;
    const double c = ox * ox + oy * oy + oz * oz - sp.radius * sp.radius;
    if (c <= 0.0) return 0.0;
    const double b = ox * d.x + oy * d.y + oz * d.z;  // d is unit length
    const double disc = b * b - c;
    if (disc < 0.0) return kInf;
    const double t = -b - std::sqrt(disc);
    return t >= 0.0 ? t : kInf;
}

}  // namespace

Scene Scene::furnished_room() {
    Scene s = box_room_with_pillar();
    s.boxes.push_back({{-1.45, -2.45, 0.65}, {0.45, -1.35, 0.75}});  // table top
    for (double x : {-1.45, 0.35})
        for (double y : {-2.45, -1.45}) s.boxes.push_back({{x, y, -0.05}, {x + 0.1, y + 0.1, 0.65}});  // legs
    s.boxes.push_back({{3.55, 2.95, -0.05}, {4.95, 3.95, 1.95}});  // shelf
    s.spheres.push_back({{-1.0, 2.0, 1.0}, 0.45});
    s.cylinders.push_back({2.8, -2.2, 0.035, -0.05, 2.95});         // thin pole
    s.boxes.push_back({{-4.0, -1.52, -0.05}, {-2.5, -1.48, 1.5}});  // thin board
    return s;
}

std::vector<Vec3> Scene::evaluation_path() {
    return {{-3.0, -2.0, 1.2}, {-1.0, -3.0, 1.2}, {1.0, -2.0, 1.2}, {3.0, -2.9, 1.2},
            {3.5, 0.0, 1.2},   {2.5, 2.5, 1.2},   {0.0, 2.5, 1.2},  {-3.0, 2.0, 1.2}};
}

Scene Scene::box_room_with_pillar() {
    Scene s;
    // Every face lies halfway between multiples of 0.1 m, i.e. on voxel faces of a 0.1 m map, so each
    // voxel of such a map is entirely solid or entirely free (CRM's m is the blocked fraction).
    s.interior = {{-4.95, -3.95, -0.05}, {4.95, 3.95, 2.95}};
    s.wall_thickness_m = 0.3;
    s.boxes.push_back({{1.15, -0.35, -0.05}, {1.85, 0.35, 2.95}});
    s.boxes.push_back({{-3.05, 0.95, -0.05}, {-2.35, 1.95, 0.75}});  // a low crate
    return s;
}

std::optional<double> Scene::raycast(const Vec3& o, const Vec3& d, double max_range_m) const {
    double t = ray_exit(interior, o, d);
    for (const Box& b : boxes) t = std::fmin(t, ray_box(b, o, d));
    for (const Cylinder& c : cylinders) t = std::fmin(t, ray_cylinder(c, o, d));
    for (const Sphere& sp : spheres) t = std::fmin(t, ray_sphere(sp, o, d));
    if (t > max_range_m) return std::nullopt;
    return t;
}

bool Scene::occupied(const Vec3& p) const {
    const double w = wall_thickness_m;
    const Box outer{{interior.min.x - w, interior.min.y - w, interior.min.z - w},
                    {interior.max.x + w, interior.max.y + w, interior.max.z + w}};
    if (inside(outer, p) && !inside(interior, p)) return true;
    for (const Box& b : boxes)
        if (inside(b, p)) return true;
    for (const Cylinder& c : cylinders) {
        const double dx = p.x - c.x, dy = p.y - c.y;
        if (dx * dx + dy * dy <= c.radius * c.radius && p.z >= c.z_min && p.z <= c.z_max) return true;
    }
    for (const Sphere& sp : spheres) {
        const double dx = p.x - sp.center.x, dy = p.y - sp.center.y, dz = p.z - sp.center.z;
        if (dx * dx + dy * dy + dz * dz <= sp.radius * sp.radius) return true;
    }
    return false;
}

std::vector<double> SimulatedLidar::scan(const Scene& scene, const Vec3& o, std::uint64_t seed) const {
    std::mt19937_64 rng(seed);
    std::normal_distribution<double> noise(0.0, range_sigma_m);
    std::vector<double> points;
    points.reserve(std::size_t(rays_azimuth) * std::size_t(rays_elevation) * 3);
    const double two_pi = 6.283185307179586;
    for (int e = 0; e < rays_elevation; ++e) {
        const double el = rays_elevation == 1
                              ? 0.5 * (elevation_min_rad + elevation_max_rad)
                              : elevation_min_rad + (elevation_max_rad - elevation_min_rad) * e / (rays_elevation - 1);
        for (int a = 0; a < rays_azimuth; ++a) {
            const double az = two_pi * a / rays_azimuth;
            const Vec3 d{std::cos(el) * std::cos(az), std::cos(el) * std::sin(az), std::sin(el)};
            const auto hit = scene.raycast(o, d, max_range_m);
            const double range = hit ? std::fmax(0.0, *hit + noise(rng)) : max_range_m;
            points.push_back(o.x + range * d.x);
            points.push_back(o.y + range * d.y);
            points.push_back(o.z + range * d.z);
        }
    }
    return points;
}

std::vector<float> SimulatedDepthCamera::render(const Scene& scene, const Pose& T, std::uint64_t seed) const {
    std::mt19937_64 rng(seed);
    std::normal_distribution<double> noise(0.0, sigma_disparity_px);
    const double fb = fx * baseline_m;
    std::vector<float> depth(std::size_t(width) * std::size_t(height), 0.0f);
    for (int v = 0; v < height; ++v)
        for (int u = 0; u < width; ++u) {
            const double x = (u - cx) / fx, y = (v - cy) / fy, n = std::sqrt(x * x + y * y + 1.0);
            const Vec3 dc{x / n, y / n, 1.0 / n};
            const Vec3 dw{T.R[0] * dc.x + T.R[1] * dc.y + T.R[2] * dc.z, T.R[3] * dc.x + T.R[4] * dc.y + T.R[5] * dc.z,
                          T.R[6] * dc.x + T.R[7] * dc.y + T.R[8] * dc.z};
            const auto hit = scene.raycast(T.t, dw, max_range_m * n);
            if (!hit) continue;
            const double z = *hit / n;  // depth along the optical axis
            const double d = fb / z + noise(rng);
            if (d > 0.0 && fb / d < max_range_m) depth[std::size_t(v) * std::size_t(width) + std::size_t(u)] = float(fb / d);
        }
    return depth;
}

Pose look_at(const Vec3& p, const Vec3& forward, const Vec3& up) {
    auto norm = [](Vec3 a) {
        const double n = std::sqrt(a.x * a.x + a.y * a.y + a.z * a.z);
        return Vec3{a.x / n, a.y / n, a.z / n};
    };
    auto cross = [](const Vec3& a, const Vec3& b) {
        return Vec3{a.y * b.z - a.z * b.y, a.z * b.x - a.x * b.z, a.x * b.y - a.y * b.x};
    };
    const Vec3 z = norm(forward);
    const Vec3 x = norm(cross(z, up));  // right
    const Vec3 y = cross(z, x);         // down
    Pose T;
    T.R = {x.x, y.x, z.x, x.y, y.y, z.y, x.z, y.z, z.z};  // columns: the optical axes in the world
    T.t = p;
    T.validate("look_at");
    return T;
}

StereoModel SimulatedDepthCamera::stereo_model(double min_range_m) const {
    StereoModel m;
    m.focal_px = fx;
    m.baseline_m = baseline_m;
    m.sigma_disparity_px = sigma_disparity_px;
    m.max_range_m = max_range_m;
    m.min_range_m = min_range_m;
    return m;
}

}  // namespace sensors
}  // namespace crmap
