// File formats and data sets (the sensors layer's readers and writers): point clouds (PCD, xyz text),
// pose files (KITTI), OctoMap ScanGraphs and .bt maps, CARMEN logs, PNG and PFM images, the TUM RGB-D
// and Middlebury 2014 data sets, the HKU keyframes' extrinsic. NumPy out; the library's errors
// (IoError / FormatError naming file and line or byte).
#include <cstring>

#include "bind.h"
#include "crmap/sensors/datasets.h"
#include "crmap/sensors/frame.h"
#include "crmap/sensors/hku.h"
#include "crmap/sensors/image.h"
#include "crmap/sensors/octomap_io.h"
#include "crmap/sensors/pcd.h"

namespace crmap_py {

namespace {

// A sensor model argument: a model of another type is a TypeError naming both, not pybind11's
// RuntimeError "Unable to cast".
template <class Model>
Model model_of(const py::object& given, const char* name) {
    auto type_name = [](const py::handle& type) { return std::string(py::str(type.attr("__name__"))); };
    if (!py::isinstance<Model>(given))
        throw py::type_error(std::string(name) + ": expected a crmap." + type_name(py::type::of<Model>()) + " or None, got " +
                             type_name(py::type::of(given)));
    return given.cast<Model>();
}

// read_carmen's defaults: the data set's conventions (CarmenScan::kNoReturnAtM and the range of its
// lidar_model).
struct CarmenPointDefaults {
    double no_return_at_m = crmap::sensors::CarmenScan::kNoReturnAtM;
    double max_range_m = crmap::sensors::CarmenScan::lidar_model().max_range_m;
};

void bind_point_readers(py::module_& m) {
    m.def("read_pcd", [](const py::object& path) { return cloud_array(crmap::sensors::read_pcd(fspath(path))); }, py::arg("path"),
          "x, y, z of a PCD file (ascii, binary, binary_compressed) as (N, 3) float32.");
    m.def("read_xyz", [](const py::object& path) { return cloud_array(crmap::sensors::read_xyz(fspath(path))); }, py::arg("path"),
          "Points of an 'x y z' text file (or .bz2) as (N, 3) float32.");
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
    const CarmenPointDefaults carmen;
    m.def("read_carmen", [](const py::object& path, Real no_return_at_m, Real max_range_m) {
              py::list out;
              for (const auto& s : crmap::sensors::read_carmen(fspath(path))) {
                  const auto pts = s.points_world(no_return_at_m.value, max_range_m.value);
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
          }, py::arg("path"), py::arg("no_return_at_m") = carmen.no_return_at_m, py::arg("max_range_m") = carmen.max_range_m,
          "The FLASER scans of a CARMEN log (plain or .gz): dicts with points_world (N, 3) in the plane z = 0 "
          "(readings at or beyond no_return_at_m placed just beyond max_range_m, as no-returns), origin_world, theta_rad, time_s, ranges_m.");
}

void bind_image_readers(py::module_& m) {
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
}

void bind_octomap(py::module_& m) {
    m.def("import_bt", [](const py::object& path, Whole<int> levels) {
              crmap::sensors::BtImportOptions o;
              o.levels = levels.value;
              const std::string p = fspath(path);
              py::gil_scoped_release release;
              return std::make_unique<SharedMap>(crmap::sensors::import_bt(p, o));
          }, py::arg("path"), py::arg("levels") = crmap::sensors::BtImportOptions{}.levels,
          "An OctoMap .bt file as a crmap.Map at its resolution.");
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
}

py::tuple vec3_tuple(const crmap::Vec3& v) { return py::make_tuple(v.x, v.y, v.z); }

// A data set as frames (crmap/sensors/frame.h): the models left None are the data set's own.
void bind_dataset(py::module_& m) {
    py::class_<crmap::sensors::FrameSource>(m, "Dataset",
        "A data set opened as frames: Dataset(format, inputs), len(d) frames, d[i] reads the i-th as a crmap.SensorFrame. "
        "format: one of crmap.DATASET_FORMATS. lidar / stereo: the sensor model (None: the data set's own); stride: "
        "image pixel stride; origin_world: where the world points of pcd/xyz/ply files were seen from; "
        "middlebury_sgbm: SGBM disparity of the pair (True) or the ground truth.")
        .def(py::init([](const std::string& format, const py::object& inputs, const py::object& lidar, const py::object& stereo,
                         Whole<int> stride, const py::handle& origin, Flag middlebury_sgbm) {
                 crmap::sensors::DatasetSpec spec;
                 spec.format = format;
                 if (py::isinstance<py::str>(inputs) || py::isinstance<py::bytes>(inputs) || py::hasattr(inputs, "__fspath__")) spec.inputs.push_back(fspath(inputs));
                 else
                     for (const py::handle& in : inputs) spec.inputs.push_back(fspath(py::reinterpret_borrow<py::object>(in)));
                 if (!lidar.is_none()) spec.lidar = model_of<crmap::sensors::LidarModel>(lidar, "lidar");
                 if (!stereo.is_none()) spec.stereo = model_of<crmap::sensors::StereoModel>(stereo, "stereo");
                 spec.image.stride = stride.value;
                 spec.cloud_origin_world = vec3_arg(origin, "origin_world");
                 spec.middlebury_sgbm = middlebury_sgbm.value;
                 return crmap::sensors::open_dataset(spec);
             }),
             py::arg("format"), py::arg("inputs"), py::arg("lidar") = py::none(), py::arg("stereo") = py::none(),
             py::arg("stride") = crmap::sensors::DepthImageOptions{}.stride, py::arg("origin_world") = vec3_tuple(crmap::sensors::DatasetSpec{}.cloud_origin_world),
             py::arg("middlebury_sgbm") = crmap::sensors::DatasetSpec{}.middlebury_sgbm)
        .def("__len__", [](const crmap::sensors::FrameSource& s) { return s.size; })
        .def("__getitem__", [](const crmap::sensors::FrameSource& s, py::ssize_t i) {
                 const auto n = py::ssize_t(s.size);
                 if (i < -n || i >= n) throw py::index_error("frame index " + std::to_string(i) + " out of range (" + std::to_string(n) + " frames)");
                 return s.frame(std::size_t(i < 0 ? i + n : i));  // d[-1] is the last frame, as for any sequence
             }, py::arg("i"))
        .def_readonly("name", &crmap::sensors::FrameSource::name);
    m.attr("DATASET_FORMATS") = py::cast(crmap::sensors::dataset_formats());
}

void bind_data_sets(py::module_& m) {
    // The HKU keyframes' LiDAR origin in the body frame, from its reader (crmap/sensors/hku.h).
    m.attr("HKU_LIDAR_IN_BODY") = py::make_tuple(crmap::sensors::HkuSequence::kLidarInBody[0],
                                                 crmap::sensors::HkuSequence::kLidarInBody[1],
                                                 crmap::sensors::HkuSequence::kLidarInBody[2]);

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

}  // namespace

void bind_io(py::module_& m) {
    bind_point_readers(m);
    bind_image_readers(m);
    bind_octomap(m);
    bind_data_sets(m);
    bind_dataset(m);
}

}  // namespace crmap_py
