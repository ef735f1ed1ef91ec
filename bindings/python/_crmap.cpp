// Python bindings of crmap (the `_crmap` extension behind the `crmap` package). NumPy arrays in and
// out; shapes and dtypes are checked here and rejected with TypeError/ValueError before the library
// sees them; library errors become crmap.ConfigError (a ValueError), crmap.IoError (an OSError),
// crmap.FormatError (a ValueError) and crmap.BackendError (a RuntimeError), all crmap.Error.
#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>
#include <pybind11/stl.h>

#include <cstring>
#include <sstream>
#include <string>
#include <vector>

#include "crmap/errors.h"
#include "crmap/integrator.h"
#include "crmap/map.h"
#include "crmap/sensors/lidar.h"

namespace py = pybind11;

namespace {

PyObject* g_error = nullptr;
PyObject* g_config_error = nullptr;
PyObject* g_io_error = nullptr;
PyObject* g_format_error = nullptr;
PyObject* g_backend_error = nullptr;

PyObject* new_exception(py::module_& m, const char* name, PyObject* bases, const char* doc) {
    const std::string qualified = std::string("crmap.") + name;
    PyObject* type = PyErr_NewExceptionWithDoc(qualified.c_str(), doc, bases, nullptr);
    if (!type) throw py::error_already_set();
    m.add_object(name, py::handle(type));
    return type;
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

std::string fspath(const py::object& path) { return py::str(py::module_::import("os").attr("fspath")(path)); }

crmap::StateThresholds thresholds(const crmap::Map& map, const py::object& occ, const py::object& free_,
                                  const py::object& unknown) {
    crmap::StateThresholds t = map.options().state;
    if (!occ.is_none()) t.occupied_probability = occ.cast<double>();
    if (!free_.is_none()) t.free_probability = free_.cast<double>();
    if (!unknown.is_none()) t.unknown_std_fraction = unknown.cast<double>();
    return t;
}

crmap::IntegratorOptions integrator_options(const std::string& backend, std::size_t max_rays_per_batch,
                                            const std::string& device) {
    crmap::IntegratorOptions io;
    io.backend = crmap::backend_from_string(backend);
    io.max_rays_per_batch = max_rays_per_batch;
    io.opencl_device = device;
    return io;
}

crmap::IntegrationStats integrate_points(crmap::Integrator& integ, const py::handle& points, const py::handle& origin,
                                         const crmap::sensors::LidarModel& sensor) {
    const py::array pts = float_array(points, "points_world", -1, 3);
    const crmap::Vec3 o = vec3_arg(origin, "origin_world");
    py::gil_scoped_release release;
    return crmap::sensors::integrate_points(integ, span_of(pts), o, sensor);
}

crmap::IntegrationStats integrate_scan(crmap::Integrator& integ, const py::handle& points, const py::handle& T,
                                       const crmap::sensors::LidarModel& sensor) {
    const py::array pts = float_array(points, "points_sensor", -1, 3);
    const crmap::Pose pose = pose_arg(T, "T_world_sensor");
    py::gil_scoped_release release;
    return crmap::sensors::integrate_scan(integ, span_of(pts), pose, sensor);
}

template <class Fill>
py::array_t<float> per_point(const crmap::Map& map, const py::handle& xyz, Fill&& fill) {
    const py::array pts = float_array(xyz, "xyz", -1, 3);
    py::array_t<float> out(pts.shape(0));
    fill(map, span_of(pts), out.mutable_data());
    return out;
}

}  // namespace

PYBIND11_MODULE(_crmap, m) {
    m.doc() = "crmap: confidence-rich 3D mapping on OpenVDB (C++ core bindings)";
    m.attr("__version__") = "0.1.0";
    m.attr("UNKNOWN") = int(crmap::VoxelState::Unknown);
    m.attr("FREE") = int(crmap::VoxelState::Free);
    m.attr("OCCUPIED") = int(crmap::VoxelState::Occupied);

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
    py::register_exception_translator([](std::exception_ptr p) {
        try {
            if (p) std::rethrow_exception(p);
        } catch (const crmap::ConfigError& e) {
            PyErr_SetString(g_config_error, e.what());
        } catch (const crmap::IoError& e) {
            PyErr_SetString(g_io_error, e.what());
        } catch (const crmap::FormatError& e) {
            PyErr_SetString(g_format_error, e.what());
        } catch (const crmap::BackendError& e) {
            PyErr_SetString(g_backend_error, e.what());
        } catch (const crmap::Error& e) {
            PyErr_SetString(g_error, e.what());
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
        .def_readonly("seconds", &crmap::IntegrationStats::seconds)
        .def("__repr__", [](const crmap::IntegrationStats& s) {
            std::ostringstream o;
            o << "IntegrationStats(rays=" << s.rays << ", returns=" << s.returns << ", no_returns=" << s.no_returns
              << ", points_skipped=" << s.points_skipped << ", voxel_updates=" << s.voxel_updates
              << ", updates_skipped=" << s.updates_skipped << ", voxels_created=" << s.voxels_created
              << ", seconds=" << s.seconds << ")";
            return o.str();
        });

    py::class_<crmap::Map>(m, "Map", "A CRM map: per-voxel beliefs over the occupancy level, stored sparsely.")
        .def(py::init([](double voxel_size_m, int levels, double prior_mean, double prior_strength,
                         double occupied_probability, double free_probability, double unknown_std_fraction) {
                 crmap::MapOptions o;
                 o.voxel_size_m = voxel_size_m;
                 o.levels = levels;
                 o.prior_mean = prior_mean;
                 o.prior_strength = prior_strength;
                 o.state.occupied_probability = occupied_probability;
                 o.state.free_probability = free_probability;
                 o.state.unknown_std_fraction = unknown_std_fraction;
                 return crmap::Map(o);
             }),
             py::arg("voxel_size_m") = 0.1, py::arg("levels") = 50, py::arg("prior_mean") = 0.5,
             py::arg("prior_strength") = 2.0, py::arg("occupied_probability") = crmap::StateThresholds{}.occupied_probability,
             py::arg("free_probability") = crmap::StateThresholds{}.free_probability,
             py::arg("unknown_std_fraction") = crmap::StateThresholds{}.unknown_std_fraction)
        .def_property_readonly("voxel_size_m", &crmap::Map::voxel_size_m)
        .def_property_readonly("levels", &crmap::Map::levels)
        .def_property_readonly("num_voxels", &crmap::Map::num_voxels)
        .def_property_readonly("memory_bytes", &crmap::Map::memory_bytes)
        .def_property_readonly("prior_mean", &crmap::Map::prior_mean)
        .def_property_readonly("prior_std", &crmap::Map::prior_std)
        .def_property_readonly("prior_belief", [](const crmap::Map& map) { return py::array_t<float>(py::ssize_t(map.levels()), map.prior_belief().data()); })
        .def_property_readonly("level_values", [](const crmap::Map& map) { return py::array_t<float>(py::ssize_t(map.levels()), map.level_values().data()); })
        .def("integrate_points",
             [](crmap::Map& map, const py::handle& points, const py::handle& origin, const crmap::sensors::LidarModel& sensor,
                const std::string& backend, std::size_t max_rays_per_batch) {
                 crmap::Integrator integ(map, integrator_options(backend, max_rays_per_batch, ""));
                 return integrate_points(integ, points, origin, sensor);
             },
             py::arg("points_world"), py::arg("origin_world"), py::arg("sensor"), py::arg("backend") = "sequential",
             py::arg("max_rays_per_batch") = 0,
             "Integrates (N, 3) world points measured from origin_world (3,). Points at or beyond the sensor's "
             "max range carve free space to it; non-finite points are skipped and counted. backend: 'sequential', "
             "'cpu', 'opencl' or 'auto' (for repeated calls on one backend, a crmap.Integrator avoids setting it "
             "up each time).")
        .def("integrate_scan",
             [](crmap::Map& map, const py::handle& points, const py::handle& T, const crmap::sensors::LidarModel& sensor,
                const std::string& backend, std::size_t max_rays_per_batch) {
                 crmap::Integrator integ(map, integrator_options(backend, max_rays_per_batch, ""));
                 return integrate_scan(integ, points, T, sensor);
             },
             py::arg("points_sensor"), py::arg("T_world_sensor"), py::arg("sensor"), py::arg("backend") = "sequential",
             py::arg("max_rays_per_batch") = 0,
             "Integrates (N, 3) points in the sensor frame taken at the (4, 4) pose T_world_sensor.")
        .def("mean", [](const crmap::Map& map, const py::handle& xyz) {
                 return per_point(map, xyz, [](const crmap::Map& mp, const crmap::PointSpan& s, float* o) { mp.mean(s, o); });
             }, py::arg("xyz"), "Mean occupancy of the voxel containing each (N, 3) point; the prior where unseen.")
        .def("std", [](const crmap::Map& map, const py::handle& xyz) {
                 return per_point(map, xyz, [](const crmap::Map& mp, const crmap::PointSpan& s, float* o) { mp.std(s, o); });
             }, py::arg("xyz"), "Standard deviation of each point's voxel belief (raw histogram std, crm.md §5).")
        .def("belief", [](const crmap::Map& map, const py::handle& xyz) {
                 const py::array pts = float_array(xyz, "xyz", -1, 3);
                 py::array_t<float> out({pts.shape(0), py::ssize_t(map.levels())});
                 map.belief(span_of(pts), out.mutable_data());
                 return out;
             }, py::arg("xyz"), "The (N, levels) beliefs of the points' voxels.")
        .def("state", [](const crmap::Map& map, const py::handle& xyz, const py::object& occ, const py::object& free_,
                         const py::object& unknown) {
                 const py::array pts = float_array(xyz, "xyz", -1, 3);
                 py::array_t<std::uint8_t> out(pts.shape(0));
                 static_assert(sizeof(crmap::VoxelState) == 1, "VoxelState is one byte");
                 map.state(span_of(pts), reinterpret_cast<crmap::VoxelState*>(out.mutable_data()),
                           thresholds(map, occ, free_, unknown));
                 return out;
             }, py::arg("xyz"), py::arg("occupied_probability") = py::none(), py::arg("free_probability") = py::none(),
             py::arg("unknown_std_fraction") = py::none(),
             "Planner state per point (crmap.UNKNOWN, FREE, OCCUPIED) as uint8; thresholds default to the map's.")
        .def("index_of", [](const crmap::Map& map, const py::handle& xyz) {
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
        .def("voxels", [](const crmap::Map& map, bool with_belief) {
                 const auto n = py::ssize_t(map.num_voxels());
                 py::array_t<std::int32_t> index({n, py::ssize_t(3)});
                 py::array_t<float> mean(n), sd(n);
                 py::array_t<float> belief = with_belief ? py::array_t<float>({n, py::ssize_t(map.levels())})
                                                         : py::array_t<float>(0);
                 auto* pi = index.mutable_data();
                 auto* pm = mean.mutable_data();
                 auto* ps = sd.mutable_data();
                 float* pb = with_belief ? belief.mutable_data() : nullptr;
                 std::size_t k = 0;
                 map.for_each_voxel([&](const crmap::VoxelView& v) {
                     pi[3 * k] = v.index.i;
                     pi[3 * k + 1] = v.index.j;
                     pi[3 * k + 2] = v.index.k;
                     pm[k] = v.mean;
                     ps[k] = v.std;
                     if (pb) std::memcpy(pb + k * std::size_t(map.levels()), v.belief, std::size_t(map.levels()) * sizeof(float));
                     ++k;
                 });
                 py::dict d;
                 d["index"] = index;
                 d["mean"] = mean;
                 d["std"] = sd;
                 if (with_belief) d["belief"] = belief;
                 return d;
             }, py::arg("with_belief") = false,
             "Every stored voxel: dict of 'index' (n, 3) int32, 'mean' and 'std' (n,) float32, and with "
             "with_belief=True 'belief' (n, levels) float32; deterministic order.")
        .def("copy", [](const crmap::Map& map) { return crmap::Map(map); }, "A deep copy.")
        .def("__copy__", [](const crmap::Map& map) { return crmap::Map(map); })
        .def("__deepcopy__", [](const crmap::Map& map, py::dict) { return crmap::Map(map); })
        .def("save", [](const crmap::Map& map, const py::object& path) {
                 const std::string p = fspath(path);
                 py::gil_scoped_release release;
                 map.save(p);
             }, py::arg("path"), "Writes the map to one .vdb file atomically (temporary file + rename).")
        .def_static("load", [](const py::object& path) {
                 const std::string p = fspath(path);
                 py::gil_scoped_release release;
                 return crmap::Map::load(p);
             }, py::arg("path"), "Reads a map written by save(), bit for bit; raises FormatError on a bad file.")
        .def("__repr__", [](const crmap::Map& map) {
            std::ostringstream s;
            s << "crmap.Map(voxel_size_m=" << map.voxel_size_m() << ", levels=" << map.levels()
              << ", num_voxels=" << map.num_voxels() << ")";
            return s.str();
        });

    py::class_<crmap::Integrator>(m, "Integrator",
                                  "A backend bound to one map, set up once (OpenCL builds its program here) and "
                                  "reused by every call. The map must not be used from another thread meanwhile.")
        .def(py::init([](crmap::Map& map, const std::string& backend, std::size_t max_rays_per_batch,
                         const std::string& device) {
                 return std::make_unique<crmap::Integrator>(map, integrator_options(backend, max_rays_per_batch, device));
             }),
             py::arg("map"), py::arg("backend") = "sequential", py::arg("max_rays_per_batch") = 0,
             py::arg("opencl_device") = "", py::keep_alive<1, 2>())
        .def_property_readonly("backend", [](const crmap::Integrator& i) { return crmap::to_string(i.backend()); })
        .def_property_readonly("fallback_reason", &crmap::Integrator::fallback_reason)
        .def_property_readonly("device_name", &crmap::Integrator::device_name)
        .def("integrate_points", &integrate_points, py::arg("points_world"), py::arg("origin_world"), py::arg("sensor"))
        .def("integrate_scan", &integrate_scan, py::arg("points_sensor"), py::arg("T_world_sensor"), py::arg("sensor"));
}
