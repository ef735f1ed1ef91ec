#include "crmap/sensors/camera.h"

#include <cmath>
#include <fstream>
#include <sstream>

#include "crmap/errors.h"
#include "crmap/sensors/parse.h"
#include "text_parse.h"

namespace crmap {
namespace sensors {

namespace {

void positive(double v, const char* name) {
    if (!(std::isfinite(v) && v > 0.0)) throw ConfigError(std::string(name) + " must be finite and > 0, got " + detail::describe(v));
}

constexpr double kSqrtTwoPi = 2.5066282746310002;

// The pixel rays of an image: unit direction in the camera frame and cos θ to the optical axis.
struct PixelRay {
    Vec3 dir_camera;
    double cos_theta;
};

PixelRay pixel_ray(const PinholeIntrinsics& K, int u, int v) {
    const double x = (u - K.cx) / K.fx, y = (v - K.cy) / K.fy;
    const double n = std::sqrt(x * x + y * y + 1.0);
    return {{x / n, y / n, 1.0 / n}, 1.0 / n};
}

Vec3 rotate(const Pose& T, const Vec3& d) {
    return {T.R[0] * d.x + T.R[1] * d.y + T.R[2] * d.z, T.R[3] * d.x + T.R[4] * d.y + T.R[5] * d.z,
            T.R[6] * d.x + T.R[7] * d.y + T.R[8] * d.z};
}

void validate_image(const DepthImageView& depth, const DepthImageOptions& options) {
    if (!depth.depth_m || depth.width <= 0 || depth.height <= 0)
        throw ConfigError("depth image: needs pixels and a positive size, got " + std::to_string(depth.width) + "x" +
                          std::to_string(depth.height));
    if (depth.row_stride != 0 && depth.row_stride < std::size_t(depth.width))
        throw ConfigError("depth image: row_stride " + std::to_string(depth.row_stride) + " is below the width");
    if (options.stride < 1) throw ConfigError("stride must be >= 1, got " + std::to_string(options.stride));
}

// How a forward model's max_range_m reads: a camera's is a depth along the optical axis (StereoModel),
// a LiDAR's a range along the ray (LidarModel).
enum class MaxRange { Depth, Range };

// Forms the rays of a depth image; `make_return(ray, depth, pixel)` fills a return's model and extent.
// A pixel at or beyond the max range, or an invalid one taken as a no-return, carves to it.
template <class MakeReturn>
std::vector<RayInput> depth_rays(const DepthImageView& depth, const PinholeIntrinsics& K, const Pose& T,
                                 double max_range_m, MaxRange limit, double spurious, const DepthImageOptions& opt,
                                 std::size_t* skipped, MakeReturn&& make_return) {
    std::vector<RayInput> rays;
    const std::size_t stride = depth.row_stride ? depth.row_stride : std::size_t(depth.width);
    for (int v = 0; v < depth.height; v += opt.stride)
        for (int u = 0; u < depth.width; u += opt.stride) {
            const float z = depth.depth_m[std::size_t(v) * stride + std::size_t(u)];
            const PixelRay pr = pixel_ray(K, u, v);
            RayInput ray;
            ray.origin_world = T.t;
            ray.direction_world = rotate(T, pr.dir_camera);
            const bool valid = std::isfinite(z) && z > 0.0f;
            if (!valid && opt.invalid == InvalidPixels::Skip) {
                ++*skipped;
                continue;
            }
            // Along the ray, a camera's max range is reached at depth max_range, a LiDAR's at range max_range.
            const double limit_depth_m = limit == MaxRange::Depth ? max_range_m : max_range_m * pr.cos_theta;
            if (!valid || double(z) >= limit_depth_m) {
                ray.model.kind = CRM_RAY_NO_RETURN;
                ray.model.spurious = spurious;
                ray.extent_m = limit == MaxRange::Depth ? max_range_m / pr.cos_theta : max_range_m;
            } else {
                make_return(ray, double(z), pr);
            }
            rays.push_back(ray);
        }
    return rays;
}

}  // namespace

PinholeIntrinsics PinholeIntrinsics::from_matrix3(const double* K) {
    if (K[1] != 0.0 || K[3] != 0.0 || K[6] != 0.0 || K[7] != 0.0 || K[8] != 1.0)
        throw ConfigError("K must be [fx 0 cx; 0 fy cy; 0 0 1] (no skew)");
    PinholeIntrinsics p{K[0], K[4], K[2], K[5]};
    p.validate();
    return p;
}

void PinholeIntrinsics::validate() const {
    positive(fx, "K.fx");
    positive(fy, "K.fy");
    if (!std::isfinite(cx) || !std::isfinite(cy)) throw ConfigError("K.cx, K.cy must be finite");
}

void StereoModel::validate() const {
    positive(focal_px, "StereoModel.focal_px");
    positive(baseline_m, "StereoModel.baseline_m");
    positive(sigma_disparity_px, "StereoModel.sigma_disparity_px");
    positive(max_range_m, "StereoModel.max_range_m");
    positive(min_range_m, "StereoModel.min_range_m");
    if (!(min_range_m < max_range_m)) throw ConfigError("StereoModel.min_range_m must be below max_range_m");
    if (!(spurious_rate > 0.0 && spurious_rate < 1.0))
        throw ConfigError("StereoModel.spurious_rate must be in (0, 1), got " + detail::describe(spurious_rate));
}

double StereoModel::sigma_depth_m(double depth_m) const {
    return depth_m * depth_m * sigma_disparity_px / (focal_px * baseline_m);
}

crm_ray StereoModel::return_model(double depth_m, double cos_theta, double s) const {
    const double fb = focal_px * baseline_m;
    const double spread = fb / (depth_m * depth_m);  // |d disparity / d depth|
    const double var = sigma_disparity_px * sigma_disparity_px + spread * spread * s * s / 12.0;
    const double sigma = std::sqrt(var);
    crm_ray r{};
    r.kind = CRM_RAY_DISPARITY;
    r.z = fb / depth_m;
    r.focal_baseline = fb / cos_theta;
    r.inv_two_var = 1.0 / (2.0 * var);
    r.gauss_scale = (1.0 - spurious_rate) / (sigma * kSqrtTwoPi);
    r.spurious = spurious_rate / (fb / min_range_m);
    return r;
}

double StereoModel::return_extent_m(double range_m, double depth_m, double cos_theta, double s) const {
    const double fb = focal_px * baseline_m;
    const double spread = fb / (depth_m * depth_m);
    const double sigma_d = std::sqrt(sigma_disparity_px * sigma_disparity_px + spread * spread * s * s / 12.0);
    const double sigma_range = sigma_d / spread / cos_theta;
    return std::fmin(max_range_m / cos_theta, range_m + 4.0 * sigma_range + s * std::sqrt(3.0));
}

namespace {

// Validates the image, intrinsics and pose and forms the rays (make_return fills a return),
// counting skipped pixels.
template <class MakeReturn>
std::vector<RayInput> pixel_rays(const DepthImageView& depth, const PinholeIntrinsics& K, const Pose& T_given,
                                 const DepthImageOptions& opt, double max_range_m, MaxRange limit, double spurious,
                                 std::size_t* skipped, MakeReturn&& make_return) {
    validate_image(depth, opt);
    K.validate();
    const Pose T = T_given.orthonormalized("T_world_camera");  // within the pose tolerance: its nearest rotation
    std::size_t n_skipped = 0;
    auto rays = depth_rays(depth, K, T, max_range_m, limit, spurious, opt, &n_skipped, make_return);
    if (skipped) *skipped = n_skipped;
    return rays;
}

IntegrationStats integrate_rays(Integrator& integ, const std::vector<RayInput>& rays, std::size_t skipped) {
    IntegrationStats stats = integ.integrate(rays);
    stats.points_skipped += skipped;
    return stats;
}

}  // namespace

std::vector<RayInput> depth_image_rays(const DepthImageView& depth, const PinholeIntrinsics& K, const Pose& T,
                                       const StereoModel& model, double s, const DepthImageOptions& opt,
                                       std::size_t* skipped) {
    model.validate();
    const double spurious = model.spurious_rate * model.min_range_m / (model.focal_px * model.baseline_m);
    return pixel_rays(depth, K, T, opt, model.max_range_m, MaxRange::Depth, spurious, skipped, [&](RayInput& ray, double z, const PixelRay& pr) {
        ray.model = model.return_model(z, pr.cos_theta, s);
        ray.extent_m = model.return_extent_m(z / pr.cos_theta, z, pr.cos_theta, s);
    });
}

std::vector<RayInput> depth_image_rays(const DepthImageView& depth, const PinholeIntrinsics& K, const Pose& T,
                                       const LidarModel& model, double s, const DepthImageOptions& opt,
                                       std::size_t* skipped) {
    model.validate();
    return pixel_rays(depth, K, T, opt, model.max_range_m, MaxRange::Range, model.spurious_rate / model.max_range_m, skipped,
                      [&](RayInput& ray, double z, const PixelRay& pr) {
                          const double range = z / pr.cos_theta;
                          ray.model = model.return_model(range, s);
                          ray.extent_m = model.return_extent_m(range, s);
                      });
}

IntegrationStats integrate_depth_image(Integrator& integ, const DepthImageView& depth, const PinholeIntrinsics& K,
                                       const Pose& T, const StereoModel& model, const DepthImageOptions& opt) {
    std::size_t skipped = 0;
    const auto rays = depth_image_rays(depth, K, T, model, integ.map().voxel_size_m(), opt, &skipped);
    return integrate_rays(integ, rays, skipped);
}

IntegrationStats integrate_depth_image(Integrator& integ, const DepthImageView& depth, const PinholeIntrinsics& K,
                                       const Pose& T, const LidarModel& model, const DepthImageOptions& opt) {
    std::size_t skipped = 0;
    const auto rays = depth_image_rays(depth, K, T, model, integ.map().voxel_size_m(), opt, &skipped);
    return integrate_rays(integ, rays, skipped);
}

StereoCalibration parse_middlebury_calib(const std::string& text, const std::string& name) {
    std::istringstream in(text);
    StereoCalibration c;
    bool have_cam = false, have_doffs = false, have_baseline = false;
    std::string line;
    std::size_t line_no = 0;
    while (std::getline(in, line)) {
        ++line_no;
        const std::string where = name + ":" + std::to_string(line_no);
        const auto eq = line.find('=');
        if (eq == std::string::npos) {
            if (!detail::split_ws(line).empty()) throw FormatError(where + ": expected key=value");
            continue;
        }
        const auto key_tok = detail::split_ws(line.substr(0, eq));
        if (key_tok.size() != 1) throw FormatError(where + ": expected one key before '='");
        const std::string key = key_tok[0], value = line.substr(eq + 1);
        auto number = [&](const std::string& text) {
            const auto tok = detail::split_ws(text);
            double v;
            if (tok.size() != 1 || !detail::parse_double(tok[0], &v) || !std::isfinite(v))
                throw FormatError(where + ": " + key + " needs one number");
            return v;
        };
        if (key == "cam0") {
            std::string m = value;
            for (char& ch : m)
                if (ch == '[' || ch == ']' || ch == ';') ch = ' ';
            const auto tok = detail::split_ws(m);
            double k[9];
            if (tok.size() != 9) throw FormatError(where + ": cam0 needs 9 numbers [f 0 cx; 0 f cy; 0 0 1]");
            for (int i = 0; i < 9; ++i)
                if (!detail::parse_double(tok[std::size_t(i)], &k[i])) throw FormatError(where + ": cam0 entry '" + detail::quoted_text(tok[std::size_t(i)]) + "' is not a number");
            try {
                const auto K = PinholeIntrinsics::from_matrix3(k);
                c.focal_px = K.fx;
                c.cx = K.cx;
                c.cy = K.cy;
            } catch (const ConfigError& e) {
                throw FormatError(where + ": cam0: " + e.what());
            }
            have_cam = true;
        } else if (key == "doffs") {
            c.doffs_px = number(value);
            have_doffs = true;
        } else if (key == "baseline") {
            c.baseline_m = number(value) / 1000.0;
            have_baseline = true;
        } else if (key == "width" || key == "height" || key == "ndisp") {
            // Integers in a sane image range; a double that does not fit an int is malformed input
            // (found by fuzz_calib: the cast was undefined behaviour).
            const double v = number(value);
            if (!(v >= 0.0 && v <= 65536.0 && v == std::floor(v)))
                throw FormatError(where + ": " + key + " must be an integer in [0, 65536], got " + detail::describe(v));
            (key == "width" ? c.width : key == "height" ? c.height : c.ndisp) = int(v);
        }
    }
    if (!have_cam || !have_doffs || !have_baseline)
        throw FormatError(name + ": needs cam0, doffs and baseline");
    if (!(c.baseline_m > 0.0)) throw FormatError(name + ": baseline must be > 0");
    return c;
}

StereoCalibration StereoCalibration::read_middlebury(const std::string& path) {
    return parse_middlebury_calib(detail::read_whole_file(path), path);
}

IntegrationStats integrate_disparity_image(Integrator& integ, const FloatImage& disparity, const StereoCalibration& calib,
                                           const Pose& T, const StereoModel& model, const DepthImageOptions& opt) {
    disparity.validate("disparity image");
    // A calibration that states its image size (Middlebury's width and height) holds for that size only:
    // another image's pixels would be cast through the wrong principal point.
    if (calib.width > 0 && calib.height > 0 && (disparity.width != calib.width || disparity.height != calib.height))
        throw ConfigError("disparity image: " + std::to_string(disparity.width) + " x " + std::to_string(disparity.height) +
                          " pixels, but the calibration is for " + std::to_string(calib.width) + " x " + std::to_string(calib.height));
    StereoModel m = model;
    m.focal_px = calib.focal_px;
    m.baseline_m = calib.baseline_m;
    m.validate();
    const double fb = m.focal_px * m.baseline_m;
    std::vector<float> depth(disparity.pixels.size());
    for (std::size_t k = 0; k < depth.size(); ++k) {
        const double d = double(disparity.pixels[k]) + calib.doffs_px;
        depth[k] = (std::isfinite(d) && d > 0.0) ? float(fb / d) : 0.0f;
    }
    DepthImageView view{depth.data(), disparity.width, disparity.height, 0};
    return integrate_depth_image(integ, view, calib.intrinsics(), T, m, opt);
}

}  // namespace sensors
}  // namespace crmap
