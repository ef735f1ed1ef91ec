// The sensors layer: the forward models (LidarModel, StereoModel), stereo calibration and matching, the
// veiling-point filter, pose sampling, and the frontends that turn a scan or an image into rays.
//
// The frontends are the C++ free functions crmap::sensors::integrate_*(integrator, ...). Python reaches
// each through one implementation (integrate_points, integrate_scan, integrate_depth and
// integrate_disparity below) bound twice, with the same arguments and defaults:
//  - crmap.Integrator.integrate_*: on the integrator's backend, set up once, as in C++;
//  - crmap.Map.integrate_*: the same call on an integrator made for it, with the backend, rays per batch
//    and (for pose samples) combination as arguments: the short form for a one-off integration.
#include <cstring>
#include <sstream>

#include "bind.h"
#include "crmap/sensors/camera.h"
#include "crmap/sensors/filters.h"
#include "crmap/sensors/frame.h"
#include "crmap/sensors/lidar.h"
#include "crmap/sensors/pose_uncertainty.h"
#include "crmap/sensors/stereo_match.h"

namespace crmap_py {

namespace {

// ---------------------------------------------------------------------------------------------------
// Models.

// A number as Python's repr writes it (the shortest that reads back the same).
std::string py_number(double v) { return py::repr(py::float_(v)); }

void bind_lidar_model(py::module_& m) {
    const crmap::sensors::LidarModel defaults;
    py::class_<crmap::sensors::LidarModel>(m, "LidarModel",
                                           "Range-sensor forward model of crm.md §3: a Gaussian about the voxel's "
                                           "range, sigma_eff² = (sigma_m + sigma_per_m·z)² + s²/12, mixed with a "
                                           "spurious rate over [0, max_range_m].")
        .def(py::init([](Real sigma_m, Real max_range_m, Real spurious_rate, Real sigma_per_m) {
                 crmap::sensors::LidarModel l;
                 l.sigma_m = sigma_m.value;
                 l.max_range_m = max_range_m.value;
                 l.spurious_rate = spurious_rate.value;
                 l.sigma_per_m = sigma_per_m.value;
                 l.validate();
                 return l;
             }),
             py::arg("sigma_m") = defaults.sigma_m, py::arg("max_range_m") = defaults.max_range_m,
             py::arg("spurious_rate") = defaults.spurious_rate, py::arg("sigma_per_m") = defaults.sigma_per_m)
        .def_readonly("sigma_m", &crmap::sensors::LidarModel::sigma_m)
        .def_readonly("max_range_m", &crmap::sensors::LidarModel::max_range_m)
        .def_readonly("spurious_rate", &crmap::sensors::LidarModel::spurious_rate)
        .def_readonly("sigma_per_m", &crmap::sensors::LidarModel::sigma_per_m)
        .def("__repr__", [](const crmap::sensors::LidarModel& l) {
            return "LidarModel(sigma_m=" + py_number(l.sigma_m) + ", max_range_m=" + py_number(l.max_range_m) +
                   ", spurious_rate=" + py_number(l.spurious_rate) + ", sigma_per_m=" + py_number(l.sigma_per_m) + ")";
        })
        // Values, so copy, deepcopy and pickle work (multiprocessing hands models to workers).
        .def(py::pickle([](const crmap::sensors::LidarModel& l) { return py::make_tuple(l.sigma_m, l.max_range_m, l.spurious_rate, l.sigma_per_m); },
                        [](const py::tuple& t) {
                            if (t.size() != 4) throw py::value_error("LidarModel: a pickled state has 4 values, got " + std::to_string(t.size()));
                            crmap::sensors::LidarModel l;
                            l.sigma_m = t[0].cast<double>();
                            l.max_range_m = t[1].cast<double>();
                            l.spurious_rate = t[2].cast<double>();
                            l.sigma_per_m = t[3].cast<double>();
                            l.validate();
                            return l;
                        }));
}

void bind_stereo_model(py::module_& m) {
    const crmap::sensors::StereoModel defaults;
    py::class_<crmap::sensors::StereoModel>(m, "StereoModel",
                                            "Stereo / structured-light camera forward model of crm.md §3, in disparity "
                                            "space: N(z_d; f·b/depth, σ_d²) mixed with ε/d_max, d_max = f·b/min_range_m.")
        .def(py::init([](Real focal_px, Real baseline_m, Real sigma_disparity_px, Real max_range_m, Real spurious_rate,
                         Real min_range_m) {
                 crmap::sensors::StereoModel s;
                 s.focal_px = focal_px.value;
                 s.baseline_m = baseline_m.value;
                 s.sigma_disparity_px = sigma_disparity_px.value;
                 s.max_range_m = max_range_m.value;
                 s.spurious_rate = spurious_rate.value;
                 s.min_range_m = min_range_m.value;
                 s.validate();
                 return s;
             }),
             py::arg("focal_px") = defaults.focal_px, py::arg("baseline_m") = defaults.baseline_m,
             py::arg("sigma_disparity_px") = defaults.sigma_disparity_px, py::arg("max_range_m") = defaults.max_range_m,
             py::arg("spurious_rate") = defaults.spurious_rate, py::arg("min_range_m") = defaults.min_range_m)
        .def_readonly("focal_px", &crmap::sensors::StereoModel::focal_px)
        .def_readonly("baseline_m", &crmap::sensors::StereoModel::baseline_m)
        .def_readonly("sigma_disparity_px", &crmap::sensors::StereoModel::sigma_disparity_px)
        .def_readonly("max_range_m", &crmap::sensors::StereoModel::max_range_m)
        .def_readonly("spurious_rate", &crmap::sensors::StereoModel::spurious_rate)
        .def_readonly("min_range_m", &crmap::sensors::StereoModel::min_range_m)
        .def("sigma_depth_m", &crmap::sensors::StereoModel::sigma_depth_m, py::arg("depth_m"),
             "depth² σ_d / (f b): the depth σ the disparity noise implies.")
        .def("__repr__", [](const crmap::sensors::StereoModel& m) {
            return "StereoModel(focal_px=" + py_number(m.focal_px) + ", baseline_m=" + py_number(m.baseline_m) +
                   ", sigma_disparity_px=" + py_number(m.sigma_disparity_px) + ", max_range_m=" + py_number(m.max_range_m) +
                   ", spurious_rate=" + py_number(m.spurious_rate) + ", min_range_m=" + py_number(m.min_range_m) + ")";
        })
        .def(py::pickle([](const crmap::sensors::StereoModel& m) {
                            return py::make_tuple(m.focal_px, m.baseline_m, m.sigma_disparity_px, m.max_range_m, m.spurious_rate, m.min_range_m);
                        },
                        [](const py::tuple& t) {
                            if (t.size() != 6) throw py::value_error("StereoModel: a pickled state has 6 values, got " + std::to_string(t.size()));
                            crmap::sensors::StereoModel m;
                            m.focal_px = t[0].cast<double>();
                            m.baseline_m = t[1].cast<double>();
                            m.sigma_disparity_px = t[2].cast<double>();
                            m.max_range_m = t[3].cast<double>();
                            m.spurious_rate = t[4].cast<double>();
                            m.min_range_m = t[5].cast<double>();
                            m.validate();
                            return m;
                        }));
}

void bind_stereo_calibration(py::module_& m) {
    py::class_<crmap::sensors::StereoCalibration>(m, "StereoCalibration", "Rectified stereo calibration (Middlebury 2014 conventions).")
        .def_static("read_middlebury", [](const py::object& path) { return crmap::sensors::StereoCalibration::read_middlebury(fspath(path)); },
                    py::arg("path"))
        .def_readonly("focal_px", &crmap::sensors::StereoCalibration::focal_px)
        .def_readonly("cx", &crmap::sensors::StereoCalibration::cx)
        .def_readonly("cy", &crmap::sensors::StereoCalibration::cy)
        .def_readonly("baseline_m", &crmap::sensors::StereoCalibration::baseline_m)
        .def_readonly("doffs_px", &crmap::sensors::StereoCalibration::doffs_px)
        .def_readonly("width", &crmap::sensors::StereoCalibration::width)
        .def_readonly("height", &crmap::sensors::StereoCalibration::height)
        .def_readonly("ndisp", &crmap::sensors::StereoCalibration::ndisp)
        .def_property_readonly("K", [](const crmap::sensors::StereoCalibration& c) {
            py::array_t<double> k({py::ssize_t(3), py::ssize_t(3)});
            double* p = k.mutable_data();
            const double v[9] = {c.focal_px, 0, c.cx, 0, c.focal_px, c.cy, 0, 0, 1};
            std::memcpy(p, v, sizeof v);
            return k;
        });
}

// Stereo matching, the veiling filter and pose-sample counts: functions of one scan or pair.
void bind_sensor_functions(py::module_& m) {
    const crmap::sensors::PoseSamplingOptions sampling;
    m.def("pose_sample_count",
          [](Real rotation_variance_rad2, Real max_mean_error_rad, Whole<int> max_samples) {
              crmap::sensors::PoseSamplingOptions o;
              o.max_mean_error_rad = max_mean_error_rad.value;
              o.max_samples = max_samples.value;
              return crmap::sensors::pose_sample_count(rotation_variance_rad2.value, o);
          },
          py::arg("rotation_variance_rad2"), py::arg("max_mean_error_rad") = sampling.max_mean_error_rad,
          py::arg("max_samples") = sampling.max_samples,
          "M = ceil(4 σ_θ² / ε²) clamped to [1, max_samples]: the pose samples per ray for a rotation variance.");
    m.def("match_stereo_sgbm", [](const py::object& left, const py::object& right, Whole<int> ndisp) {
              return image_array(crmap::sensors::match_stereo_sgbm(fspath(left), fspath(right), ndisp.value));
          }, py::arg("left_png"), py::arg("right_png"), py::arg("ndisp"),
          "Disparity (px) of the left view by OpenCV's StereoSGBM, NaN where unmatched.");
    m.def("find_veiling_points", [](const py::handle& points) {
              const py::array pts = float_array(points, "points_sensor", -1, 3);
              const auto flags = crmap::sensors::find_veiling_points(span_of(pts));
              py::array_t<bool> out(py::ssize_t(flags.size()));
              for (std::size_t k = 0; k < flags.size(); ++k) out.mutable_data()[k] = flags[k];
              return out;
          }, py::arg("points_sensor"), "Veiling (mixed-pixel) returns of one scan in its sensor frame, as a bool mask.");
}

// ---------------------------------------------------------------------------------------------------
// Frontends.

// The pose uncertainty of a scan: no covariance, or a (3, 3) planar (x, y, θ) or (6, 6)
// (x, y, z, rx, ry, rz) covariance with the sampling options.
struct PoseUncertainty {
    std::optional<crmap::sensors::PoseCovariance> covariance;
    crmap::sensors::PoseSamplingOptions sampling;
};

PoseUncertainty pose_uncertainty(const py::object& cov, double max_mean_error_rad, int max_samples, std::uint64_t seed) {
    PoseUncertainty u;
    u.sampling.max_mean_error_rad = max_mean_error_rad;
    u.sampling.max_samples = max_samples;
    u.sampling.seed = seed;
    u.sampling.validate();
    if (cov.is_none()) return u;
    py::array a = py::array::ensure(cov);
    if (!a || a.ndim() != 2 || a.shape(0) != a.shape(1) || (a.shape(0) != 3 && a.shape(0) != 6))
        throw py::value_error("pose_covariance: expected shape (3, 3) (planar x, y, θ) or (6, 6) (x, y, z, rx, ry, rz), got " +
                              (a ? shape_of(a) : std::string("a non-array")));
    const auto c = as_doubles(float_array(cov, "pose_covariance", a.shape(0), a.shape(0)));
    u.covariance = a.shape(0) == 3 ? crmap::sensors::PoseCovariance::planar_xy_theta(c.data())
                                   : crmap::sensors::PoseCovariance::full(c.data());
    return u;
}

crmap::sensors::DepthImageOptions depth_options(int stride, const std::string& invalid) {
    crmap::sensors::DepthImageOptions o;
    o.stride = stride;
    o.invalid = invalid_pixels_from_name(invalid);
    return o;
}

// Writers. The integrate_* helpers below convert and check their arguments with the GIL held, then
// hand the work to `run`, which releases the GIL, takes the map exclusively and calls work(integrator):
// FreshIntegrator makes an integrator for the one call (the Map methods), UseBound uses a
// crmap.Integrator's.
struct FreshIntegrator {
    SharedMap& map;
    crmap::IntegratorOptions options;
    template <class W>
    crmap::IntegrationStats operator()(W&& work) const {
        py::gil_scoped_release nogil;
        std::unique_lock<std::shared_mutex> hold(map.lock);
        crmap::Integrator integ(map.map, options);
        return work(integ);
    }
};

struct UseBound {
    BoundIntegrator& b;
    template <class W>
    crmap::IntegrationStats operator()(W&& work) const {
        py::gil_scoped_release nogil;
        std::unique_lock<std::shared_mutex> hold(b.owner->lock);
        return work(*b.integ);
    }
};

template <class Run>
crmap::IntegrationStats integrate_points(const Run& run, const py::handle& points, const py::handle& origin,
                                         const crmap::sensors::LidarModel& sensor) {
    const py::array pts = float_array(points, "points_world", -1, 3);
    const crmap::Vec3 o = vec3_arg(origin, "origin_world");
    return run([&](crmap::Integrator& integ) { return crmap::sensors::integrate_points(integ, span_of(pts), o, sensor); });
}

template <class Run>
crmap::IntegrationStats integrate_frame(const Run& run, const crmap::sensors::SensorFrame& frame, bool remove_veiling) {
    crmap::sensors::FrameFilters filters;
    filters.remove_veiling = remove_veiling;
    return run([&](crmap::Integrator& integ) { return crmap::sensors::integrate_frame(integ, frame, filters); });
}

template <class Run>
crmap::IntegrationStats integrate_scan(const Run& run, const py::handle& points, const py::handle& T,
                                       const crmap::sensors::LidarModel& sensor, const PoseUncertainty& u) {
    const py::array pts = float_array(points, "points_sensor", -1, 3);
    const crmap::Pose pose = pose_arg(T, "T_world_sensor");
    return run([&](crmap::Integrator& integ) {
        if (u.covariance) return crmap::sensors::integrate_scan(integ, span_of(pts), pose, sensor, *u.covariance, u.sampling);
        return crmap::sensors::integrate_scan(integ, span_of(pts), pose, sensor);
    });
}

template <class Run>
crmap::IntegrationStats integrate_depth(const Run& run, const py::handle& depth, const py::handle& K,
                                        const py::handle& T, const py::object& sensor, int stride, const std::string& invalid,
                                        const PoseUncertainty& u) {
    const auto img = image_arg(depth, "depth_m");
    const auto k = as_doubles(float_array(K, "K", 3, 3));
    const auto intr = crmap::sensors::PinholeIntrinsics::from_matrix3(k.data());
    const crmap::Pose pose = pose_arg(T, "T_world_camera");
    const auto opt = depth_options(stride, invalid);
    const crmap::sensors::DepthImageView view{img.data(), int(img.shape(1)), int(img.shape(0)), 0};
    auto with = [&](const auto& m) {
        return run([&](crmap::Integrator& integ) {
            if (u.covariance) return crmap::sensors::integrate_depth_image(integ, view, intr, pose, m, *u.covariance, opt, u.sampling);
            return crmap::sensors::integrate_depth_image(integ, view, intr, pose, m, opt);
        });
    };
    if (py::isinstance<crmap::sensors::StereoModel>(sensor)) return with(sensor.cast<crmap::sensors::StereoModel>());
    if (py::isinstance<crmap::sensors::LidarModel>(sensor)) return with(sensor.cast<crmap::sensors::LidarModel>());
    throw py::type_error("sensor: expected a crmap.StereoModel or crmap.LidarModel");
}

template <class Run>
crmap::IntegrationStats integrate_disparity(const Run& run, const py::handle& disparity,
                                            const crmap::sensors::StereoCalibration& calib, const py::handle& T,
                                            const crmap::sensors::StereoModel& sensor, int stride, const std::string& invalid) {
    const auto img = float_image(disparity, "disparity_px");
    const crmap::Pose pose = pose_arg(T, "T_world_camera");
    const auto opt = depth_options(stride, invalid);
    return run([&](crmap::Integrator& integ) { return crmap::sensors::integrate_disparity_image(integ, img, calib, pose, sensor, opt); });
}

// The keyword arguments both surfaces take, each with its struct's default: written once, passed to
// every def that takes them.
struct FrontendArgs {
    // IntegratorOptions (the Map methods; an Integrator has its own).
    py::arg_v backend, max_rays_per_batch, pose_samples;
    // PoseSamplingOptions, with no covariance by default (the pose is exact).
    py::arg_v pose_covariance, max_mean_error_rad, max_samples, seed;
    // DepthImageOptions.
    py::arg_v stride, invalid;

    FrontendArgs()
        : backend(py::arg("backend") = crmap::to_string(crmap::IntegratorOptions{}.backend)),
          max_rays_per_batch(py::arg("max_rays_per_batch") = crmap::IntegratorOptions{}.max_rays_per_batch),
          pose_samples(py::arg("pose_samples") = sample_combination_name(crmap::IntegratorOptions{}.pose_samples)),
          pose_covariance(py::arg("pose_covariance") = py::none()),
          max_mean_error_rad(py::arg("max_mean_error_rad") = crmap::sensors::PoseSamplingOptions{}.max_mean_error_rad),
          max_samples(py::arg("max_samples") = crmap::sensors::PoseSamplingOptions{}.max_samples),
          seed(py::arg("seed") = crmap::sensors::PoseSamplingOptions{}.seed),
          stride(py::arg("stride") = crmap::sensors::DepthImageOptions{}.stride),
          invalid(py::arg("invalid") = invalid_pixels_name(crmap::sensors::DepthImageOptions{}.invalid)) {}
};

constexpr const char* kPointsDoc =
    "Integrates (N, 3) world points measured from origin_world (3,). Points at or beyond the sensor's "
    "max range carve free space to it; non-finite points are skipped and counted. backend: 'sequential', "
    "'cpu', 'opencl' or 'auto' (for repeated calls on one backend, a crmap.Integrator avoids setting it "
    "up each time).";
constexpr const char* kScanDoc =
    "Integrates (N, 3) points in the sensor frame taken at the (4, 4) pose T_world_sensor. With "
    "pose_covariance ((3, 3) planar x, y, θ or (6, 6) x, y, z, rx, ry, rz) every point is integrated as "
    "M = ceil(4 σ_θ² / max_mean_error_rad²) ≤ max_samples rotation samples, combined per voxel by "
    "pose_samples: 'marginal' (exact) or 'tempered' (each sample's factor to the power 1/M); the "
    "translation is convolved into the range noise.";
constexpr const char* kDepthDoc =
    "Integrates a (H, W) depth image (metres along the optical axis; 0 or NaN invalid) taken with "
    "intrinsics K (3, 3) at T_world_camera (4, 4, optical frame), one ray per pixel, through a "
    "crmap.StereoModel (depth and stereo cameras) or a crmap.LidarModel (time of flight). "
    "invalid: 'skip' or 'no_return'. pose_covariance and its options as for integrate_scan.";
constexpr const char* kFrameDoc =
    "Integrates one crmap.SensorFrame (a data set's frame: crmap.Dataset) through its own frontend and "
    "model; remove_veiling drops veiling returns of a points frame first (judged in the sensor's frame).";
constexpr const char* kDisparityDoc =
    "Integrates a (H, W) disparity image of a rectified pair with the Middlebury conventions: depth = "
    "b f / (d + doffs); f and b come from calib, σ_d and ranges from the sensor.";

// A data set's frame (crmap/sensors/frame.h), read-only: what crmap.Dataset gives and integrate_frame takes.
void bind_sensor_frame(py::module_& m) {
    using crmap::sensors::FrameKind;
    using crmap::sensors::SensorFrame;
    py::class_<SensorFrame>(m, "SensorFrame", "One frame of a data set: points seen from a pose, or a depth or disparity image.")
        .def_property_readonly("kind", [](const SensorFrame& f) {
            return f.kind == FrameKind::Points ? "points" : f.kind == FrameKind::DepthImage ? "depth_image" : "disparity_image";
        }, "points, depth_image or disparity_image")
        .def_readonly("source", &SensorFrame::source, "The file or folder the frame was read from")
        .def_readonly("time_s", &SensorFrame::time_s, "The data set's time stamp (frames without one are numbered)")
        .def_property_readonly("T_world_sensor", [](const SensorFrame& f) { return pose_array(f.T_world_sensor); },
                               "(4, 4) pose; its translation is every ray's origin")
        .def_property_readonly("points_world", [](const SensorFrame& f) {
            py::array_t<double> a({py::ssize_t(f.num_points()), py::ssize_t(3)});
            std::copy(f.points_world.begin(), f.points_world.end(), a.mutable_data());
            return a;
        }, "points: (N, 3) world points (m)")
        .def_property_readonly("image", [](const SensorFrame& f) { return image_array(f.image); },
                               "depth_image: (H, W) metres; disparity_image: (H, W) pixels")
        .def_readonly("lidar", &SensorFrame::lidar, "points: the range sensor's model")
        .def_readonly("stereo", &SensorFrame::stereo, "images: the camera's model")
        .def("__repr__", [](const SensorFrame& f) {
            return "SensorFrame(" + std::string(f.kind == FrameKind::Points ? "points, " + std::to_string(f.num_points()) + " points"
                                                                              : std::to_string(f.image.width) + " x " +
                                                                                    std::to_string(f.image.height) + " image") +
                   ", t=" + std::to_string(f.time_s) + ")";
        });
}

void bind_map_frontends(py::class_<SharedMap>& cls, const FrontendArgs& a) {
    cls.def("integrate_points",
            [](SharedMap& map, const py::handle& points, const py::handle& origin, const crmap::sensors::LidarModel& sensor,
               const std::string& backend, Whole<std::size_t> max_rays_per_batch) {
                return integrate_points(FreshIntegrator{map, integrator_options(backend, max_rays_per_batch.value)}, points, origin, sensor);
            },
            py::arg("points_world"), py::arg("origin_world"), py::arg("sensor"), a.backend, a.max_rays_per_batch, kPointsDoc)
        .def("integrate_scan",
             [](SharedMap& map, const py::handle& points, const py::handle& T, const crmap::sensors::LidarModel& sensor,
                const std::string& backend, Whole<std::size_t> max_rays_per_batch, const py::object& cov, const std::string& how,
                Real eps, Whole<int> max_samples, Whole<std::uint64_t> seed) {
                 const auto u = pose_uncertainty(cov, eps.value, max_samples.value, seed.value);
                 return integrate_scan(FreshIntegrator{map, integrator_options(backend, max_rays_per_batch.value, how)}, points, T,
                                       sensor, u);
             },
             py::arg("points_sensor"), py::arg("T_world_sensor"), py::arg("sensor"), a.backend, a.max_rays_per_batch,
             a.pose_covariance, a.pose_samples, a.max_mean_error_rad, a.max_samples, a.seed, kScanDoc)
        .def("integrate_depth_image",
             [](SharedMap& map, const py::handle& depth, const py::handle& K, const py::handle& T, const py::object& sensor,
                Whole<int> stride, const std::string& invalid, const std::string& backend, Whole<std::size_t> max_rays_per_batch,
                const py::object& cov, const std::string& how, Real eps, Whole<int> max_samples, Whole<std::uint64_t> seed) {
                 const auto u = pose_uncertainty(cov, eps.value, max_samples.value, seed.value);
                 return integrate_depth(FreshIntegrator{map, integrator_options(backend, max_rays_per_batch.value, how)}, depth, K, T,
                                        sensor, stride.value, invalid, u);
             },
             py::arg("depth_m"), py::arg("K"), py::arg("T_world_camera"), py::arg("sensor"), a.stride, a.invalid, a.backend,
             a.max_rays_per_batch, a.pose_covariance, a.pose_samples, a.max_mean_error_rad, a.max_samples, a.seed, kDepthDoc)
        .def("integrate_disparity_image",
             [](SharedMap& map, const py::handle& disparity, const crmap::sensors::StereoCalibration& calib, const py::handle& T,
                const crmap::sensors::StereoModel& sensor, Whole<int> stride, const std::string& invalid, const std::string& backend,
                Whole<std::size_t> max_rays_per_batch) {
                 return integrate_disparity(FreshIntegrator{map, integrator_options(backend, max_rays_per_batch.value)}, disparity,
                                            calib, T, sensor, stride.value, invalid);
             },
             py::arg("disparity_px"), py::arg("calib"), py::arg("T_world_camera"), py::arg("sensor"), a.stride, a.invalid,
             a.backend, a.max_rays_per_batch, kDisparityDoc)
        .def("integrate_frame",
             [](SharedMap& map, const crmap::sensors::SensorFrame& frame, Flag remove_veiling, const std::string& backend,
                Whole<std::size_t> max_rays_per_batch) {
                 return integrate_frame(FreshIntegrator{map, integrator_options(backend, max_rays_per_batch.value)}, frame, remove_veiling.value);
             },
             py::arg("frame"), py::arg("remove_veiling") = crmap::sensors::FrameFilters{}.remove_veiling, a.backend,
             a.max_rays_per_batch, kFrameDoc);
}

void bind_integrator_frontends(py::class_<BoundIntegrator>& cls, const FrontendArgs& a) {
    cls.def("integrate_points",
            [](BoundIntegrator& b, const py::handle& points, const py::handle& origin, const crmap::sensors::LidarModel& sensor) {
                return integrate_points(UseBound{b}, points, origin, sensor);
            },
            py::arg("points_world"), py::arg("origin_world"), py::arg("sensor"), "As Map.integrate_points, on this integrator's backend.")
        .def("integrate_scan",
             [](BoundIntegrator& b, const py::handle& points, const py::handle& T, const crmap::sensors::LidarModel& sensor,
                const py::object& cov, Real eps, Whole<int> max_samples, Whole<std::uint64_t> seed) {
                 return integrate_scan(UseBound{b}, points, T, sensor, pose_uncertainty(cov, eps.value, max_samples.value, seed.value));
             },
             py::arg("points_sensor"), py::arg("T_world_sensor"), py::arg("sensor"), a.pose_covariance, a.max_mean_error_rad,
             a.max_samples, a.seed, "As Map.integrate_scan; the samples combine per the integrator's pose_samples.")
        .def("integrate_depth_image",
             [](BoundIntegrator& b, const py::handle& depth, const py::handle& K, const py::handle& T,
                const py::object& sensor, Whole<int> stride, const std::string& invalid, const py::object& cov, Real eps,
                Whole<int> max_samples, Whole<std::uint64_t> seed) {
                 return integrate_depth(UseBound{b}, depth, K, T, sensor, stride.value, invalid, pose_uncertainty(cov, eps.value, max_samples.value, seed.value));
             },
             py::arg("depth_m"), py::arg("K"), py::arg("T_world_camera"), py::arg("sensor"), a.stride, a.invalid,
             a.pose_covariance, a.max_mean_error_rad, a.max_samples, a.seed,
             "As Map.integrate_depth_image; the samples combine per the integrator's pose_samples.")
        .def("integrate_disparity_image",
             [](BoundIntegrator& b, const py::handle& disparity, const crmap::sensors::StereoCalibration& calib,
                const py::handle& T, const crmap::sensors::StereoModel& sensor, Whole<int> stride, const std::string& invalid) {
                 return integrate_disparity(UseBound{b}, disparity, calib, T, sensor, stride.value, invalid);
             },
             py::arg("disparity_px"), py::arg("calib"), py::arg("T_world_camera"), py::arg("sensor"), a.stride, a.invalid,
             "As Map.integrate_disparity_image, on this integrator's backend.")
        .def("integrate_frame",
             [](BoundIntegrator& b, const crmap::sensors::SensorFrame& frame, Flag remove_veiling) {
                 return integrate_frame(UseBound{b}, frame, remove_veiling.value);
             },
             py::arg("frame"), py::arg("remove_veiling") = crmap::sensors::FrameFilters{}.remove_veiling,
             "As Map.integrate_frame, on this integrator's backend.");
}

}  // namespace

void bind_sensors(py::module_& m) {
    bind_lidar_model(m);
    bind_stereo_model(m);
    bind_stereo_calibration(m);
    bind_sensor_frame(m);
    bind_sensor_functions(m);
    // The frontends extend the classes bind_engine made.
    const FrontendArgs args;
    auto map_class = py::reinterpret_borrow<py::class_<SharedMap>>(m.attr("Map"));
    auto integrator_class = py::reinterpret_borrow<py::class_<BoundIntegrator>>(m.attr("Integrator"));
    bind_map_frontends(map_class, args);
    bind_integrator_frontends(integrator_class, args);
}

}  // namespace crmap_py
