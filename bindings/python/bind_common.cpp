// What the per-layer binding files share (bind.h): the error types and their translation, NumPy and
// path conversions, the names of string-valued options.
#include <array>
#include <cstring>
#include <sstream>
#include <stdexcept>
#include <utility>

#include "bind.h"
#include "crmap/errors.h"

namespace crmap_py {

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

// An enum's names, the one place each is written: looked up both ways.
const std::pair<crmap::SampleCombination, const char*> kSampleCombinations[] = {
    {crmap::SampleCombination::Marginal, "marginal"}, {crmap::SampleCombination::Tempered, "tempered"}};
const std::pair<crmap::sensors::InvalidPixels, const char*> kInvalidPixels[] = {
    {crmap::sensors::InvalidPixels::Skip, "skip"}, {crmap::sensors::InvalidPixels::NoReturn, "no_return"}};

template <class E, std::size_t N>
std::string name_in(const std::pair<E, const char*> (&table)[N], E value) {
    for (const auto& [v, name] : table)
        if (v == value) return name;
    throw std::logic_error("Python bindings: an option value has no name in its table (bind_common.cpp)");
}

// "'a' or 'b'": the accepted names, as parse errors list them.
template <class E, std::size_t N>
std::string accepted(const std::pair<E, const char*> (&table)[N]) {
    std::string s;
    for (std::size_t k = 0; k < N; ++k) {
        if (k > 0) s += k + 1 == N ? " or " : ", ";
        s += std::string("'") + table[k].second + "'";
    }
    return s;
}

template <class E, std::size_t N>
E value_of(const std::pair<E, const char*> (&table)[N], const std::string& name, const char* what) {
    for (const auto& [v, n] : table)
        if (name == n) return v;
    throw crmap::ConfigError(std::string(what) + ": must be " + accepted(table) + ", got '" + name + "'");
}

}  // namespace

void bind_errors(py::module_& m) {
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
}

namespace {

// An object whose __init__ never ran (cls.__new__(cls), or an __init__ that raised) holds no C++ value.
// pybind11 2.10 then hands a method fresh uninitialised memory for it, taken through the class's
// operator_new hook (type_caster_generic::load_value, its only use: construction goes through py::init,
// which allocates by itself). Each class bound here gets a hook that raises TypeError instead, naming the
// class; kRefusers holds one function per class, since the hook receives only a size.
constexpr std::size_t kMaxGuardedClasses = 64;
std::string g_guarded_names[kMaxGuardedClasses];

template <std::size_t I>
void* refuse_unconstructed(std::size_t) {
    throw py::type_error(g_guarded_names[I] + " object used before its __init__ ran (made by __new__ alone?): call " +
                         g_guarded_names[I] + "(...) to make one");
}

template <std::size_t... I>
constexpr std::array<void* (*)(std::size_t), sizeof...(I)> refusers(std::index_sequence<I...>) {
    return {&refuse_unconstructed<I>...};
}
constexpr auto kRefusers = refusers(std::make_index_sequence<kMaxGuardedClasses>{});

}  // namespace

bool is_boolean(const py::handle& obj) {
    if (PyBool_Check(obj.ptr())) return true;
    const char* type = Py_TYPE(obj.ptr())->tp_name;
    if (std::strcmp(type, "numpy.bool_") == 0 || std::strcmp(type, "numpy.bool") == 0) return true;
    return py::isinstance<py::array>(obj) && py::reinterpret_borrow<py::array>(obj).dtype().kind() == 'b';  // np.array(True)
}

void refuse_unconstructed_objects(py::module_& m) {
    const std::string module = py::str(m.attr("__name__"));
    std::size_t next = 0;
    for (auto& [type, infos] : py::detail::get_internals().registered_types_py) {
        const py::handle cls(reinterpret_cast<PyObject*>(type));
        if (!py::hasattr(cls, "__module__") || py::str(cls.attr("__module__")).cast<std::string>() != module) continue;
        for (py::detail::type_info* info : infos) {
            if (info->type != type) continue;  // a Python subclass lists its C++ base's record
            if (next == kMaxGuardedClasses) throw std::logic_error("refuse_unconstructed_objects: raise kMaxGuardedClasses");
            g_guarded_names[next] = "crmap." + py::str(cls.attr("__qualname__")).cast<std::string>();
            info->operator_new = kRefusers[next++];
        }
    }
}

std::string shape_of(const py::array& a) {
    std::ostringstream s;
    s << '(';
    for (py::ssize_t d = 0; d < a.ndim(); ++d) s << (d ? ", " : "") << a.shape(d);
    s << (a.ndim() == 1 ? ",)" : ")");
    return s.str();
}

py::array float_array(const py::handle& obj, const char* name, py::ssize_t rows, py::ssize_t cols) {
    py::array a = py::array::ensure(obj);
    if (!a) throw py::type_error(std::string(name) + ": expected a NumPy array or array-like of numbers");
    // Either byte order (a big-endian '>f8' is float64 too): ensure() below converts to the native one.
    const bool is_float = a.dtype().kind() == 'f';
    const bool f32 = is_float && a.dtype().itemsize() == 4, f64 = is_float && a.dtype().itemsize() == 8;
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
    if (f32) return py::array_t<float, py::array::c_style | py::array::forcecast>::ensure(a);
    return py::array_t<double, py::array::c_style | py::array::forcecast>::ensure(a);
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
    // Three numbers: integers too (an origin is often written [0, 0, 0]); they convert exactly. Booleans
    // are not numbers here.
    py::array a = py::array::ensure(obj);
    if (a && (a.dtype().kind() == 'i' || a.dtype().kind() == 'u'))
        a = py::array_t<double, py::array::c_style | py::array::forcecast>::ensure(a);
    const auto v = as_doubles(float_array(a ? py::object(a) : py::reinterpret_borrow<py::object>(obj), name, 3, -1));
    return {v[0], v[1], v[2]};
}

crmap::Pose pose_arg(const py::handle& obj, const char* name) {
    const auto m = as_doubles(float_array(obj, name, 4, 4));
    return crmap::Pose::from_matrix4(m.data(), name);
}

py::array_t<float, py::array::c_style> image_arg(const py::handle& obj, const char* name) {
    py::array a = py::array::ensure(obj);
    if (!a) throw py::type_error(std::string(name) + ": expected a NumPy array");
    if (a.dtype().kind() != 'f' || (a.dtype().itemsize() != 4 && a.dtype().itemsize() != 8))
        throw py::type_error(std::string(name) + ": dtype " + std::string(py::str(a.dtype())) + " is not supported; pass float32 or float64");
    if (a.ndim() != 2) throw py::value_error(std::string(name) + ": expected shape (H, W), got " + shape_of(a));
    return py::array_t<float, py::array::c_style | py::array::forcecast>::ensure(a);
}

crmap::sensors::FloatImage float_image(const py::handle& obj, const char* name) {
    const auto a = image_arg(obj, name);
    crmap::sensors::FloatImage img;
    img.height = int(a.shape(0));
    img.width = int(a.shape(1));
    img.pixels.assign(a.data(), a.data() + a.size());
    return img;
}

std::string fspath(const py::handle& path) {
    const std::string p = py::bytes(py::module_::import("os").attr("fsencode")(path));
    if (p.find('\0') != std::string::npos) throw py::value_error("path: embedded null byte");
    return p;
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

std::string sample_combination_name(crmap::SampleCombination c) { return name_in(kSampleCombinations, c); }

crmap::SampleCombination sample_combination_from_name(const std::string& name) {
    return value_of(kSampleCombinations, name, "pose_samples");
}

std::string invalid_pixels_name(crmap::sensors::InvalidPixels p) { return name_in(kInvalidPixels, p); }

crmap::sensors::InvalidPixels invalid_pixels_from_name(const std::string& name) {
    return value_of(kInvalidPixels, name, "invalid");
}

crmap::IntegratorOptions integrator_options(const std::string& backend, std::size_t max_rays_per_batch,
                                            const std::optional<std::string>& pose_samples) {
    crmap::IntegratorOptions io;
    io.backend = crmap::backend_from_string(backend);
    io.max_rays_per_batch = max_rays_per_batch;
    if (pose_samples) io.pose_samples = sample_combination_from_name(*pose_samples);
    return io;
}

}  // namespace crmap_py
