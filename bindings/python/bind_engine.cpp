// The engine layer: crmap.Map (MapOptions, StateThresholds; queries, iteration, save and load),
// crmap.Integrator (IntegratorOptions; the backend set up once), IntegrationStats and the voxel states.
// What turns scans and images into rays, the integrate_* methods of Map and Integrator, belongs to the
// sensors layer and is bound in bind_sensors.cpp.
#include <cstring>
#include <sstream>

#include "bind.h"

namespace crmap_py {

namespace {

// A keyword given as a number, as a Real option takes it (a TypeError naming it otherwise, not pybind11's
// "Unable to cast").
double number_arg(const py::object& value, const char* name) {
    py::detail::make_caster<Real> number;
    if (!number.load(value, true))
        throw py::type_error(std::string(name) + ": expected a number, got " + std::string(py::str(value.get_type().attr("__name__"))));
    return py::detail::cast_op<Real>(number).value;
}

crmap::StateThresholds thresholds(const crmap::Map& map, const py::object& occ, const py::object& free_,
                                  const py::object& unknown, const py::object& level) {
    crmap::StateThresholds t = map.options().state;
    if (!level.is_none()) t.occupied_level = number_arg(level, "occupied_level");
    if (!occ.is_none()) t.occupied_probability = number_arg(occ, "occupied_probability");
    if (!free_.is_none()) t.free_probability = number_arg(free_, "free_probability");
    if (!unknown.is_none()) t.unknown_std_fraction = number_arg(unknown, "unknown_std_fraction");
    return t;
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

void bind_integration_stats(py::module_& m) {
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
        .def_readonly("device_bytes_in", &crmap::IntegrationStats::device_bytes_in, "opencl: bytes moved host -> device")
        .def_readonly("device_bytes_out", &crmap::IntegrationStats::device_bytes_out, "opencl: bytes moved device -> host")
        .def("__repr__", [](const crmap::IntegrationStats& s) {
            std::ostringstream o;
            o << "IntegrationStats(rays=" << s.rays << ", returns=" << s.returns << ", no_returns=" << s.no_returns
              << ", points_skipped=" << s.points_skipped << ", voxel_updates=" << s.voxel_updates
              << ", updates_skipped=" << s.updates_skipped << ", voxels_created=" << s.voxels_created
              << ", seconds=" << s.seconds << ")";
            return o.str();
        });
}

// The class, its constructor (every default from MapOptions) and its read-only properties.
py::class_<SharedMap> bind_map_class(py::module_& m) {
    const crmap::MapOptions map_defaults;
    const crmap::StateThresholds& state_defaults = map_defaults.state;
    py::class_<SharedMap> cls(m, "Map",
                          "A CRM map: per-voxel beliefs over the occupancy level, stored sparsely. Safe to share "
                          "between threads: queries and saves run concurrently with each other, an integration "
                          "runs alone (others wait; the GIL is released meanwhile). See docs/threading.md.");
    cls.def(py::init([](Real voxel_size_m, Whole<int> levels, Real prior_mean, Real prior_strength, Real occupied_probability,
                         Real free_probability, Real unknown_std_fraction, Real occupied_level, Whole<std::size_t> max_voxels,
                         const std::string& storage, Real compact_tolerance, Real prior_free_path_m) {
                 crmap::MapOptions o;
                 o.prior_free_path_m = prior_free_path_m.value;
                 o.storage = crmap::storage_from_string(storage);
                 o.compact_tolerance = compact_tolerance.value;
                 o.voxel_size_m = voxel_size_m.value;
                 o.levels = levels.value;
                 o.prior_mean = prior_mean.value;
                 o.prior_strength = prior_strength.value;
                 o.state.occupied_probability = occupied_probability.value;
                 o.state.free_probability = free_probability.value;
                 o.state.unknown_std_fraction = unknown_std_fraction.value;
                 o.state.occupied_level = occupied_level.value;
                 o.max_voxels = max_voxels.value;
                 return std::make_unique<SharedMap>(crmap::Map(o));
             }),
             py::arg("voxel_size_m") = map_defaults.voxel_size_m, py::arg("levels") = map_defaults.levels,
             py::arg("prior_mean") = map_defaults.prior_mean, py::arg("prior_strength") = map_defaults.prior_strength,
             py::arg("occupied_probability") = state_defaults.occupied_probability,
             py::arg("free_probability") = state_defaults.free_probability,
             py::arg("unknown_std_fraction") = state_defaults.unknown_std_fraction,
             py::arg("occupied_level") = state_defaults.occupied_level, py::arg("max_voxels") = map_defaults.max_voxels,
             py::arg("storage") = crmap::to_string(map_defaults.storage),
             py::arg("compact_tolerance") = map_defaults.compact_tolerance,
             py::arg("prior_free_path_m") = map_defaults.prior_free_path_m,
             "storage: 'float32' (4 bytes per level), 'float16' (2 bytes per level, relative to the belief's largest "
             "mass, floored at 2^-24 of it) or 'log8' (1 byte per level plus one: dithered 8-bit codes of ln(largest / "
             "mass), floored at e^-63.75 of it); every method and backend works in each. prior_mean 0: derived from "
             "prior_free_path_m (m), the prior chance 1 - exp(-voxel_size_m / prior_free_path_m) that an unknown voxel "
             "blocks a ray. compact_tolerance: the lean "
             "tier's τ (0: exact CRM, a histogram per voxel); a voxel stays a 40-byte compact record while its factors "
             "are pass-throughs or near-identities within τ or at most four others (held exactly) and its error bound "
             "stays within τ.")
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
        .def_property_readonly("level_values", [](const SharedMap& m) { return py::array_t<float>(py::ssize_t(m.map.levels()), m.map.level_values().data()); });
    return cls;
}

// Per-point queries and the whole map as arrays.
void bind_map_queries(py::class_<SharedMap>& cls) {
    cls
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
                 std::vector<crmap::VoxelIndex> index(span.size());
                 map.index_of(span, index.data());
                 py::array_t<std::int32_t> out({pts.shape(0), py::ssize_t(3)});
                 auto* o = out.mutable_data();
                 for (std::size_t n = 0; n < span.size(); ++n) {
                     o[3 * n] = index[n].i;
                     o[3 * n + 1] = index[n].j;
                     o[3 * n + 2] = index[n].k;
                 }
                 return out;
             }, py::arg("xyz"), "(N, 3) int32 voxel indices of the points: floor(p / s + 1/2).")
        .def("voxels", [](const SharedMap& m, Flag with_belief_flag) {
                 const bool with_belief = with_belief_flag.value;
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
             "with_belief=True 'belief' (n, levels) float32; deterministic order.");
}

// Copies, files and the printed form.
void bind_map_files(py::class_<SharedMap>& cls) {
    cls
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
            s << "crmap.Map(voxel_size_m=" << m.map.voxel_size_m() << ", levels=" << m.map.levels() << ", storage='"
              << crmap::to_string(m.map.options().storage) << "', num_voxels=" << n << ")";
            return s.str();
        });
}

void bind_map(py::module_& m) {
    py::class_<SharedMap> cls = bind_map_class(m);
    bind_map_queries(cls);
    bind_map_files(cls);
}

void bind_integrator(py::module_& m) {
    const crmap::IntegratorOptions defaults;
    py::class_<BoundIntegrator>(m, "Integrator",
                                "A backend bound to one map, set up once (OpenCL builds its program here) and "
                                "reused by every call. Each call holds the map exclusively, as Map.integrate_* do: "
                                "other threads' queries, saves and integrations of that map wait for it.")
        .def(py::init([](SharedMap& map, const std::string& backend, Whole<std::size_t> max_rays_per_batch,
                         const std::string& device, const std::string& pose_samples, Whole<std::uint32_t> frame_evidence_rays,
                         Flag interleave_batches) {
                 crmap::IntegratorOptions io = integrator_options(backend, max_rays_per_batch.value, pose_samples);
                 io.opencl_device = device;
                 io.frame_evidence_rays = frame_evidence_rays.value;
                 io.interleave_batches = interleave_batches.value;
                 auto b = std::make_unique<BoundIntegrator>();
                 b->owner = &map;
                 py::gil_scoped_release nogil;  // OpenCL set-up may take a while; it reads only the levels
                 b->integ = std::make_unique<crmap::Integrator>(map.map, io);
                 return b;
             }),
             py::arg("map"), py::arg("backend") = crmap::to_string(defaults.backend),
             py::arg("max_rays_per_batch") = defaults.max_rays_per_batch, py::arg("opencl_device") = defaults.opencl_device,
             py::arg("pose_samples") = sample_combination_name(defaults.pose_samples),
             py::arg("frame_evidence_rays") = defaults.frame_evidence_rays,
             py::arg("interleave_batches") = defaults.interleave_batches, py::keep_alive<1, 2>())
        .def_property_readonly("frame_evidence_rays", [](const BoundIntegrator& b) { return b.integ->options().frame_evidence_rays; })
        .def_property_readonly("interleave_batches", [](const BoundIntegrator& b) { return b.integ->options().interleave_batches; })
        .def_property_readonly("backend", [](const BoundIntegrator& b) { return crmap::to_string(b.integ->backend()); })
        .def_property_readonly("fallback_reason", [](const BoundIntegrator& b) { return b.integ->fallback_reason(); })
        .def_property_readonly("device_name", [](const BoundIntegrator& b) {
            // The OpenCL context is used by integrations: read it while none runs.
            return reading(*b.owner, [&](const crmap::Map&) { return b.integ->device_name(); });
        })
        .def_property_readonly(
            "device_memory_bytes",
            [](const BoundIntegrator& b) { return reading(*b.owner, [&](const crmap::Map&) { return b.integ->device_memory_bytes(); }); },
            "opencl: bytes of the OpenCL buffers the backend holds of its own, beside Map.memory_bytes (0 for host "
            "backends)");
}

}  // namespace

void bind_engine(py::module_& m) {
    m.attr("UNKNOWN") = int(crmap::VoxelState::Unknown);
    m.attr("FREE") = int(crmap::VoxelState::Free);
    m.attr("OCCUPIED") = int(crmap::VoxelState::Occupied);
    bind_integration_stats(m);
    bind_map(m);
    bind_integrator(m);
}

}  // namespace crmap_py
