#include "crmap/sensors/pose_uncertainty.h"

#include <algorithm>
#include <cmath>
#include <random>
#include <string>

#include "crmap/errors.h"
#include "text_parse.h"

namespace crmap {
namespace sensors {

namespace {

using Mat3 = std::array<double, 9>;

Mat3 multiply(const Mat3& a, const Mat3& b) {
    Mat3 c{};
    for (int i = 0; i < 3; ++i)
        for (int j = 0; j < 3; ++j)
            for (int k = 0; k < 3; ++k) c[3 * i + j] += a[3 * i + k] * b[3 * k + j];
    return c;
}

Mat3 transpose(const Mat3& a) { return {a[0], a[3], a[6], a[1], a[4], a[7], a[2], a[5], a[8]}; }

Vec3 mat_vec(const Mat3& R, const Vec3& d) {
    return {R[0] * d.x + R[1] * d.y + R[2] * d.z, R[3] * d.x + R[4] * d.y + R[5] * d.z,
            R[6] * d.x + R[7] * d.y + R[8] * d.z};
}

// Exp of a rotation vector (Rodrigues).
Mat3 exp_so3(double rx, double ry, double rz) {
    const double theta = std::sqrt(rx * rx + ry * ry + rz * rz);
    const Mat3 K{0.0, -rz, ry, rz, 0.0, -rx, -ry, rx, 0.0};
    const Mat3 K2 = multiply(K, K);
    double a = 1.0, b = 0.5;  // sin θ / θ and (1 − cos θ) / θ² to second order at θ → 0
    if (theta > 1e-8) {
        a = std::sin(theta) / theta;
        b = (1.0 - std::cos(theta)) / (theta * theta);
    }
    Mat3 R{1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0};
    for (int i = 0; i < 9; ++i) R[std::size_t(i)] += a * K[std::size_t(i)] + b * K2[std::size_t(i)];
    return R;
}

// Lower Cholesky factor of a symmetric positive semi-definite n×n matrix (row-major `a` with row
// stride `lda`); a pivot within `tol` of zero gives a zero column. Returns false if the matrix is
// not positive semi-definite.
bool cholesky_psd(const double* a, int n, int lda, double tol, std::vector<double>& L) {
    L.assign(std::size_t(n * n), 0.0);
    for (int j = 0; j < n; ++j) {
        double d = a[j * lda + j];
        for (int k = 0; k < j; ++k) d -= L[std::size_t(j * n + k)] * L[std::size_t(j * n + k)];
        if (d < -tol) return false;
        if (d <= tol) {
            for (int i = j + 1; i < n; ++i) {
                double v = a[i * lda + j];
                for (int k = 0; k < j; ++k) v -= L[std::size_t(i * n + k)] * L[std::size_t(j * n + k)];
                if (std::fabs(v) > std::sqrt(tol) * 1e3) return false;  // off-diagonal mass on a null pivot
            }
            continue;
        }
        const double ljj = std::sqrt(d);
        L[std::size_t(j * n + j)] = ljj;
        for (int i = j + 1; i < n; ++i) {
            double v = a[i * lda + j];
            for (int k = 0; k < j; ++k) v -= L[std::size_t(i * n + k)] * L[std::size_t(j * n + k)];
            L[std::size_t(i * n + j)] = v / ljj;
        }
    }
    return true;
}

// Φ⁻¹(p) by bisection on erfc: exact to double precision, deterministic, and called at most
// max_samples times per scan.
double normal_quantile(double p) {
    double lo = -40.0, hi = 40.0;
    for (int it = 0; it < 200 && hi - lo > 1e-15; ++it) {
        const double mid = 0.5 * (lo + hi);
        (0.5 * std::erfc(-mid / std::sqrt(2.0)) < p ? lo : hi) = mid;
    }
    return 0.5 * (lo + hi);
}

// Standard normal draws by Box–Muller over a 64-bit Mersenne twister: the same sequence on every
// platform for a seed (std::normal_distribution's algorithm is the library's choice).
class Normal {
public:
    explicit Normal(std::uint64_t seed) : rng_(seed) {}
    double operator()() {
        if (have_spare_) {
            have_spare_ = false;
            return spare_;
        }
        const double u1 = (double(rng_() >> 11) + 0.5) * 0x1.0p-53, u2 = double(rng_() >> 11) * 0x1.0p-53;
        const double r = std::sqrt(-2.0 * std::log(u1)), phi = 2.0 * 3.14159265358979323846 * u2;
        spare_ = r * std::sin(phi);
        have_spare_ = true;
        return r * std::cos(phi);
    }

private:
    std::mt19937_64 rng_;
    double spare_ = 0.0;
    bool have_spare_ = false;
};

// Convolves an extra variance along the ray (m²) into a return's Gaussian: in range for a range
// model, through |∂d/∂r| = z_d² / (f b / cos θ) at the measured range for a disparity model. The
// Gaussian keeps its mass (gauss_scale ∝ 1/σ); the traversal reaches 4 of the extra σ further.
void convolve_along_ray(RayInput& ray, double variance_m2) {
    crm_ray& m = ray.model;
    if (m.kind == CRM_RAY_NO_RETURN || !(variance_m2 > 0.0)) return;
    double extra = variance_m2;
    if (m.kind == CRM_RAY_DISPARITY) {
        const double slope = m.z * m.z / m.focal_baseline;
        extra *= slope * slope;
    }
    const double var = 1.0 / (2.0 * m.inv_two_var), var_new = var + extra;
    m.inv_two_var = 1.0 / (2.0 * var_new);
    m.gauss_scale *= std::sqrt(var / var_new);
    ray.extent_m += 4.0 * std::sqrt(variance_m2);
}

}  // namespace

PoseCovariance PoseCovariance::full(const double* c) {
    PoseCovariance p;
    std::copy(c, c + 36, p.cov.begin());
    p.validate();
    return p;
}

PoseCovariance PoseCovariance::planar_xy_theta(const double* c) {
    PoseCovariance p;
    p.planar = true;
    const int slot[3] = {0, 1, 5};  // x, y, θ → x, y, rz
    for (int i = 0; i < 3; ++i)
        for (int j = 0; j < 3; ++j) p.cov[std::size_t(6 * slot[i] + slot[j])] = c[3 * i + j];
    p.validate();
    return p;
}

void PoseCovariance::validate() const {
    double scale = 0.0;
    for (double v : cov) {
        if (!std::isfinite(v)) throw ConfigError("pose covariance: entries must be finite, got " + detail::describe(v));
        scale = std::max(scale, std::fabs(v));
    }
    for (int i = 0; i < 6; ++i)
        for (int j = 0; j < i; ++j)
            if (std::fabs(cov[std::size_t(6 * i + j)] - cov[std::size_t(6 * j + i)]) > 1e-9 * scale)
                throw ConfigError("pose covariance: not symmetric at (" + std::to_string(i) + ", " + std::to_string(j) + ")");
    if (planar)
        for (int i = 0; i < 6; ++i)
            for (int j = 0; j < 6; ++j) {
                const bool used = (i == 0 || i == 1 || i == 5) && (j == 0 || j == 1 || j == 5);
                if (!used && cov[std::size_t(6 * i + j)] != 0.0)
                    throw ConfigError("pose covariance: a planar covariance has only x, y and θ entries");
            }
    std::vector<double> L;
    if (!cholesky_psd(cov.data(), 6, 6, 1e-12 * scale, L))
        throw ConfigError("pose covariance: not positive semi-definite");
}

double PoseCovariance::max_rotation_variance() const { return std::max({cov[21], cov[28], cov[35]}); }

bool PoseCovariance::is_zero() const {
    return std::all_of(cov.begin(), cov.end(), [](double v) { return v == 0.0; });
}

void PoseSamplingOptions::validate() const {
    if (!(std::isfinite(max_mean_error_rad) && max_mean_error_rad > 0.0))
        throw ConfigError("PoseSamplingOptions.max_mean_error_rad must be finite and > 0, got " +
                          detail::describe(max_mean_error_rad));
    if (max_samples < 1 || max_samples > 4096)
        throw ConfigError("PoseSamplingOptions.max_samples must be in [1, 4096], got " + std::to_string(max_samples));
}

int pose_sample_count(double variance, const PoseSamplingOptions& options) {
    options.validate();
    if (!(std::isfinite(variance) && variance >= 0.0))
        throw ConfigError("rotation variance must be finite and >= 0, got " + detail::describe(variance));
    const double eps = options.max_mean_error_rad;
    // The ratio's last-bit rounding must not add a sample (4 · 0.1² / 0.01² is 400.00000000000006).
    const double m = std::ceil(4.0 * variance / (eps * eps) * (1.0 - 1e-12));
    return int(std::clamp(m, 1.0, double(options.max_samples)));
}

std::vector<WeightedPose> sample_rotations(const Pose& T, const PoseCovariance& covariance, const PoseSamplingOptions& options) {
    T.validate("T_world_sensor");
    covariance.validate();
    const int M = pose_sample_count(covariance.max_rotation_variance(), options);
    std::vector<WeightedPose> samples(std::size_t(M), WeightedPose{T, 1.0 / M});
    if (M == 1) return samples;
    if (covariance.planar) {
        const double sigma = std::sqrt(covariance.cov[35]);
        for (int j = 0; j < M; ++j) {
            const Mat3 dR = exp_so3(0.0, 0.0, sigma * normal_quantile((j + 0.5) / M));
            samples[std::size_t(j)].T.R = multiply(dR, T.R);  // about the world's z axis
        }
        return samples;
    }
    std::vector<double> L;
    double scale = 0.0;
    for (double v : covariance.cov) scale = std::max(scale, std::fabs(v));
    cholesky_psd(covariance.cov.data() + 21, 3, 6, 1e-12 * scale, L);  // the rotation block, rows/cols 3–5
    Normal normal(options.seed);
    for (int j = 0; j + 1 < M; j += 2) {
        const double n[3] = {normal(), normal(), normal()};
        double r[3] = {0.0, 0.0, 0.0};
        for (int i = 0; i < 3; ++i)
            for (int k = 0; k <= i; ++k) r[i] += L[std::size_t(3 * i + k)] * n[k];
        samples[std::size_t(j)].T.R = multiply(T.R, exp_so3(r[0], r[1], r[2]));  // in the sensor frame
        samples[std::size_t(j + 1)].T.R = multiply(T.R, exp_so3(-r[0], -r[1], -r[2]));
    }
    return samples;  // an odd M keeps the estimate itself as its last sample
}

std::vector<RayInput> pose_sample_rays(const std::vector<RayInput>& rays, const Pose& T, const PoseCovariance& covariance,
                                       const PoseSamplingOptions& options) {
    const auto samples = sample_rotations(T, covariance, options);
    if (covariance.is_zero()) return rays;
    // Each sample's rotation in the world frame about the sensor: d_j = R_j Rᵀ d.
    std::vector<Mat3> dR;
    for (const WeightedPose& s : samples) dR.push_back(multiply(s.T.R, transpose(T.R)));
    const auto& c = covariance.cov;
    const Mat3 cov_t{c[0], c[1], c[2], c[6], c[7], c[8], c[12], c[13], c[14]};
    const bool grouped = samples.size() > 1;
    std::vector<RayInput> out;
    out.reserve(rays.size() * samples.size());
    std::uint32_t group = 0;
    for (std::size_t n = 0; n < rays.size(); ++n) {
        const RayInput& ray = rays[n];
        if (ray.origin_world.x != T.t.x || ray.origin_world.y != T.t.y || ray.origin_world.z != T.t.z)
            throw ConfigError("pose_sample_rays: ray " + std::to_string(n) + " does not start at T_world_sensor.t");
        if (grouped && ++group == 0) group = 1;  // consecutive groups differ; ids may wrap
        for (std::size_t j = 0; j < samples.size(); ++j) {
            RayInput s = ray;
            // Renormalised: a pose read from a file is a rotation only to ~1e-5 (Pose::validate).
            Vec3 d = mat_vec(dR[j], ray.direction_world);
            const double norm = std::sqrt(d.x * d.x + d.y * d.y + d.z * d.z);
            s.direction_world = {d.x / norm, d.y / norm, d.z / norm};
            d = s.direction_world;
            const Vec3 Cd = mat_vec(cov_t, d);
            convolve_along_ray(s, d.x * Cd.x + d.y * Cd.y + d.z * Cd.z);
            s.group = grouped ? group : 0;
            s.weight = samples[j].weight;
            out.push_back(s);
        }
    }
    return out;
}

namespace {

IntegrationStats integrate_sampled(Integrator& integrator, const std::vector<RayInput>& rays, const Pose& T,
                                   const PoseCovariance& covariance, const PoseSamplingOptions& options,
                                   std::size_t skipped) {
    IntegrationStats stats = integrator.integrate(pose_sample_rays(rays, T, covariance, options));
    stats.points_skipped += skipped;
    return stats;
}

}  // namespace

IntegrationStats integrate_scan(Integrator& integrator, const PointSpan& points_sensor, const Pose& T,
                                const LidarModel& model, const PoseCovariance& covariance, const PoseSamplingOptions& options) {
    T.validate("T_world_sensor");
    covariance.validate();
    options.validate();
    if (covariance.is_zero()) return integrate_scan(integrator, points_sensor, T, model);
    std::size_t skipped = 0;
    const auto rays = scan_rays(model, points_sensor, T, integrator.map().voxel_size_m(), &skipped);
    return integrate_sampled(integrator, rays, T, covariance, options, skipped);
}

namespace {

template <class Model>
IntegrationStats integrate_depth_sampled(Integrator& integrator, const DepthImageView& depth, const PinholeIntrinsics& K,
                                         const Pose& T, const Model& model, const PoseCovariance& covariance,
                                         const DepthImageOptions& image_options, const PoseSamplingOptions& options) {
    covariance.validate();
    options.validate();
    std::size_t skipped = 0;
    const auto rays = depth_image_rays(depth, K, T, model, integrator.map().voxel_size_m(), image_options, &skipped);
    return integrate_sampled(integrator, rays, T, covariance, options, skipped);
}

}  // namespace

IntegrationStats integrate_depth_image(Integrator& integrator, const DepthImageView& depth, const PinholeIntrinsics& K,
                                       const Pose& T, const StereoModel& model, const PoseCovariance& covariance,
                                       const DepthImageOptions& image_options, const PoseSamplingOptions& options) {
    return integrate_depth_sampled(integrator, depth, K, T, model, covariance, image_options, options);
}

IntegrationStats integrate_depth_image(Integrator& integrator, const DepthImageView& depth, const PinholeIntrinsics& K,
                                       const Pose& T, const LidarModel& model, const PoseCovariance& covariance,
                                       const DepthImageOptions& image_options, const PoseSamplingOptions& options) {
    return integrate_depth_sampled(integrator, depth, K, T, model, covariance, image_options, options);
}

}  // namespace sensors
}  // namespace crmap
