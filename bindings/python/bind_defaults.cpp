// _cpp_defaults(): the fields of the library's default-constructed options structs (and the constants the
// Python package needs), read from C++ and not from any binding's signature. The Python package takes
// its defaults from here rather than repeating them; tests/python/test_defaults.py checks every keyword
// default of the bindings and of the package against it.
#include "bind.h"
#include "crmap/eval/scenario.h"
#include "crmap/exchange/channel.h"
#include "crmap/exchange/receiver.h"
#include "crmap/exchange/sender.h"
#include "crmap/geometry.h"
#include "crmap/sensors/datasets.h"
#include "crmap/sensors/frame.h"
#include "crmap/sensors/lidar.h"
#include "crmap/sensors/octomap_io.h"

namespace crmap_py {

namespace {

py::dict state_thresholds_dict(const crmap::StateThresholds& t) {
    py::dict d;
    d["occupied_probability"] = t.occupied_probability;
    d["free_probability"] = t.free_probability;
    d["unknown_std_fraction"] = t.unknown_std_fraction;
    d["occupied_level"] = t.occupied_level;
    return d;
}

py::dict map_options_dict(const crmap::MapOptions& o) {
    py::dict d;
    d["voxel_size_m"] = o.voxel_size_m;
    d["levels"] = o.levels;
    d["prior_mean"] = o.prior_mean;
    d["prior_strength"] = o.prior_strength;
    d["state"] = state_thresholds_dict(o.state);
    d["max_voxels"] = o.max_voxels;
    d["storage"] = crmap::to_string(o.storage);
    d["compact_tolerance"] = o.compact_tolerance;
    d["prior_free_path_m"] = o.prior_free_path_m;
    return d;
}

py::dict integrator_options_dict(const crmap::IntegratorOptions& o) {
    py::dict d;
    d["backend"] = crmap::to_string(o.backend);
    d["pose_samples"] = sample_combination_name(o.pose_samples);
    d["max_rays_per_batch"] = o.max_rays_per_batch;
    d["frame_evidence_rays"] = o.frame_evidence_rays;
    d["interleave_batches"] = o.interleave_batches;
    d["opencl_device"] = o.opencl_device;
    return d;
}

py::dict cpp_defaults() {
    py::dict out;
    out["MapOptions"] = map_options_dict(crmap::MapOptions{});
    out["StateThresholds"] = state_thresholds_dict(crmap::StateThresholds{});
    out["IntegratorOptions"] = integrator_options_dict(crmap::IntegratorOptions{});

    const crmap::sensors::LidarModel lidar;
    py::dict l;
    l["sigma_m"] = lidar.sigma_m;
    l["sigma_per_m"] = lidar.sigma_per_m;
    l["max_range_m"] = lidar.max_range_m;
    l["spurious_rate"] = lidar.spurious_rate;
    out["LidarModel"] = l;

    const crmap::sensors::StereoModel stereo;
    py::dict s;
    s["focal_px"] = stereo.focal_px;
    s["baseline_m"] = stereo.baseline_m;
    s["sigma_disparity_px"] = stereo.sigma_disparity_px;
    s["max_range_m"] = stereo.max_range_m;
    s["spurious_rate"] = stereo.spurious_rate;
    s["min_range_m"] = stereo.min_range_m;
    out["StereoModel"] = s;

    const crmap::sensors::PoseSamplingOptions sampling;
    py::dict p;
    p["max_mean_error_rad"] = sampling.max_mean_error_rad;
    p["max_samples"] = sampling.max_samples;
    p["seed"] = sampling.seed;
    out["PoseSamplingOptions"] = p;

    const crmap::sensors::DepthImageOptions depth;
    py::dict di;
    di["stride"] = depth.stride;
    di["invalid"] = invalid_pixels_name(depth.invalid);
    out["DepthImageOptions"] = di;

    py::dict filters;
    filters["remove_veiling"] = crmap::sensors::FrameFilters{}.remove_veiling;
    out["FrameFilters"] = filters;

    const crmap::sensors::DatasetSpec dataset;
    py::dict ds;
    ds["middlebury_sgbm"] = dataset.middlebury_sgbm;
    ds["cloud_origin_world"] = py::make_tuple(dataset.cloud_origin_world.x, dataset.cloud_origin_world.y, dataset.cloud_origin_world.z);
    out["DatasetSpec"] = ds;

    const crmap::sensors::BtImportOptions bt;
    py::dict b;
    b["levels"] = bt.levels;
    b["evidence_strength"] = bt.evidence_strength;
    b["max_voxels"] = bt.max_voxels;
    out["BtImportOptions"] = b;

    const crmap::eval::ScenarioOptions scenario;
    py::dict sc;
    sc["name"] = scenario.name;
    sc["voxel_size_m"] = scenario.voxel_size_m;
    sc["sigma_voxels"] = scenario.sigma_voxels;
    sc["rounds"] = scenario.rounds;
    sc["seed"] = scenario.seed;
    sc["slice_z_m"] = scenario.slice_z_m;
    py::dict crm;
    crm["map"] = map_options_dict(scenario.crm.map);
    crm["integrator"] = integrator_options_dict(scenario.crm.integrator);
    sc["crm"] = crm;
    out["ScenarioOptions"] = sc;

    py::dict sw;
    sw["sigmas_voxels"] = py::tuple(py::cast(crmap::eval::SweepOptions{}.sigmas_voxels));
    out["SweepOptions"] = sw;

    py::dict carmen;
    carmen["kNoReturnAtM"] = crmap::sensors::CarmenScan::kNoReturnAtM;
    carmen["max_range_m"] = crmap::sensors::CarmenScan::lidar_model().max_range_m;
    out["CarmenScan"] = carmen;

    const crmap::exchange::SenderOptions sender;
    py::dict so;
    so["origin"] = sender.origin;
    so["voxel_size_m"] = sender.voxel_size_m;  // not a keyword: a DeltaSender takes its map's
    so["payload_bytes"] = sender.payload_bytes;
    so["tag_bytes"] = sender.tag_bytes;
    so["budget_bytes_per_s"] = sender.budget_bytes_per_s;
    so["ageing_s"] = sender.ageing_s;
    so["session"] = sender.session;
    so["first_sequence"] = sender.first_sequence;
    so["session_packets"] = sender.session_packets;
    so["max_owed_voxels"] = sender.max_owed_voxels;
    py::dict codec;
    codec["code_bits"] = sender.codec.code_bits;
    codec["max_abs_log_ratio"] = sender.codec.max_abs_log_ratio;
    so["codec"] = codec;
    out["SenderOptions"] = so;

    const crmap::exchange::ReceiverOptions receiver;
    py::dict ro;
    ro["own_origin"] = receiver.own_origin;
    ro["team"] = py::cast(receiver.team);
    ro["tag_bytes"] = receiver.tag_bytes;
    ro["window"] = receiver.window;
    ro["max_staged_factors"] = receiver.max_staged_factors;
    ro["max_staged_packets"] = receiver.max_staged_packets;
    ro["apply_chunk_factors"] = receiver.apply_chunk_factors;
    ro["retired_sessions"] = receiver.retired_sessions;
    out["ReceiverOptions"] = ro;

    const crmap::exchange::ChannelOptions channel;
    py::dict co;
    co["loss"] = channel.loss;
    co["burst_enter"] = channel.burst_enter;
    co["burst_exit"] = channel.burst_exit;
    co["repeats"] = channel.repeats;
    co["duplicate"] = channel.duplicate;
    co["max_delay_s"] = channel.max_delay_s;
    co["rate_bytes_per_s"] = channel.rate_bytes_per_s;
    co["seed"] = channel.seed;
    co["max_pending_packets"] = channel.max_pending_packets;
    co["max_pending_bytes"] = channel.max_pending_bytes;
    out["ChannelOptions"] = co;

    py::dict pose;
    pose["kMaxRotationDeviation"] = crmap::Pose::kMaxRotationDeviation;
    out["Pose"] = pose;
    return out;
}

}  // namespace

void bind_defaults(py::module_& m) {
    m.def("_cpp_defaults", &cpp_defaults,
          "The defaults of the C++ options structs, {struct name: {field: value}} (enums by the names the "
          "bindings take), and Pose.kMaxRotationDeviation: the one source of every default the bindings and "
          "the crmap package expose.");
}

}  // namespace crmap_py
