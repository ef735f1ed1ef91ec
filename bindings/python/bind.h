// Private to the `_crmap` extension: what its per-layer binding files share. Each bind_<layer>.cpp binds
// one layer of the library and exposes one bind_<layer>(m); _crmap.cpp calls them in layer order (an
// argument's type is named in a signature only once its class is bound, so a layer comes after those
// it takes).
//
// NumPy arrays in and out; shapes and dtypes are checked here and rejected with TypeError/ValueError
// before the library sees them; library errors become crmap.ConfigError (a ValueError), crmap.IoError
// (an OSError), crmap.FormatError (a ValueError), crmap.BackendError and crmap.CapacityError (both
// RuntimeErrors), all crmap.Error.
//
// Defaults: every keyword default a binding exposes is read from the library's options structs
// (py::arg("x") = crmap::Options{}.x), never written as a literal; _cpp_defaults() (bind_defaults.cpp)
// reports the same structs to the Python package and to tests/python/test_defaults.py.
//
// Threading: map.h allows const calls (queries, save, iteration) to run concurrently with each other and
// nothing to run concurrently with a non-const call (integration). Python threads are held to that by a
// reader-writer lock per Map (SharedMap below): every binding that reads a map takes it shared, every
// integration (through the Map or a crmap.Integrator bound to it) takes it exclusively, so a second
// writer or a reader during a write waits. No thread ever blocks on a map lock while holding the GIL,
// and none takes the GIL while holding a map lock, so the two locks cannot deadlock (docs/threading.md).
#pragma once

#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>
#include <pybind11/stl.h>

#include <memory>
#include <mutex>
#include <optional>
#include <shared_mutex>
#include <string>
#include <vector>

#include "crmap/integrator.h"
#include "crmap/map.h"
#include "crmap/sensors/camera.h"
#include "crmap/sensors/datasets.h"
#include "crmap/sensors/pose_uncertainty.h"

namespace crmap_py {

namespace py = pybind11;

// ---------------------------------------------------------------------------------------------------
// The layers, in the order _crmap.cpp binds them.

/// crmap.Error and its subclasses, and the translator that raises them for the library's typed errors.
void bind_errors(py::module_& m);
/// The engine: Map (MapOptions, StateThresholds), Integrator (IntegratorOptions), IntegrationStats,
/// the voxel states.
void bind_engine(py::module_& m);
/// The sensors: forward models, stereo calibration and matching, filters, pose sampling, and the
/// frontends that turn a scan or image into rays (the integrate_* methods of Map and Integrator).
void bind_sensors(py::module_& m);
/// File formats and data sets: point clouds, poses, images, CARMEN, OctoMap .bt, TUM, Middlebury, HKU.
void bind_io(py::module_& m);
/// The evaluation suite behind crmap.evaluation: scenarios and metrics.
void bind_eval(py::module_& m);
/// The exchange: DeltaSender (fed by an Integrator's factors), DeltaReceiver, LossyChannel, team keys.
void bind_exchange(py::module_& m);
/// _cpp_defaults(): the defaults of the C++ options structs the bindings expose.
void bind_defaults(py::module_& m);
/// Last: every class bound in `m` refuses to be used before its __init__ ran (an object made by
/// cls.__new__(cls) alone): such a use raises TypeError instead of running on uninitialised memory.
void refuse_unconstructed_objects(py::module_& m);

// ---------------------------------------------------------------------------------------------------
// NumPy and path arguments.

/// "(a, b, ...)": an array's shape as NumPy prints it.
std::string shape_of(const py::array& a);

/// A float32 or float64 array of shape `rows` × `cols` (rows < 0: any number; cols < 0: one-dimensional
/// of length rows), C-contiguous (copied if it was not). Throws TypeError for other dtypes, ValueError
/// for other shapes.
py::array float_array(const py::handle& obj, const char* name, py::ssize_t rows, py::ssize_t cols);

/// The (N, 3) points of a float_array(..., -1, 3), without a copy.
crmap::PointSpan span_of(const py::array& a);

/// The entries of a float_array as doubles.
std::vector<double> as_doubles(const py::array& a);

/// A (3,) array-like of floats or integers as a vector; `name` names it in errors.
crmap::Vec3 vec3_arg(const py::handle& obj, const char* name);

/// A (4, 4) array-like as a pose (Pose::from_matrix4: a rotation within its tolerance is orthonormalised).
crmap::Pose pose_arg(const py::handle& obj, const char* name);

/// A (H, W) float image, C-contiguous float32 (converted from float64 if needed).
py::array_t<float, py::array::c_style> image_arg(const py::handle& obj, const char* name);

/// image_arg copied into the library's image type.
crmap::sensors::FloatImage float_image(const py::handle& obj, const char* name);

/// A path argument as the bytes the OS sees: str (encoded as os.fsencode does, so names that are not
/// UTF-8 survive), bytes, or os.PathLike (pathlib). Anything else is a TypeError, an embedded NUL byte
/// a ValueError (as for Python's own open()).
std::string fspath(const py::handle& path);

/// A point cloud as (N, 3) float32.
py::array_t<float> cloud_array(const crmap::sensors::PointCloudXYZ& c);
/// A pose as its (4, 4) float64 matrix.
py::array_t<double> pose_array(const crmap::Pose& p);
/// An image as (H, W) float32, top row first.
py::array_t<float> image_array(const crmap::sensors::FloatImage& img);

// ---------------------------------------------------------------------------------------------------
// Option arguments that keep Python's bools and numbers apart: True is not a voxel size of 1 m, and 0
// is not "no". Each converts as its plain C++ type does (an int or anything with __float__ for a Real,
// an int or anything with __index__ for a Whole) but refuses a bool, or, for a Flag, anything but a bool,
// with pybind11's TypeError listing the signature; signatures show them as float, int and bool.

/// A real-number option.
struct Real {
    double value = 0.0;
};
/// A whole-number option of C++ type T.
template <class T>
struct Whole {
    T value{};
};
/// A yes/no option: True or False (or a NumPy bool).
struct Flag {
    bool value = false;
};
/// Whether obj is a Python or NumPy bool (a NumPy scalar or array of dtype bool).
bool is_boolean(const py::handle& obj);

// ---------------------------------------------------------------------------------------------------
// Names of the options that the bindings take as strings. Each table is the one place a name is
// written; parsing throws ConfigError naming the argument and the accepted names.

/// 'marginal' or 'tempered' (IntegratorOptions::pose_samples).
std::string sample_combination_name(crmap::SampleCombination c);
crmap::SampleCombination sample_combination_from_name(const std::string& name);
/// 'skip' or 'no_return' (DepthImageOptions::invalid).
std::string invalid_pixels_name(crmap::sensors::InvalidPixels p);
crmap::sensors::InvalidPixels invalid_pixels_from_name(const std::string& name);

// ---------------------------------------------------------------------------------------------------
// Maps and integrators as Python holds them.

/// A Map as Python holds it: the map and the lock that enforces map.h's threading contract. The options
/// (voxel size, levels, prior, storage) are fixed for the object's life (no binding assigns or loads into
/// a bound map), so reading them needs no lock; everything that reads voxels or the voxel count does.
struct SharedMap {
    crmap::Map map;
    mutable std::shared_mutex lock;
    explicit SharedMap(crmap::Map m) : map(std::move(m)) {}
};

/// Runs fn(map) with the GIL released and the map held shared (readers may overlap; writers wait).
/// fn must not touch Python objects.
template <class F>
auto reading(const SharedMap& m, F&& fn) -> decltype(fn(m.map)) {
    py::gil_scoped_release nogil;
    std::shared_lock<std::shared_mutex> hold(m.lock);
    return fn(m.map);
}

/// A crmap.Integrator: the C++ integrator and the SharedMap it writes to (kept alive by keep_alive).
/// Destroying an integrator writes its map (the opencl backend hands a device copy back), so it takes
/// the map's lock exclusively. The GIL stays held while it waits: every holder of the lock runs without
/// the GIL and lets the lock go before it takes the GIL back, so the wait ends.
struct BoundIntegrator {
    SharedMap* owner = nullptr;
    std::unique_ptr<crmap::Integrator> integ;
    bool feeds_sender = false;  // a crmap.DeltaSender is its factor sink (bind_exchange.cpp; under the map's lock)
    BoundIntegrator() = default;
    BoundIntegrator(const BoundIntegrator&) = delete;
    BoundIntegrator& operator=(const BoundIntegrator&) = delete;
    ~BoundIntegrator() {
        if (!owner || !integ) return;
        std::unique_lock<std::shared_mutex> hold(owner->lock);
        integ.reset();
    }
};

/// IntegratorOptions{} with the backend (crmap::backend_from_string), the rays per batch and, when
/// given, the pose-sample combination (sample_combination_from_name) of a binding's arguments.
crmap::IntegratorOptions integrator_options(const std::string& backend, std::size_t max_rays_per_batch,
                                            const std::optional<std::string>& pose_samples = std::nullopt);

}  // namespace crmap_py

namespace pybind11 {
namespace detail {

template <>
struct type_caster<crmap_py::Real> {
    PYBIND11_TYPE_CASTER(crmap_py::Real, const_name("float"));
    bool load(handle src, bool convert) {
        make_caster<double> inner;
        if (!src || crmap_py::is_boolean(src) || !inner.load(src, convert)) return false;
        value.value = cast_op<double>(inner);
        return true;
    }
    static handle cast(const crmap_py::Real& v, return_value_policy, handle) { return PyFloat_FromDouble(v.value); }
};

template <class T>
struct type_caster<crmap_py::Whole<T>> {
    PYBIND11_TYPE_CASTER(crmap_py::Whole<T>, const_name("int"));
    bool load(handle src, bool convert) {
        make_caster<T> inner;
        if (!src || crmap_py::is_boolean(src) || !inner.load(src, convert)) return false;
        value.value = cast_op<T>(inner);
        return true;
    }
    static handle cast(const crmap_py::Whole<T>& v, return_value_policy policy, handle parent) {
        return make_caster<T>::cast(v.value, policy, parent);
    }
};

template <>
struct type_caster<crmap_py::Flag> {
    PYBIND11_TYPE_CASTER(crmap_py::Flag, const_name("bool"));
    bool load(handle src, bool) {
        if (!src || !crmap_py::is_boolean(src)) return false;
        value.value = PyObject_IsTrue(src.ptr()) == 1;
        return true;
    }
    static handle cast(const crmap_py::Flag& v, return_value_policy, handle) { return handle(v.value ? Py_True : Py_False).inc_ref(); }
};

}  // namespace detail
}  // namespace pybind11
