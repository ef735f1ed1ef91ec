#include "crmap/sensors/pose_uncertainty.h"

// GCC 12.0–12.2 reports a false -Wmaybe-uninitialized inside its own AVX-512 intrinsics
// (avx512fintrin.h: _mm512_extractf64x4_pd on an _mm256_undefined_pd operand) when Eigen's 6×6
// eigensolver is compiled with -march=native on an AVX-512 machine. The diagnostic is located in the
// intrinsics headers, which Eigen includes first here, so it is silenced for their text only.
#if defined(__GNUC__) && !defined(__clang__)
#pragma GCC diagnostic push
#pragma GCC diagnostic ignored "-Wmaybe-uninitialized"
#endif
#include <Eigen/Cholesky>
#include <Eigen/Core>
#include <Eigen/Eigenvalues>
#include <Eigen/Geometry>
#if defined(__GNUC__) && !defined(__clang__)
#pragma GCC diagnostic pop
#endif
#include <algorithm>
#include <cmath>
#include <random>
#include <string>

#include "crmap/errors.h"
#include "text_parse.h"

namespace crmap {
namespace sensors {

namespace {

using Mat3 = Eigen::Matrix3d;
using RowMajor3 = Eigen::Matrix<double, 3, 3, Eigen::RowMajor>;

// The rotation of a pose, and a rotation stored into one (Pose::R is row-major).
Mat3 rotation_of(const Pose& T) { return Eigen::Map<const RowMajor3>(T.R.data()); }
void set_rotation(Pose& T, const Mat3& R) { Eigen::Map<RowMajor3>(T.R.data()) = R; }

// Exp of a rotation vector: the rotation by |r| about r / |r| (Rodrigues, through Eigen's AngleAxis;
// r = 0 gives the identity).
Mat3 exp_so3(const Eigen::Vector3d& r) {
    const double theta = r.norm();
    if (!(theta > 0.0)) return Mat3::Identity();
    return Eigen::AngleAxisd(theta, r / theta).toRotationMatrix();
}

// The largest |entry| of the covariance: the scale its tolerances are relative to.
double scale_of(const PoseCovariance& c) {
    double scale = 0.0;
    for (double v : c.cov) scale = std::max(scale, std::fabs(v));
    return scale;
}

// The rotation block Σ_r of a covariance (rows and columns 3–5).
Mat3 to_rotation_block(const PoseCovariance& c) {
    return Eigen::Map<const Eigen::Matrix<double, 6, 6, Eigen::RowMajor>>(c.cov.data()).block<3, 3>(3, 3);
}

// A factor F with F Fᵀ = Σ for a symmetric positive semi-definite 3×3 Σ: the Cholesky factor when Σ
// is positive definite, else V diag(√max(λ, 0)) from Σ's eigendecomposition (a semi-definite Σ, e.g.
// one rotation axis held fixed, has no Cholesky factor; its negative eigenvalues are rounding, within
// PoseCovariance::validate's tolerance).
Mat3 covariance_factor(const Mat3& sigma) {
    const Eigen::LLT<Mat3> llt(sigma);
    if (llt.info() == Eigen::Success) return llt.matrixL();
    const Eigen::SelfAdjointEigenSolver<Mat3> eig(sigma);
    return eig.eigenvectors() * eig.eigenvalues().cwiseMax(0.0).cwiseSqrt().asDiagonal();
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
    for (double v : cov)
        if (!std::isfinite(v)) throw ConfigError("pose covariance: entries must be finite, got " + detail::describe(v));
    const double scale = scale_of(*this);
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
    // Positive semi-definite: the smallest eigenvalue (of the lower triangle's symmetric matrix) is
    // ≥ 0 but for rounding, allowed the symmetry tolerance 1e-9 · max |entry| (the solver's own error
    // is ~1e-15 of it).
    const Eigen::Matrix<double, 6, 6> A = Eigen::Map<const Eigen::Matrix<double, 6, 6, Eigen::RowMajor>>(cov.data());
    const Eigen::SelfAdjointEigenSolver<Eigen::Matrix<double, 6, 6>> eig(A, Eigen::EigenvaluesOnly);
    const double lambda_min = eig.eigenvalues().minCoeff();
    if (eig.info() != Eigen::Success || lambda_min < -1e-9 * scale)
        throw ConfigError("pose covariance: not positive semi-definite (smallest eigenvalue " + detail::describe(lambda_min) +
                          ")");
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

std::vector<WeightedPose> sample_rotations(const Pose& T_given, const PoseCovariance& covariance, const PoseSamplingOptions& options) {
    const Pose T = T_given.orthonormalized("T_world_sensor");  // within the pose tolerance: its nearest rotation
    covariance.validate();
    const int M = pose_sample_count(covariance.max_rotation_variance(), options);
    std::vector<WeightedPose> samples(std::size_t(M), WeightedPose{T, 1.0 / M});
    if (M == 1) return samples;
    const Mat3 R = rotation_of(T);
    if (covariance.planar) {
        const double sigma = std::sqrt(covariance.cov[35]);
        for (int j = 0; j < M; ++j) {
            const Mat3 dR = exp_so3({0.0, 0.0, sigma * normal_quantile((j + 0.5) / M)});
            set_rotation(samples[std::size_t(j)].T, dR * R);  // about the world's z axis
        }
        return samples;
    }
    // r = F n with F Fᵀ = Σ_r, the rotation block (rows/columns 3–5), and n standard normal.
    const Mat3 F = covariance_factor(to_rotation_block(covariance));
    Normal normal(options.seed);
    for (int j = 0; j + 1 < M; j += 2) {
        Eigen::Vector3d n;
        for (int i = 0; i < 3; ++i) n[i] = normal();
        const Eigen::Vector3d r = F * n;
        set_rotation(samples[std::size_t(j)].T, R * exp_so3(r));  // in the sensor frame
        set_rotation(samples[std::size_t(j + 1)].T, R * exp_so3(-r));
    }
    return samples;  // an odd M keeps the estimate itself as its last sample
}

std::vector<RayInput> pose_sample_rays(const std::vector<RayInput>& rays, const Pose& T, const PoseCovariance& covariance,
                                       const PoseSamplingOptions& options) {
    const auto samples = sample_rotations(T, covariance, options);
    if (covariance.is_zero()) return rays;
    // Each sample's rotation in the world frame about the sensor: d_j = R_j Rᵀ d.
    const Mat3 R = rotation_of(T);
    std::vector<Mat3> dR;
    for (const WeightedPose& s : samples) dR.push_back(rotation_of(s.T) * R.transpose());
    const Mat3 cov_t = Eigen::Map<const Eigen::Matrix<double, 6, 6, Eigen::RowMajor>>(covariance.cov.data()).block<3, 3>(0, 0);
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
            // Renormalised: a pose used as it is is a rotation only to Pose::kMaxUnnormalizedDeviation.
            const Eigen::Vector3d d =
                (dR[j] * Eigen::Vector3d(ray.direction_world.x, ray.direction_world.y, ray.direction_world.z)).normalized();
            s.direction_world = {d.x(), d.y(), d.z()};
            convolve_along_ray(s, d.dot(cov_t * d));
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

IntegrationStats integrate_scan(Integrator& integrator, const PointSpan& points_sensor, const Pose& T_given,
                                const LidarModel& model, const PoseCovariance& covariance, const PoseSamplingOptions& options) {
    const Pose T = T_given.orthonormalized("T_world_sensor");  // within the pose tolerance: its nearest rotation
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
