// Scans whose pose is only known up to a covariance (after "Collaborative Mapping with Pose
// Uncertainties using different Radio Frequencies and Communication Modules").
//
// Each ray's pose error is treated as an independent draw: the ray is integrated as M pose samples
// whose likelihoods are marginalised per voxel into one linear factor (crm_math.h, crm_ray_slopes),
// so the kernels and the factor format are those of plain integration. Rotations are sampled (about
// the sensor's origin); the translation's covariance is convolved into the range noise along each
// ray, σ_eff² += dᵀ Σ_t d, which drops its lateral part and its correlation with the rotation (both
// documented approximations). The joint marginal over a whole scan is a polynomial in m and is left as
// an extension.
#pragma once

#include <array>
#include <cstddef>
#include <cstdint>
#include <vector>

#include "crmap/geometry.h"
#include "crmap/integrator.h"
#include "crmap/sensors/camera.h"
#include "crmap/sensors/lidar.h"

namespace crmap {
namespace sensors {

/// The covariance of a pose estimate, 6×6 over (x, y, z) in metres in the world frame and a
/// rotation vector (rx, ry, rz) in radians in the sensor frame (sample j is T · Exp(r_j)), or
/// planar over (x, y, θ) with θ about the world's z axis through the sensor (stored in the same 6×6
/// with θ in the rz slot and `planar` set).
struct PoseCovariance {
    std::array<double, 36> cov{};  ///< row-major 6×6
    bool planar = false;

    /// From a row-major 6×6 matrix. Throws ConfigError unless finite, symmetric and positive
    /// semi-definite.
    static PoseCovariance full(const double* cov6x6);
    /// From a row-major 3×3 matrix over (x, y, θ). Throws as full() does.
    static PoseCovariance planar_xy_theta(const double* cov3x3);

    /// Throws ConfigError unless finite, symmetric (to 1e-9 of the largest |entry|) and positive
    /// semi-definite (smallest eigenvalue, by Eigen's SelfAdjointEigenSolver, ≥ −1e-9 of the largest
    /// |entry|: rounding in a printed or computed covariance passes). crmap/sensors/eigen.h builds one
    /// from an Eigen matrix.
    void validate() const;
    /// The largest rotational variance (rad²): σ_θ² of the sample-count formula.
    double max_rotation_variance() const;
    bool is_zero() const;
};

struct PoseSamplingOptions {
    double max_mean_error_rad = 0.01;  ///< ε: the error of the sampled mean the samples may leave, > 0
    /// Cap on M, in [1, 4096]. Cost grows linearly with M; 8 keeps the HKU keyframes real-time at
    /// 0.2 m on two cores (README, `crmap experiment pose`).
    int max_samples = 8;
    std::uint64_t seed = 1;            ///< 6-D covariances are sampled randomly; planar ones by quantiles
    /// Throws ConfigError naming the first invalid field.
    void validate() const;
};

/// M = ⌈4 σ_θ² / ε²⌉ (the sampled mean's standard error σ_θ/√M at most ε/2), at least 1 and at most
/// options.max_samples.
int pose_sample_count(double rotation_variance_rad2, const PoseSamplingOptions& options);

/// A pose hypothesis and its weight.
struct WeightedPose {
    Pose T;
    double weight = 1.0;
};

/// The M = pose_sample_count(covariance.max_rotation_variance()) rotation samples about
/// T_world_sensor, each of weight 1/M: planar ones at the normal quantiles (j + ½)/M of θ
/// (deterministic and symmetric about the mean); full ones drawn from N(0, Σ_r) in antithetic pairs
/// (±r, so the sampled mean rotation is the estimate), seeded by options.seed: r = F n with n standard
/// normal and F Fᵀ = Σ_r, the Cholesky factor of the rotation block (Eigen's LLT) or, for a
/// semi-definite block that has none (an axis held fixed), V √Λ from its eigendecomposition.
/// Translations stay at the estimate. Throws ConfigError on a bad pose, covariance or options.
std::vector<WeightedPose> sample_rotations(const Pose& T_world_sensor, const PoseCovariance& covariance,
                                           const PoseSamplingOptions& options = PoseSamplingOptions{});

/// Expands rays formed at the pose estimate T_world_sensor (all with origin T_world_sensor.t, as the
/// frontends form them) into one group of M pose-sample rays each (RayInput::group, weights 1/M;
/// M = 1 leaves them ungrouped), with the translation's variance along each ray convolved into its
/// range (or disparity) noise. A zero covariance returns the rays unchanged. Throws ConfigError on a
/// bad pose, covariance or options, or a ray that does not start at T_world_sensor.t.
std::vector<RayInput> pose_sample_rays(const std::vector<RayInput>& rays_at_estimate, const Pose& T_world_sensor,
                                       const PoseCovariance& covariance,
                                       const PoseSamplingOptions& options = PoseSamplingOptions{});

/// Integrates a sensor-frame cloud taken at an uncertain pose: every point becomes a group of pose
/// samples (IntegratorOptions::pose_samples chooses the exact marginal or the tempered
/// approximation). A zero covariance gives exactly integrate_scan. Throws ConfigError on a bad
/// pose, covariance or options, changing nothing.
IntegrationStats integrate_scan(Integrator& integrator, const PointSpan& points_sensor, const Pose& T_world_sensor,
                                const LidarModel& model, const PoseCovariance& covariance,
                                const PoseSamplingOptions& options = PoseSamplingOptions{});

/// The same for a depth image through the stereo model (integrate_depth_image).
IntegrationStats integrate_depth_image(Integrator& integrator, const DepthImageView& depth, const PinholeIntrinsics& K,
                                       const Pose& T_world_camera, const StereoModel& model,
                                       const PoseCovariance& covariance, const DepthImageOptions& image_options,
                                       const PoseSamplingOptions& options = PoseSamplingOptions{});

/// The same for a depth image through the range model.
IntegrationStats integrate_depth_image(Integrator& integrator, const DepthImageView& depth, const PinholeIntrinsics& K,
                                       const Pose& T_world_camera, const LidarModel& model,
                                       const PoseCovariance& covariance, const DepthImageOptions& image_options,
                                       const PoseSamplingOptions& options = PoseSamplingOptions{});

}  // namespace sensors
}  // namespace crmap
