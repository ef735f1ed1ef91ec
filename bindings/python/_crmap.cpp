// Python bindings of crmap (the `_crmap` extension behind the `crmap` package). NumPy arrays in and
// out; shapes and dtypes are checked here and rejected with TypeError/ValueError before the library
// sees them; library errors become crmap.ConfigError (a ValueError), crmap.IoError (an OSError),
// crmap.FormatError (a ValueError) and crmap.BackendError (a RuntimeError), all crmap.Error.
//
// Threading: map.h allows const calls (queries, save, iteration) to run concurrently with each other and
// nothing to run concurrently with a non-const call (integration). Python threads are held to that by a
// reader-writer lock per Map (SharedMap below): every binding that reads a map takes it shared, every
// integration (through the Map or a crmap.Integrator bound to it) takes it exclusively, so a second
// writer or a reader during a write waits. No thread ever blocks on a map lock while holding the GIL,
// and none takes the GIL while holding a map lock, so the two locks cannot deadlock (docs/threading.md).
#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>
#include <pybind11/stl.h>

#include <cstring>
#include <mutex>
#include <optional>
#include <shared_mutex>
#include <sstream>
#include <string>
#include <vector>

#include "crmap/errors.h"
#include "crmap/eval/metrics.h"
#include "crmap/eval/scenario.h"
#include "crmap/integrator.h"
#include "crmap/map.h"
#include "crmap/sensors/camera.h"
#include "crmap/sensors/datasets.h"
#include "crmap/sensors/filters.h"
#include "crmap/sensors/hku.h"
#include "crmap/sensors/lidar.h"
#include "crmap/sensors/octomap_io.h"
#include "crmap/sensors/pose_uncertainty.h"
#include "crmap/sensors/stereo_match.h"

namespace py = pybind11;

namespace {

PyObject* g_error = nullptr;
PyObject* g_config_error = nullptr;
PyObject* g_io_error = nullptr;
PyObject* g_format_error = nullptr;
PyObject* g_backend_error = nullptr;
PyObject* g_capacity_error = nullptr;

PyObject* new_exception(py::module_& m, const char* name, PyObject* bases, const char* doc) {
    const std::string qualified = std::string("crmap.") + name;
    PyObject* type = PyErr_NewExceptionWithDoc(qualified.c_str(), doc, bases, nullptr);
    if (!type) throw py::error_already_set();
    m.add_object(name, py::handle(type));
    return type;
}

// Raises `type` with a library message. Messages name files, and a path need not be UTF-8 (fspath
// passes the OS's bytes): undecodable bytes are shown as \xNN rather than failing the raise.
void set_error(PyObject* type, const char* what) {
    PyObject* msg = PyUnicode_DecodeUTF8(what, Py_ssize_t(std::strlen(what)), "backslashreplace");
    if (!msg) return;  // the decode's own error (memory) stays set
    PyErr_SetObject(type, msg);
    Py_DECREF(msg);
}

std::string shape_of(const py::array& a) {
    std::ostringstream s;
    s << '(';
    for (py::ssize_t d = 0; d < a.ndim(); ++d) s << (d ? ", " : "") << a.shape(d);
    s << (a.ndim() == 1 ? ",)" : ")");
    return s.str();
}

// A float32 or float64 array of shape `rows` × `cols` (rows < 0: any number), C-contiguous (copied if
// it was not). Throws TypeError for other dtypes, ValueError for other shapes.
py::array float_array(const py::handle& obj, const char* name, py::ssize_t rows, py::ssize_t cols) {
    py::array a = py::array::ensure(obj);
    if (!a) throw py::type_error(std::string(name) + ": expected a NumPy array or array-like of numbers");
    const bool f32 = a.dtype().is(py::dtype::of<float>()), f64 = a.dtype().is(py::dtype::of<double>());
    if (!f32 && !f64)
        throw py::type_error(std::string(name) + ": dtype " + std::string(py::str(a.dtype())) +
                             " is not supported; pass float32 or float64");
    const bool ok = cols < 0 ? (a.ndim() == 1 && (rows < 0 || a.shape(0) == rows))
                             : (a.ndim() == 2 && a.shape(1) == cols && (rows < 0 || a.shape(0) == rows));
    if (!ok) {
        std::ostringstream want;
        if (cols < 0)
            want << '(' << rows << ",)";
        else
            want << '(' << (rows < 0 ? std::string("N") : std::to_string(rows)) << ", " << cols << ')';
        throw py::value_error(std::string(name) + ": expected shape " + want.str() + ", got " + shape_of(a));
    }
    if (f32) return py::array_t<float, py::array::c_style>::ensure(a);
    return py::array_t<double, py::array::c_style>::ensure(a);
}

crmap::PointSpan span_of(const py::array& a) {
    const auto n = std::size_t(a.shape(0));
    if (a.dtype().is(py::dtype::of<float>())) return crmap::PointSpan(static_cast<const float*>(a.data()), n);
    return crmap::PointSpan(static_cast<const double*>(a.data()), n);
}

std::vector<double> as_doubles(const py::array& a) {
    std::vector<double> v(std::size_t(a.size()));
    if (a.dtype().is(py::dtype::of<float>())) {
        const auto* p = static_cast<const float*>(a.data());
        for (std::size_t i = 0; i < v.size(); ++i) v[i] = p[i];
    } else {
        std::memcpy(v.data(), a.data(), v.size() * sizeof(double));
    }
    return v;
}

crmap::Vec3 vec3_arg(const py::handle& obj, const char* name) {
    const auto v = as_doubles(float_array(obj, name, 3, -1));
    return {v[0], v[1], v[2]};
}

crmap::Pose pose_arg(const py::handle& obj, const char* name) {
    const auto m = as_doubles(float_array(obj, name, 4, 4));
    return crmap::Pose::from_matrix4(m.data(), name);
}

// A path argument as the bytes the OS sees: str (encoded as os.fsencode does, so names that are not
// UTF-8 survive), bytes, or os.PathLike (pathlib). Anything else is a TypeError, an embedded NUL byte
// a ValueError (as for Python's own open()).
std::string fspath(const py::handle& path) {
    const std::string p = py::bytes(py::module_::import("os").attr("fsencode")(path));
    if (p.find('\0') != std::string::npos) throw py::value_error("path: embedded null byte");
    return p;
}

// A Map as Python holds it: the map and the lock that enforces map.h's threading contract. The options
// (voxel size, levels, prior, storage) are fixed for the object's life (no binding assigns or loads into
// a bound map), so reading them needs no lock; everything that reads voxels or the voxel count does.
struct SharedMap {
    crmap::Map map;
    mutable std::shared_mutex lock;
    explicit SharedMap(crmap::Map m) : map(std::move(m)) {}
};

// Runs fn(map) with the GIL released and the map held shared (readers may overlap; writers wait).
// fn must not touch Python objects.
template <class F>
auto reading(const SharedMap& m, F&& fn) -> decltype(fn(m.map)) {
    py::gil_scoped_release nogil;
    std::shared_lock<std::shared_mutex> hold(m.lock);
    return fn(m.map);
}

// A crmap.Integrator: the C++ integrator and the SharedMap it writes to (kept alive by keep_alive).
struct BoundIntegrator {
    SharedMap* owner = nullptr;
    std::unique_ptr<crmap::Integrator> integ;
};

crmap::StateThresholds thresholds(const crmap::Map& map, const py::object& occ, const py::object& free_,
                                  const py::object& unknown, const py::object& level) {
    crmap::StateThresholds t = map.options().state;
    if (!level.is_none()) t.occupied_level = level.cast<double>();
    if (!occ.is_none()) t.occupied_probability = occ.cast<double>();
    if (!free_.is_none()) t.free_probability = free_.cast<double>();
    if (!unknown.is_none()) t.unknown_std_fraction = unknown.cast<double>();
    return t;
}

crmap::IntegratorOptions integrator_options(const std::string& backend, std::size_t max_rays_per_batch,
                                            const std::string& device, const std::string& pose_samples = "marginal",
                                            std::uint32_t frame_evidence_rays = crmap::IntegratorOptions{}.frame_evidence_rays) {
    crmap::IntegratorOptions io;
    io.frame_evidence_rays = frame_evidence_rays;
    io.backend = crmap::backend_from_string(backend);
    io.max_rays_per_batch = max_rays_per_batch;
    io.opencl_device = device;
    if (pose_samples == "marginal")
        io.pose_samples = crmap::SampleCombination::Marginal;
    else if (pose_samples == "tempered")
        io.pose_samples = crmap::SampleCombination::Tempered;
    else
        throw crmap::ConfigError("pose_samples: must be 'marginal' or 'tempered', got '" + pose_samples + "'");
    return io;
}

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
crmap::IntegrationStats integrate_scan(const Run& run, const py::handle& points, const py::handle& T,
                                       const crmap::sensors::LidarModel& sensor, const PoseUncertainty& u) {
    const py::array pts = float_array(points, "points_sensor", -1, 3);
    const crmap::Pose pose = pose_arg(T, "T_world_sensor");
    return run([&](crmap::Integrator& integ) {
        if (u.covariance) return crmap::sensors::integrate_scan(integ, span_of(pts), pose, sensor, *u.covariance, u.sampling);
        return crmap::sensors::integrate_scan(integ, span_of(pts), pose, sensor);
    });
}

// A (H, W) float image, C-contiguous float32 (converted from float64 if needed).
py::array_t<float, py::array::c_style> image_arg(const py::handle& obj, const char* name) {
    py::array a = py::array::ensure(obj);
    if (!a) throw py::type_error(std::string(name) + ": expected a NumPy array");
    if (!a.dtype().is(py::dtype::of<float>()) && !a.dtype().is(py::dtype::of<double>()))
        throw py::type_error(std::string(name) + ": dtype " + std::string(py::str(a.dtype())) + " is not supported; pass float32 or float64");
    if (a.ndim() != 2) throw py::value_error(std::string(name) + ": expected shape (H, W), got " + shape_of(a));
    return py::array_t<float, py::array::c_style | py::array::forcecast>::ensure(a);
}

crmap::sensors::DepthImageOptions depth_options(int stride, const std::string& invalid) {
    crmap::sensors::DepthImageOptions o;
    o.stride = stride;
    if (invalid == "skip")
        o.invalid = crmap::sensors::InvalidPixels::Skip;
    else if (invalid == "no_return")
        o.invalid = crmap::sensors::InvalidPixels::NoReturn;
    else
        throw crmap::ConfigError("invalid: must be 'skip' or 'no_return', got '" + invalid + "'");
    return o;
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

crmap::sensors::FloatImage float_image(const py::handle& obj, const char* name) {
    const auto a = image_arg(obj, name);
    crmap::sensors::FloatImage img;
    img.height = int(a.shape(0));
    img.width = int(a.shape(1));
    img.pixels.assign(a.data(), a.data() + a.size());
    return img;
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

py::array_t<float> cloud_array(const crmap::sensors::PointCloudXYZ& c) {
    py::array_t<float> out({py::ssize_t(c.size()), py::ssize_t(3)});
    std::memcpy(out.mutable_data(), c.xyz.data(), c.xyz.size() * sizeof(float));
    return out;
}

py::array_t<double> pose_array(const crmap::Pose& p) {
    py::array_t<double> out({py::ssize_t(4), py::ssize_t(4)});
    double* m = out.mutable_data();
    for (int r = 0; r < 3; ++r) {
        for (int c = 0; c < 3; ++c) m[4 * r + c] = p.R[std::size_t(3 * r + c)];
    }
    m[3] = p.t.x, m[7] = p.t.y, m[11] = p.t.z;
    m[12] = m[13] = m[14] = 0.0, m[15] = 1.0;
    return out;
}

py::array_t<float> image_array(const crmap::sensors::FloatImage& img) {
    py::array_t<float> out({py::ssize_t(img.height), py::ssize_t(img.width)});
    std::memcpy(out.mutable_data(), img.pixels.data(), img.pixels.size() * sizeof(float));
    return out;
}

// A per-point query: the output is allocated with the GIL, then filled under the map's shared lock.
template <class Fill>
py::array_t<float> per_point(const SharedMap& m, const py::handle& xyz, Fill&& fill) {
    const py::array pts = float_array(xyz, "xyz", -1, 3);
    py::array_t<float> out(pts.shape(0));
    float* o = out.mutable_data();
    reading(m, [&](const crmap::Map& map) { fill(map, span_of(pts), o); });
    return out;
}

std::unique_ptr<SharedMap> copy_of(const SharedMap& m) {
    return std::make_unique<SharedMap>(reading(m, [](const crmap::Map& map) { return crmap::Map(map); }));
}

}  // namespace

PYBIND11_MODULE(_crmap, m) {
    m.doc() = "crmap: confidence-rich 3D mapping on OpenVDB (C++ core bindings)";
    m.attr("__version__") = "0.1.0";
    m.attr("UNKNOWN") = int(crmap::VoxelState::Unknown);
    m.attr("FREE") = int(crmap::VoxelState::Free);
    m.attr("OCCUPIED") = int(crmap::VoxelState::Occupied);
    // The HKU keyframes' LiDAR origin in the body frame, from its reader (crmap/sensors/hku.h).
    m.attr("HKU_LIDAR_IN_BODY") = py::make_tuple(crmap::sensors::HkuSequence::kLidarInBody[0],
                                                 crmap::sensors::HkuSequence::kLidarInBody[1],
                                                 crmap::sensors::HkuSequence::kLidarInBody[2]);

    g_error = new_exception(m, "Error", PyExc_Exception, "Base of every error crmap raises.");
    const auto bases = [](PyObject* a, PyObject* b) { return py::make_tuple(py::handle(a), py::handle(b)); };
    g_config_error = new_exception(m, "ConfigError", bases(g_error, PyExc_ValueError).ptr(),
                                   "An argument or option is invalid; nothing was changed.");
    g_io_error = new_exception(m, "IoError", bases(g_error, PyExc_OSError).ptr(),
                               "A file could not be opened, read, written or renamed.");
    g_format_error = new_exception(m, "FormatError", bases(g_error, PyExc_ValueError).ptr(),
                                   "A file or packet does not follow its format.");
    g_backend_error = new_exception(m, "BackendError", bases(g_error, PyExc_RuntimeError).ptr(),
                                    "A compute backend is unavailable or failed.");
    g_capacity_error = new_exception(m, "CapacityError", bases(g_error, PyExc_RuntimeError).ptr(),
                                     "The map's voxel budget (max_voxels) would be exceeded; nothing was changed.");
    py::register_exception_translator([](std::exception_ptr p) {
        try {
            if (p) std::rethrow_exception(p);
        } catch (const crmap::ConfigError& e) {
            set_error(g_config_error, e.what());
        } catch (const crmap::IoError& e) {
            set_error(g_io_error, e.what());
        } catch (const crmap::FormatError& e) {
            set_error(g_format_error, e.what());
        } catch (const crmap::BackendError& e) {
            set_error(g_backend_error, e.what());
        } catch (const crmap::CapacityError& e) {
            set_error(g_capacity_error, e.what());
        } catch (const crmap::Error& e) {
            set_error(g_error, e.what());
        }
    });

    py::class_<crmap::sensors::LidarModel>(m, "LidarModel",
                                           "Range-sensor forward model of crm.md §3: a Gaussian about the voxel's "
                                           "range, sigma_eff² = (sigma_m + sigma_per_m·z)² + s²/12, mixed with a "
                                           "spurious rate over [0, max_range_m].")
        .def(py::init([](double sigma_m, double max_range_m, double spurious_rate, double sigma_per_m) {
                 crmap::sensors::LidarModel l;
                 l.sigma_m = sigma_m;
                 l.max_range_m = max_range_m;
                 l.spurious_rate = spurious_rate;
                 l.sigma_per_m = sigma_per_m;
                 l.validate();
                 return l;
             }),
             py::arg("sigma_m") = 0.03, py::arg("max_range_m") = 30.0, py::arg("spurious_rate") = 0.01,
             py::arg("sigma_per_m") = 0.0)
        .def_readonly("sigma_m", &crmap::sensors::LidarModel::sigma_m)
        .def_readonly("max_range_m", &crmap::sensors::LidarModel::max_range_m)
        .def_readonly("spurious_rate", &crmap::sensors::LidarModel::spurious_rate)
        .def_readonly("sigma_per_m", &crmap::sensors::LidarModel::sigma_per_m)
        .def("__repr__", [](const crmap::sensors::LidarModel& l) {
            std::ostringstream s;
            s << "LidarModel(sigma_m=" << l.sigma_m << ", max_range_m=" << l.max_range_m
              << ", spurious_rate=" << l.spurious_rate << ", sigma_per_m=" << l.sigma_per_m << ")";
            return s.str();
        });

    py::class_<crmap::IntegrationStats>(m, "IntegrationStats", "What one integration call did.")
        .def_readonly("rays", &crmap::IntegrationStats::rays)
        .def_readonly("returns", &crmap::IntegrationStats::returns)
        .def_readonly("no_returns", &crmap::IntegrationStats::no_returns)
        .def_readonly("points_skipped", &crmap::IntegrationStats::points_skipped)
        .def_readonly("voxel_updates", &crmap::IntegrationStats::voxel_updates)
        .def_readonly("updates_skipped", &crmap::IntegrationStats::updates_skipped)
        .def_readonly("voxels_created", &crmap::IntegrationStats::voxels_created)
        .def_readonly("voxels_touched", &crmap::IntegrationStats::voxels_touched)
        .def_readonly("measurements", &crmap::IntegrationStats::measurements)
        .def_readonly("seconds", &crmap::IntegrationStats::seconds)
        .def("__repr__", [](const crmap::IntegrationStats& s) {
            std::ostringstream o;
            o << "IntegrationStats(rays=" << s.rays << ", returns=" << s.returns << ", no_returns=" << s.no_returns
              << ", points_skipped=" << s.points_skipped << ", voxel_updates=" << s.voxel_updates
              << ", updates_skipped=" << s.updates_skipped << ", voxels_created=" << s.voxels_created
              << ", seconds=" << s.seconds << ")";
            return o.str();
        });

    py::class_<SharedMap>(m, "Map",
                          "A CRM map: per-voxel beliefs over the occupancy level, stored sparsely. Safe to share "
                          "between threads: queries and saves run concurrently with each other, an integration "
                          "runs alone (others wait; the GIL is released meanwhile). See docs/threading.md.")
        .def(py::init([](double voxel_size_m, int levels, double prior_mean, double prior_strength,
                         double occupied_probability, double free_probability, double unknown_std_fraction,
                         double occupied_level, std::size_t max_voxels, const std::string& storage, double compact_tolerance, double prior_free_path_m) {
                 crmap::MapOptions o;
                 o.prior_free_path_m = prior_free_path_m;
                 o.storage = crmap::storage_from_string(storage);
                 o.compact_tolerance = compact_tolerance;
                 o.voxel_size_m = voxel_size_m;
                 o.levels = levels;
                 o.prior_mean = prior_mean;
                 o.prior_strength = prior_strength;
                 o.state.occupied_probability = occupied_probability;
                 o.state.free_probability = free_probability;
                 o.state.unknown_std_fraction = unknown_std_fraction;
                 o.state.occupied_level = occupied_level;
                 o.max_voxels = max_voxels;
                 return std::make_unique<SharedMap>(crmap::Map(o));
             }),
             py::arg("voxel_size_m") = crmap::MapOptions{}.voxel_size_m, py::arg("levels") = crmap::MapOptions{}.levels,
             py::arg("prior_mean") = crmap::MapOptions{}.prior_mean,
             py::arg("prior_strength") = crmap::MapOptions{}.prior_strength,
             py::arg("occupied_probability") = crmap::StateThresholds{}.occupied_probability,
             py::arg("free_probability") = crmap::StateThresholds{}.free_probability,
             py::arg("unknown_std_fraction") = crmap::StateThresholds{}.unknown_std_fraction,
             py::arg("occupied_level") = crmap::StateThresholds{}.occupied_level, py::arg("max_voxels") = 0,
             py::arg("storage") = crmap::to_string(crmap::MapOptions{}.storage),
             py::arg("compact_tolerance") = crmap::MapOptions{}.compact_tolerance,
             py::arg("prior_free_path_m") = crmap::MapOptions{}.prior_free_path_m,
             "storage: 'float32' (4 bytes per level), 'float16' (2 bytes per level, relative to the belief's largest "
             "mass, floored at 2^-24 of it) or 'log8' (1 byte per level plus one: dithered 8-bit codes of ln(largest / "
             "mass), floored at e^-63.75 of it); every method and backend works in each. prior_mean 0: derived from "
             "prior_free_path_m (m), the prior chance 1 - exp(-voxel_size_m / prior_free_path_m) that an unknown voxel "
             "blocks a ray. compact_tolerance: the lean "
             "tier's τ (0: exact CRM, a histogram per voxel); a voxel stays a 20-byte compact record while its factors "
             "are pass-throughs or near-identities within τ and its error bound stays within τ.")
        .def_property_readonly("compact_tolerance", [](const SharedMap& m) { return m.map.options().compact_tolerance; })
        .def_property_readonly("prior_free_path_m", [](const SharedMap& m) { return m.map.options().prior_free_path_m; })
        .def_property_readonly("num_compact_voxels",
                               [](const SharedMap& m) { return reading(m, [](const crmap::Map& map) { return map.num_compact_voxels(); }); })
        .def_property_readonly("storage", [](const SharedMap& m) { return crmap::to_string(m.map.options().storage); })
        .def_property_readonly("voxel_size_m", [](const SharedMap& m) { return m.map.voxel_size_m(); })
        .def_property_readonly("levels", [](const SharedMap& m) { return m.map.levels(); })
        .def_property_readonly("num_voxels", [](const SharedMap& m) { return reading(m, [](const crmap::Map& map) { return map.num_voxels(); }); })
        .def_property_readonly("memory_bytes", [](const SharedMap& m) { return reading(m, [](const crmap::Map& map) { return map.memory_bytes(); }); })
        .def_property_readonly(
            "memory_usage",
            [](const SharedMap& m) {
                const crmap::MemoryUsage u = reading(m, [](const crmap::Map& map) { return map.memory_usage(); });
                py::dict d;
                d["index_bytes"] = u.index_bytes;
                d["belief_bytes"] = u.belief_bytes;
                d["cache_bytes"] = u.cache_bytes;
                d["compact_bytes"] = u.compact_bytes;
                d["other_bytes"] = u.other_bytes;
                return d;
            },
            "memory_bytes by part: index_bytes (the OpenVDB slot grid), belief_bytes (the belief pool's pages), "
            "cache_bytes (per-voxel mean, and variance in exact float32 storage), compact_bytes (the lean tier's records "
            "and histogram index), other_bytes.")
        .def_property_readonly("prior_mean", [](const SharedMap& m) { return m.map.prior_mean(); })
        .def_property_readonly("prior_std", [](const SharedMap& m) { return m.map.prior_std(); })
        .def_property_readonly("prior_belief", [](const SharedMap& m) { return py::array_t<float>(py::ssize_t(m.map.levels()), m.map.prior_belief().data()); })
        .def_property_readonly("level_values", [](const SharedMap& m) { return py::array_t<float>(py::ssize_t(m.map.levels()), m.map.level_values().data()); })
        .def("integrate_points",
             [](SharedMap& map, const py::handle& points, const py::handle& origin, const crmap::sensors::LidarModel& sensor,
                const std::string& backend, std::size_t max_rays_per_batch) {
                 return integrate_points(FreshIntegrator{map, integrator_options(backend, max_rays_per_batch, "")}, points, origin, sensor);
             },
             py::arg("points_world"), py::arg("origin_world"), py::arg("sensor"), py::arg("backend") = "sequential",
             py::arg("max_rays_per_batch") = 0,
             "Integrates (N, 3) world points measured from origin_world (3,). Points at or beyond the sensor's "
             "max range carve free space to it; non-finite points are skipped and counted. backend: 'sequential', "
             "'cpu', 'opencl' or 'auto' (for repeated calls on one backend, a crmap.Integrator avoids setting it "
             "up each time).")
        .def("integrate_scan",
             [](SharedMap& map, const py::handle& points, const py::handle& T, const crmap::sensors::LidarModel& sensor,
                const std::string& backend, std::size_t max_rays_per_batch, const py::object& cov, const std::string& how,
                double eps, int max_samples, std::uint64_t seed) {
                 const auto u = pose_uncertainty(cov, eps, max_samples, seed);
                 return integrate_scan(FreshIntegrator{map, integrator_options(backend, max_rays_per_batch, "", how)}, points, T,
                                       sensor, u);
             },
             py::arg("points_sensor"), py::arg("T_world_sensor"), py::arg("sensor"), py::arg("backend") = "sequential",
             py::arg("max_rays_per_batch") = 0, py::arg("pose_covariance") = py::none(), py::arg("pose_samples") = "marginal",
             py::arg("max_mean_error_rad") = 0.01, py::arg("max_samples") = 8, py::arg("seed") = 1,
             "Integrates (N, 3) points in the sensor frame taken at the (4, 4) pose T_world_sensor. With "
             "pose_covariance ((3, 3) planar x, y, θ or (6, 6) x, y, z, rx, ry, rz) every point is integrated as "
             "M = ceil(4 σ_θ² / max_mean_error_rad²) ≤ max_samples rotation samples, combined per voxel by "
             "pose_samples: 'marginal' (exact) or 'tempered' (each sample's factor to the power 1/M); the "
             "translation is convolved into the range noise.")
        .def("integrate_depth_image",
             [](SharedMap& map, const py::handle& depth, const py::handle& K, const py::handle& T, const py::object& sensor,
                int stride, const std::string& invalid, const std::string& backend, std::size_t max_rays_per_batch,
                const py::object& cov, const std::string& how, double eps, int max_samples, std::uint64_t seed) {
                 const auto u = pose_uncertainty(cov, eps, max_samples, seed);
                 return integrate_depth(FreshIntegrator{map, integrator_options(backend, max_rays_per_batch, "", how)}, depth, K, T,
                                        sensor, stride, invalid, u);
             },
             py::arg("depth_m"), py::arg("K"), py::arg("T_world_camera"), py::arg("sensor"), py::arg("stride") = 1,
             py::arg("invalid") = "skip", py::arg("backend") = "sequential", py::arg("max_rays_per_batch") = 0,
             py::arg("pose_covariance") = py::none(), py::arg("pose_samples") = "marginal",
             py::arg("max_mean_error_rad") = 0.01, py::arg("max_samples") = 8, py::arg("seed") = 1,
             "Integrates a (H, W) depth image (metres along the optical axis; 0 or NaN invalid) taken with "
             "intrinsics K (3, 3) at T_world_camera (4, 4, optical frame), one ray per pixel, through a "
             "crmap.StereoModel (depth and stereo cameras) or a crmap.LidarModel (time of flight). "
             "invalid: 'skip' or 'no_return'. pose_covariance and its options as for integrate_scan.")
        .def("integrate_disparity_image",
             [](SharedMap& map, const py::handle& disparity, const crmap::sensors::StereoCalibration& calib, const py::handle& T,
                const crmap::sensors::StereoModel& sensor, int stride, const std::string& invalid, const std::string& backend,
                std::size_t max_rays_per_batch) {
                 return integrate_disparity(FreshIntegrator{map, integrator_options(backend, max_rays_per_batch, "")}, disparity,
                                            calib, T, sensor, stride, invalid);
             },
             py::arg("disparity_px"), py::arg("calib"), py::arg("T_world_camera"), py::arg("sensor"), py::arg("stride") = 1,
             py::arg("invalid") = "skip", py::arg("backend") = "sequential", py::arg("max_rays_per_batch") = 0,
             "Integrates a (H, W) disparity image of a rectified pair with the Middlebury conventions: depth = "
             "b f / (d + doffs); f and b come from calib, σ_d and ranges from the sensor.")
        .def("mean", [](const SharedMap& map, const py::handle& xyz) {
                 return per_point(map, xyz, [](const crmap::Map& mp, const crmap::PointSpan& s, float* o) { mp.mean(s, o); });
             }, py::arg("xyz"), "Mean occupancy of the voxel containing each (N, 3) point; the prior where unseen.")
        .def("std", [](const SharedMap& map, const py::handle& xyz) {
                 return per_point(map, xyz, [](const crmap::Map& mp, const crmap::PointSpan& s, float* o) { mp.std(s, o); });
             }, py::arg("xyz"), "Standard deviation of each point's voxel belief (raw histogram std, crm.md §5).")
        .def("belief", [](const SharedMap& m, const py::handle& xyz) {
                 const py::array pts = float_array(xyz, "xyz", -1, 3);
                 py::array_t<float> out({pts.shape(0), py::ssize_t(m.map.levels())});
                 float* o = out.mutable_data();
                 reading(m, [&](const crmap::Map& map) { map.belief(span_of(pts), o); });
                 return out;
             }, py::arg("xyz"), "The (N, levels) beliefs of the points' voxels.")
        .def("state", [](const SharedMap& m, const py::handle& xyz, const py::object& occ, const py::object& free_,
                         const py::object& unknown, const py::object& level) {
                 const py::array pts = float_array(xyz, "xyz", -1, 3);
                 const crmap::StateThresholds t = thresholds(m.map, occ, free_, unknown, level);
                 py::array_t<std::uint8_t> out(pts.shape(0));
                 static_assert(sizeof(crmap::VoxelState) == 1, "VoxelState is one byte");
                 auto* o = reinterpret_cast<crmap::VoxelState*>(out.mutable_data());
                 reading(m, [&](const crmap::Map& map) { map.state(span_of(pts), o, t); });
                 return out;
             }, py::arg("xyz"), py::arg("occupied_probability") = py::none(), py::arg("free_probability") = py::none(),
             py::arg("unknown_std_fraction") = py::none(), py::arg("occupied_level") = py::none(),
             "Planner state per point (crmap.UNKNOWN, FREE, OCCUPIED) as uint8; thresholds default to the map's.")
        .def("index_of", [](const SharedMap& m, const py::handle& xyz) {
                 // Pure geometry from the (fixed) voxel size: no voxel is read, so no lock.
                 const crmap::Map& map = m.map;
                 const py::array pts = float_array(xyz, "xyz", -1, 3);
                 const auto span = span_of(pts);
                 py::array_t<std::int32_t> out({pts.shape(0), py::ssize_t(3)});
                 auto* o = out.mutable_data();
                 for (std::size_t n = 0; n < span.size(); ++n) {
                     const auto v = map.index_of(span[n]);
                     o[3 * n] = v.i;
                     o[3 * n + 1] = v.j;
                     o[3 * n + 2] = v.k;
                 }
                 return out;
             }, py::arg("xyz"), "(N, 3) int32 voxel indices of the points: floor(p / s + 1/2).")
        .def("voxels", [](const SharedMap& m, bool with_belief) {
                 // The arrays are sized by the voxel count, which only the lock makes stable, and numpy
                 // allocates only with the GIL, which is never taken while a map lock is held. So: count
                 // under the lock, allocate with the GIL, then fill under the lock if the count is still
                 // the same (otherwise a writer came between: allocate again).
                 const auto levels = std::size_t(m.map.levels());
                 py::ssize_t n = py::ssize_t(reading(m, [](const crmap::Map& map) { return map.num_voxels(); }));
                 for (;;) {
                     py::array_t<std::int32_t> index({n, py::ssize_t(3)});
                     py::array_t<float> mean(n), sd(n);
                     py::array_t<float> belief = with_belief ? py::array_t<float>({n, py::ssize_t(levels)}) : py::array_t<float>(0);
                     auto* pi = index.mutable_data();
                     auto* pm = mean.mutable_data();
                     auto* ps = sd.mutable_data();
                     float* pb = with_belief ? belief.mutable_data() : nullptr;
                     const auto now = py::ssize_t(reading(m, [&](const crmap::Map& map) {
                         const std::size_t count = map.num_voxels();
                         if (py::ssize_t(count) != n) return count;
                         std::size_t k = 0;
                         map.for_each_voxel([&](const crmap::VoxelView& v) {
                             pi[3 * k] = v.index.i;
                             pi[3 * k + 1] = v.index.j;
                             pi[3 * k + 2] = v.index.k;
                             pm[k] = v.mean;
                             ps[k] = v.std;
                             if (pb) std::memcpy(pb + k * levels, v.belief, levels * sizeof(float));
                             ++k;
                         });
                         return count;
                     }));
                     if (now != n) {
                         n = now;
                         continue;
                     }
                     py::dict d;
                     d["index"] = index;
                     d["mean"] = mean;
                     d["std"] = sd;
                     if (with_belief) d["belief"] = belief;
                     return d;
                 }
             }, py::arg("with_belief") = false,
             "Every stored voxel: dict of 'index' (n, 3) int32, 'mean' and 'std' (n,) float32, and with "
             "with_belief=True 'belief' (n, levels) float32; deterministic order.")
        .def("copy", [](const SharedMap& m) { return copy_of(m); }, "A deep copy.")
        .def("__copy__", [](const SharedMap& m) { return copy_of(m); })
        .def("__deepcopy__", [](const SharedMap& m, py::dict) { return copy_of(m); })
        .def("save", [](const SharedMap& m, const py::object& path) {
                 const std::string p = fspath(path);
                 reading(m, [&](const crmap::Map& map) { map.save(p); });
             }, py::arg("path"), "Writes the map to one .vdb file atomically (temporary file + rename). path: str, bytes "
             "or os.PathLike.")
        .def_static("load", [](const py::object& path) {
                 const std::string p = fspath(path);
                 py::gil_scoped_release release;
                 return std::make_unique<SharedMap>(crmap::Map::load(p));
             }, py::arg("path"), "Reads a map written by save(), bit for bit; raises FormatError on a bad file.")
        .def("__repr__", [](const SharedMap& m) {
            const std::size_t n = reading(m, [](const crmap::Map& map) { return map.num_voxels(); });
            std::ostringstream s;
            s << "crmap.Map(voxel_size_m=" << m.map.voxel_size_m() << ", levels=" << m.map.levels() << ", num_voxels=" << n << ")";
            return s.str();
        });

    py::class_<BoundIntegrator>(m, "Integrator",
                                "A backend bound to one map, set up once (OpenCL builds its program here) and "
                                "reused by every call. Each call holds the map exclusively, as Map.integrate_* do: "
                                "other threads' queries, saves and integrations of that map wait for it.")
        .def(py::init([](SharedMap& map, const std::string& backend, std::size_t max_rays_per_batch,
                         const std::string& device, const std::string& pose_samples, std::uint32_t frame_evidence_rays) {
                 const auto io = integrator_options(backend, max_rays_per_batch, device, pose_samples, frame_evidence_rays);
                 auto b = std::make_unique<BoundIntegrator>();
                 b->owner = &map;
                 py::gil_scoped_release nogil;  // OpenCL set-up may take a while; it reads only the levels
                 b->integ = std::make_unique<crmap::Integrator>(map.map, io);
                 return b;
             }),
             py::arg("map"), py::arg("backend") = "sequential", py::arg("max_rays_per_batch") = 0,
             py::arg("opencl_device") = "", py::arg("pose_samples") = "marginal",
             py::arg("frame_evidence_rays") = crmap::IntegratorOptions{}.frame_evidence_rays, py::keep_alive<1, 2>())
        .def_property_readonly("frame_evidence_rays", [](const BoundIntegrator& b) { return b.integ->options().frame_evidence_rays; })
        .def_property_readonly("backend", [](const BoundIntegrator& b) { return crmap::to_string(b.integ->backend()); })
        .def_property_readonly("fallback_reason", [](const BoundIntegrator& b) { return b.integ->fallback_reason(); })
        .def_property_readonly("device_name", [](const BoundIntegrator& b) {
            // The OpenCL context is used by integrations: read it while none runs.
            return reading(*b.owner, [&](const crmap::Map&) { return b.integ->device_name(); });
        })
        .def("integrate_points",
             [](BoundIntegrator& b, const py::handle& points, const py::handle& origin, const crmap::sensors::LidarModel& sensor) {
                 return integrate_points(UseBound{b}, points, origin, sensor);
             },
             py::arg("points_world"), py::arg("origin_world"), py::arg("sensor"))
        .def("integrate_scan",
             [](BoundIntegrator& b, const py::handle& points, const py::handle& T, const crmap::sensors::LidarModel& sensor,
                const py::object& cov, double eps, int max_samples, std::uint64_t seed) {
                 return integrate_scan(UseBound{b}, points, T, sensor, pose_uncertainty(cov, eps, max_samples, seed));
             },
             py::arg("points_sensor"), py::arg("T_world_sensor"), py::arg("sensor"), py::arg("pose_covariance") = py::none(),
             py::arg("max_mean_error_rad") = 0.01, py::arg("max_samples") = 8, py::arg("seed") = 1,
             "As Map.integrate_scan; the samples combine per the integrator's pose_samples.")
        .def("integrate_depth_image",
             [](BoundIntegrator& b, const py::handle& depth, const py::handle& K, const py::handle& T,
                const py::object& sensor, int stride, const std::string& invalid, const py::object& cov, double eps,
                int max_samples, std::uint64_t seed) {
                 return integrate_depth(UseBound{b}, depth, K, T, sensor, stride, invalid, pose_uncertainty(cov, eps, max_samples, seed));
             },
             py::arg("depth_m"), py::arg("K"), py::arg("T_world_camera"), py::arg("sensor"), py::arg("stride") = 1,
             py::arg("invalid") = "skip", py::arg("pose_covariance") = py::none(), py::arg("max_mean_error_rad") = 0.01,
             py::arg("max_samples") = 8, py::arg("seed") = 1)
        .def("integrate_disparity_image",
             [](BoundIntegrator& b, const py::handle& disparity, const crmap::sensors::StereoCalibration& calib,
                const py::handle& T, const crmap::sensors::StereoModel& sensor, int stride, const std::string& invalid) {
                 return integrate_disparity(UseBound{b}, disparity, calib, T, sensor, stride, invalid);
             },
             py::arg("disparity_px"), py::arg("calib"),
             py::arg("T_world_camera"), py::arg("sensor"), py::arg("stride") = 1, py::arg("invalid") = "skip");

    py::class_<crmap::sensors::StereoModel>(m, "StereoModel",
                                            "Stereo / structured-light camera forward model of crm.md §3, in disparity "
                                            "space: N(z_d; f·b/depth, σ_d²) mixed with ε/d_max, d_max = f·b/min_range_m.")
        .def(py::init([](double focal_px, double baseline_m, double sigma_disparity_px, double max_range_m,
                         double spurious_rate, double min_range_m) {
                 crmap::sensors::StereoModel s;
                 s.focal_px = focal_px;
                 s.baseline_m = baseline_m;
                 s.sigma_disparity_px = sigma_disparity_px;
                 s.max_range_m = max_range_m;
                 s.spurious_rate = spurious_rate;
                 s.min_range_m = min_range_m;
                 s.validate();
                 return s;
             }),
             py::arg("focal_px") = 525.0, py::arg("baseline_m") = 0.075, py::arg("sigma_disparity_px") = 0.5,
             py::arg("max_range_m") = 8.0, py::arg("spurious_rate") = 0.01, py::arg("min_range_m") = 0.2)
        .def_readonly("focal_px", &crmap::sensors::StereoModel::focal_px)
        .def_readonly("baseline_m", &crmap::sensors::StereoModel::baseline_m)
        .def_readonly("sigma_disparity_px", &crmap::sensors::StereoModel::sigma_disparity_px)
        .def_readonly("max_range_m", &crmap::sensors::StereoModel::max_range_m)
        .def_readonly("spurious_rate", &crmap::sensors::StereoModel::spurious_rate)
        .def_readonly("min_range_m", &crmap::sensors::StereoModel::min_range_m)
        .def("sigma_depth_m", &crmap::sensors::StereoModel::sigma_depth_m, py::arg("depth_m"),
             "depth² σ_d / (f b): the depth σ the disparity noise implies.");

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

    // Readers: numpy out, the library's errors (IoError / FormatError naming file and line or byte).
    m.def("read_pcd", [](const py::object& path) { return cloud_array(crmap::sensors::read_pcd(fspath(path))); }, py::arg("path"),
          "x, y, z of a PCD file (ascii, binary, binary_compressed) as (N, 3) float32.");
    m.def("read_xyz", [](const py::object& path) { return cloud_array(crmap::sensors::read_xyz(fspath(path))); }, py::arg("path"),
          "Points of an 'x y z' text file (or .bz2) as (N, 3) float32.");
    // The evaluation suite (crmap.evaluation wraps these).
    m.def("_scenario_names", &crmap::eval::scenario_names);
    m.def("_scenario_description", &crmap::eval::scenario_description, py::arg("name"));
    m.def("_run_scenario",
          [](const std::string& name, double voxel_size_m, double sigma_voxels, int rounds, std::uint64_t seed,
             const std::string& backend, double slice_z_m, double prior_mean, std::uint32_t frame_evidence_rays,
             const std::vector<double>& sweep) {
              crmap::eval::ScenarioOptions o;
              o.name = name;
              o.voxel_size_m = voxel_size_m;
              o.sigma_voxels = sigma_voxels;
              o.rounds = rounds;
              o.seed = seed;
              o.crm.integrator.backend = crmap::backend_from_string(backend);
              o.slice_z_m = slice_z_m;
              o.crm.map.prior_mean = prior_mean;
              o.crm.integrator.frame_evidence_rays = frame_evidence_rays;
              py::gil_scoped_release release;
              return sweep.empty() ? crmap::eval::run_scenario(o) : crmap::eval::run_sweep(o, sweep);
          },
          py::arg("name"), py::arg("voxel_size_m") = crmap::eval::ScenarioOptions{}.voxel_size_m,
          py::arg("sigma_voxels") = crmap::eval::ScenarioOptions{}.sigma_voxels,
          py::arg("rounds") = crmap::eval::ScenarioOptions{}.rounds, py::arg("seed") = crmap::eval::ScenarioOptions{}.seed,
          py::arg("backend") = crmap::to_string(crmap::eval::ScenarioOptions{}.crm.integrator.backend),
          py::arg("slice_z_m") = crmap::eval::ScenarioOptions{}.slice_z_m,
          py::arg("prior_mean") = crmap::eval::ScenarioOptions{}.crm.map.prior_mean,
          py::arg("frame_evidence_rays") = crmap::eval::ScenarioOptions{}.crm.integrator.frame_evidence_rays,
          py::arg("sweep") = std::vector<double>{});
    m.def("_error_stats",
          [](const std::vector<double>& truth, const std::vector<double>& mean, const std::vector<double>& sd) {
              const auto e = crmap::eval::error_stats(truth, mean, sd);
              py::dict d;
              d["voxels"] = e.voxels;
              d["mae"] = e.mae;
              d["pearson"] = e.pearson_abs_error_std;
              d["ic1"] = e.ic1;
              d["ic2"] = e.ic2;
              d["ic1_per_voxel"] = e.ic1_per_voxel;
              d["ic2_per_voxel"] = e.ic2_per_voxel;
              return d;
          },
          py::arg("truth"), py::arg("mean"), py::arg("std"));
    m.def("_confusion",
          [](const std::vector<double>& truth, const std::vector<std::uint8_t>& states, const std::vector<double>& mean,
             const std::vector<double>& sd) {
              std::vector<crmap::VoxelState> st;
              for (std::uint8_t v : states) {
                  if (v > 2) throw crmap::ConfigError("confusion: a state is not UNKNOWN, FREE or OCCUPIED");
                  st.push_back(crmap::VoxelState(v));
              }
              const auto c = crmap::eval::confusion(truth, st, mean, sd);
              py::dict d;
              d["counts"] = py::make_tuple(py::make_tuple(c.counts[0][0], c.counts[0][1], c.counts[0][2]),
                                           py::make_tuple(c.counts[1][0], c.counts[1][1], c.counts[1][2]));
              d["ic1_by_state"] = py::make_tuple(c.ic1_by_state[0], c.ic1_by_state[1], c.ic1_by_state[2]);
              d["occupied_recall"] = c.occupied_recall();
              d["occupied_precision"] = c.occupied_precision();
              d["wrong_call_rate"] = c.wrong_call_rate();
              d["unknown_rate"] = c.unknown_rate();
              return d;
          },
          py::arg("truth"), py::arg("states"), py::arg("mean"), py::arg("std"));
    m.def("_ray_consistency",
          [](const SharedMap& m, const py::handle& points, const py::handle& origin, double max_range_m) {
              const py::array pts = float_array(points, "points_world", -1, 3);
              const crmap::Vec3 o = vec3_arg(origin, "origin_world");
              return reading(m, [&](const crmap::Map& map) {
                  const auto view = crmap::eval::view_of(map);
                  return crmap::eval::ray_consistency(*view, span_of(pts), o, max_range_m);
              });
          },
          py::arg("map"), py::arg("points_world"), py::arg("origin_world"), py::arg("max_range_m"));
    m.def("pose_sample_count",
          [](double rotation_variance_rad2, double max_mean_error_rad, int max_samples) {
              crmap::sensors::PoseSamplingOptions o;
              o.max_mean_error_rad = max_mean_error_rad;
              o.max_samples = max_samples;
              return crmap::sensors::pose_sample_count(rotation_variance_rad2, o);
          },
          py::arg("rotation_variance_rad2"), py::arg("max_mean_error_rad") = 0.01, py::arg("max_samples") = 8,
          "M = ceil(4 σ_θ² / ε²) clamped to [1, max_samples]: the pose samples per ray for a rotation variance.");
    m.def("read_kitti_poses", [](const py::object& path) {
              py::list out;
              for (const auto& p : crmap::sensors::read_kitti_poses(fspath(path))) out.append(pose_array(p));
              return out;
          }, py::arg("path"), "Poses of a 3×4-per-line file as a list of (4, 4) arrays.");
    m.def("read_scan_graph", [](const py::object& path) {
              py::list out;
              for (const auto& n : crmap::sensors::read_scan_graph(fspath(path)))
                  out.append(py::make_tuple(cloud_array(n.points_sensor), pose_array(n.T_world_sensor), n.id));
              return out;
          }, py::arg("path"), "An OctoMap ScanGraph as a list of (points_sensor (N, 3), T_world_sensor (4, 4), id).");
    m.def("read_carmen", [](const py::object& path, double no_return_at_m, double max_range_m) {
              py::list out;
              for (const auto& s : crmap::sensors::read_carmen(fspath(path))) {
                  const auto pts = s.points_world(no_return_at_m, max_range_m);
                  py::array_t<double> a({py::ssize_t(pts.size() / 3), py::ssize_t(3)});
                  std::memcpy(a.mutable_data(), pts.data(), pts.size() * sizeof(double));
                  py::dict d;
                  d["points_world"] = a;
                  d["origin_world"] = py::make_tuple(s.x_m, s.y_m, 0.0);
                  d["theta_rad"] = s.theta_rad;
                  d["time_s"] = s.time_s;
                  d["ranges_m"] = py::array_t<double>(py::ssize_t(s.ranges_m.size()), s.ranges_m.data());
                  out.append(d);
              }
              return out;
          }, py::arg("path"), py::arg("no_return_at_m") = 81.0, py::arg("max_range_m") = 40.0,
          "The FLASER scans of a CARMEN log (plain or .gz): dicts with points_world (N, 3) in the plane z = 0 "
          "(readings at or beyond no_return_at_m placed at max_range_m), origin_world, theta_rad, time_s, ranges_m.");
    m.def("read_png", [](const py::object& path) {
              const auto img = crmap::sensors::read_png(fspath(path));
              std::vector<py::ssize_t> shape{py::ssize_t(img.height), py::ssize_t(img.width)};
              if (img.channels > 1) shape.push_back(img.channels);
              if (img.bit_depth == 16) {
                  py::array_t<std::uint16_t> a(shape);
                  std::memcpy(a.mutable_data(), img.samples.data(), img.samples.size() * 2);
                  return py::array(a);
              }
              py::array_t<std::uint8_t> a(shape);
              auto* p = a.mutable_data();
              for (std::size_t k = 0; k < img.samples.size(); ++k) p[k] = std::uint8_t(img.samples[k]);
              return py::array(a);
          }, py::arg("path"), "A PNG as uint8 or uint16, (H, W) or (H, W, C).");
    m.def("read_pfm", [](const py::object& path) { return image_array(crmap::sensors::read_pfm(fspath(path))); }, py::arg("path"),
          "A one-channel PFM as (H, W) float32, top row first.");
    m.def("match_stereo_sgbm", [](const py::object& left, const py::object& right, int ndisp) {
              return image_array(crmap::sensors::match_stereo_sgbm(fspath(left), fspath(right), ndisp));
          }, py::arg("left_png"), py::arg("right_png"), py::arg("ndisp"),
          "Disparity (px) of the left view by OpenCV's StereoSGBM, NaN where unmatched.");
    m.def("find_veiling_points", [](const py::handle& points) {
              const py::array pts = float_array(points, "points_sensor", -1, 3);
              const auto flags = crmap::sensors::find_veiling_points(span_of(pts));
              py::array_t<bool> out(py::ssize_t(flags.size()));
              for (std::size_t k = 0; k < flags.size(); ++k) out.mutable_data()[k] = flags[k];
              return out;
          }, py::arg("points_sensor"), "Veiling (mixed-pixel) returns of one scan in its sensor frame, as a bool mask.");
    m.def("import_bt", [](const py::object& path, int levels) {
              crmap::sensors::BtImportOptions o;
              o.levels = levels;
              const std::string p = fspath(path);
              py::gil_scoped_release release;
              return std::make_unique<SharedMap>(crmap::sensors::import_bt(p, o));
          }, py::arg("path"), py::arg("levels") = 50, "An OctoMap .bt file as a crmap.Map at its resolution.");
    m.def("export_bt", [](const SharedMap& m, const py::object& path) {
              const std::string p = fspath(path);
              const auto s = reading(m, [&](const crmap::Map& map) { return crmap::sensors::export_bt(map, p); });
              py::dict d;
              d["occupied"] = s.occupied;
              d["free"] = s.free;
              d["unknown_skipped"] = s.unknown_skipped;
              d["out_of_range"] = s.out_of_range;
              return d;
          }, py::arg("map"), py::arg("path"), "Writes the occupied and free voxels as an OctoMap .bt.");

    py::class_<crmap::sensors::TumSequence>(m, "TumSequence", "TUM RGB-D frames with depth images present and mocap poses.")
        .def(py::init([](const py::object& dir) { return crmap::sensors::TumSequence::open(fspath(dir)); }), py::arg("dir"))
        .def("__len__", [](const crmap::sensors::TumSequence& s) { return s.frames.size(); })
        .def("depth_m", [](const crmap::sensors::TumSequence& s, std::size_t i) {
                 if (i >= s.frames.size()) throw py::index_error("frame index out of range");
                 return image_array(s.depth_m(i));
             }, py::arg("i"))
        .def("T_world_camera", [](const crmap::sensors::TumSequence& s, std::size_t i) {
                 if (i >= s.frames.size()) throw py::index_error("frame index out of range");
                 return pose_array(s.frames[i].T_world_camera);
             }, py::arg("i"))
        .def_property_readonly("K", [](const crmap::sensors::TumSequence& s) {
            py::array_t<double> k({py::ssize_t(3), py::ssize_t(3)});
            const double v[9] = {s.intrinsics.fx, 0, s.intrinsics.cx, 0, s.intrinsics.fy, s.intrinsics.cy, 0, 0, 1};
            std::memcpy(k.mutable_data(), v, sizeof v);
            return k;
        });

    py::class_<crmap::sensors::MiddleburyScene>(m, "MiddleburyScene", "A Middlebury 2014 scene: calibration, true disparity, mask.")
        .def(py::init([](const py::object& dir) { return crmap::sensors::MiddleburyScene::open(fspath(dir)); }), py::arg("dir"))
        .def_readonly("calib", &crmap::sensors::MiddleburyScene::calib)
        .def_readonly("left_path", &crmap::sensors::MiddleburyScene::left_path)
        .def_readonly("right_path", &crmap::sensors::MiddleburyScene::right_path)
        .def_property_readonly("disparity_gt", [](const crmap::sensors::MiddleburyScene& s) { return image_array(s.disparity_gt); })
        .def_property_readonly("mask_nonoccluded", [](const crmap::sensors::MiddleburyScene& s) {
            py::array_t<std::uint8_t> a({py::ssize_t(s.mask_nonoccluded.height), py::ssize_t(s.mask_nonoccluded.width)});
            for (std::size_t k = 0; k < std::size_t(a.size()); ++k)
                a.mutable_data()[k] = std::uint8_t(s.mask_nonoccluded.samples[k * std::size_t(s.mask_nonoccluded.channels)]);
            return a;
        });
}
