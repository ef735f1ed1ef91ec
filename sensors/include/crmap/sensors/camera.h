// Stereo and depth cameras: the disparity-space forward model of crm.md §3 and the frontends that turn a
// depth or disparity image into one ray per pixel.
#pragma once

#include "crmap/geometry.h"
#include "crmap/integrator.h"
#include "crmap/sensors/image.h"
#include "crmap/sensors/lidar.h"

#include <cstddef>
#include <vector>

namespace crmap {
namespace sensors {

/// Pinhole intrinsics (px) of an image whose pixel (u, v) centre looks along ((u − cx)/fx, (v − cy)/fy, 1)
/// in the camera's optical frame (x right, y down, z forward).
struct PinholeIntrinsics {
    double fx = 525.0, fy = 525.0, cx = 319.5, cy = 239.5;
    /// From a row-major 3×3 K = [fx 0 cx; 0 fy cy; 0 0 1]. Throws ConfigError unless it has that form.
    static PinholeIntrinsics from_matrix3(const double* K9);
    void validate() const;
};

/// Stereo and structured-light / active-stereo cameras (RealSense, Kinect v1), crm.md §3: the camera
/// measures a disparity z_d = f·b / depth, and
///   p(z_d | c = l) = (1 − ε) N(z_d; f·b / depth_l, σ_d²) + ε / d_max,
/// evaluated in disparity space. Equivalently σ_depth ≈ depth² σ_d / (f b): confidence falls with
/// distance. (ours) σ_d is inflated for the voxel size by the disparity spread of a voxel's depth
/// extent at the measured depth: σ_d,eff² = σ_d² + (f b / depth²)² s²/12. d_max = f·b / min_range_m.
struct StereoModel {
    double focal_px = 525.0;          ///< f (px), > 0
    double baseline_m = 0.075;        ///< b (m), > 0
    double sigma_disparity_px = 0.5;  ///< σ_d (px), > 0
    double max_range_m = 8.0;         ///< returns at or beyond this depth are no-returns carving to it
    double spurious_rate = 0.01;      ///< ε in (0, 1)
    double min_range_m = 0.2;         ///< nearest depth the camera reports; sets d_max

    void validate() const;
    /// The kernel's forward model for a pixel whose ray makes cos θ with the optical axis and measured
    /// depth (m) along the axis, for voxel edge s.
    crm_ray return_model(double depth_m, double cos_theta, double voxel_size_m) const;
    /// The depth σ implied by σ_d at `depth_m`: depth² σ_d / (f b).
    double sigma_depth_m(double depth_m) const;
    /// How far along the ray a return at range r (depth·|ray|) is traversed: min(max range, r + 4σ_r +
    /// a voxel diagonal), with σ_r the range σ implied by σ_d,eff (crm.md §4).
    double return_extent_m(double range_m, double depth_m, double cos_theta, double voxel_size_m) const;
};

/// A float depth image (metres along the optical axis), row-major with `row_stride` floats per row.
struct DepthImageView {
    const float* depth_m = nullptr;
    int width = 0;
    int height = 0;
    std::size_t row_stride = 0;  ///< 0: width
};

/// What a pixel without a measurement (0, NaN, ±inf) means.
enum class InvalidPixels {
    Skip,      ///< not integrated (counted in points_skipped): the default, since a depth camera reports 0
               ///< for too near, too far, absorbing and occluded alike
    NoReturn,  ///< a no-return that carves free space to max_range_m
};

struct DepthImageOptions {
    int stride = 1;  ///< integrate every stride-th pixel in both directions, ≥ 1
    InvalidPixels invalid = InvalidPixels::Skip;
};

/// The rays of a depth image taken at T_world_camera (optical frame) through the stereo model, for
/// voxel edge voxel_size_m: what integrate_depth_image integrates. Invalid pixels skipped per
/// `options` are counted in *skipped. Throws ConfigError as integrate_depth_image does.
std::vector<RayInput> depth_image_rays(const DepthImageView& depth, const PinholeIntrinsics& K,
                                       const Pose& T_world_camera, const StereoModel& model, double voxel_size_m,
                                       const DepthImageOptions& options, std::size_t* skipped);
/// The same through the LiDAR (range) model.
std::vector<RayInput> depth_image_rays(const DepthImageView& depth, const PinholeIntrinsics& K,
                                       const Pose& T_world_camera, const LidarModel& model, double voxel_size_m,
                                       const DepthImageOptions& options, std::size_t* skipped);

/// One ray per pixel of a depth image taken at T_world_camera (optical frame), through the stereo
/// model. Depths at or beyond max_range_m become no-returns. Throws ConfigError on a bad image size,
/// intrinsics, pose, model or stride, changing nothing.
IntegrationStats integrate_depth_image(Integrator& integrator, const DepthImageView& depth, const PinholeIntrinsics& K,
                                       const Pose& T_world_camera, const StereoModel& model,
                                       const DepthImageOptions& options = DepthImageOptions{});

/// The same for a time-of-flight camera or any range sensor: the range along each pixel's ray is
/// depth·|ray| and the LiDAR model applies, its max_range_m a range: pixels whose range reaches it
/// (and invalid pixels taken as no-returns) carve to max_range_m along their ray, as lidar_rays does.
IntegrationStats integrate_depth_image(Integrator& integrator, const DepthImageView& depth, const PinholeIntrinsics& K,
                                       const Pose& T_world_camera, const LidarModel& model,
                                       const DepthImageOptions& options = DepthImageOptions{});

/// Rectified stereo calibration in the Middlebury 2014 conventions: Z = baseline · f / (d + doffs).
struct StereoCalibration {
    double focal_px = 0.0, cx = 0.0, cy = 0.0;
    double baseline_m = 0.0;  ///< the files store millimetres; converted
    double doffs_px = 0.0;    ///< x-difference of the principal points
    int width = 0, height = 0, ndisp = 0;
    /// Reads Middlebury's calib.txt (key=value lines, cam0=[f 0 cx; 0 f cy; 0 0 1]). Throws IoError /
    /// FormatError naming the file and line.
    static StereoCalibration read_middlebury(const std::string& path);
    PinholeIntrinsics intrinsics() const { return {focal_px, focal_px, cx, cy}; }
};

/// One ray per pixel of a disparity image (px, the left view) of a rectified pair: depth
/// Z = b f / (d + doffs), measured disparity d + doffs, through `model` with f and b taken from the
/// calibration (σ_d, ε and ranges from the model). NaN, ±inf and d + doffs ≤ 0 are invalid pixels. An
/// image of another size than a calibration that states one (width and height > 0) is a ConfigError.
IntegrationStats integrate_disparity_image(Integrator& integrator, const FloatImage& disparity_px,
                                           const StereoCalibration& calib, const Pose& T_world_camera,
                                           const StereoModel& model, const DepthImageOptions& options = DepthImageOptions{});

}  // namespace sensors
}  // namespace crmap
