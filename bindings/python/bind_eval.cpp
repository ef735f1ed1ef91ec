// The evaluation layer (libcrmap_eval, the same code as `crmap eval`): the scenarios with exact truth and
// the metrics. Private names; crmap.evaluation wraps them.
#include <nlohmann/json.hpp>

#include "bind.h"
#include "crmap/errors.h"
#include "crmap/eval/metrics.h"
#include "crmap/eval/scenario.h"

namespace crmap_py {

void bind_eval(py::module_& m) {
    const crmap::eval::ScenarioOptions defaults;
    m.def("_scenario_names", &crmap::eval::scenario_names);
    m.def("_scenario_description", &crmap::eval::scenario_description, py::arg("name"));
    m.def("_run_scenario",
          [](const std::string& name, Real voxel_size_m, Real sigma_voxels, Whole<int> rounds, Whole<std::uint64_t> seed,
             const std::string& backend, Real slice_z_m, Real prior_mean, Whole<std::uint32_t> frame_evidence_rays,
             const std::vector<double>& sweep) {
              crmap::eval::ScenarioOptions o;
              o.name = name;
              o.voxel_size_m = voxel_size_m.value;
              o.sigma_voxels = sigma_voxels.value;
              o.rounds = rounds.value;
              o.seed = seed.value;
              o.crm.integrator.backend = crmap::backend_from_string(backend);
              o.slice_z_m = slice_z_m.value;
              o.crm.map.prior_mean = prior_mean.value;
              o.crm.integrator.frame_evidence_rays = frame_evidence_rays.value;
              py::gil_scoped_release release;
              if (sweep.empty()) return crmap::eval::to_json(crmap::eval::run_scenario(o)).dump();
              crmap::eval::SweepOptions so;
              so.scenario = o;
              so.sigmas_voxels = sweep;
              return crmap::eval::to_json(crmap::eval::run_sweep(so)).dump();
          },
          py::arg("name"), py::arg("voxel_size_m") = defaults.voxel_size_m, py::arg("sigma_voxels") = defaults.sigma_voxels,
          py::arg("rounds") = defaults.rounds, py::arg("seed") = defaults.seed,
          py::arg("backend") = crmap::to_string(defaults.crm.integrator.backend), py::arg("slice_z_m") = defaults.slice_z_m,
          py::arg("prior_mean") = defaults.crm.map.prior_mean,
          py::arg("frame_evidence_rays") = defaults.crm.integrator.frame_evidence_rays,
          py::arg("sweep") = std::vector<double>{},
          "Runs one scenario (sweep empty) or the scenario at each noise level of sweep; the result as JSON text.");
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
}

}  // namespace crmap_py
