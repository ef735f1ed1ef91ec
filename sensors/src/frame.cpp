#include "crmap/sensors/frame.h"

#include <algorithm>
#include <filesystem>
#include <memory>

#include "crmap/errors.h"
#include "crmap/sensors/datasets.h"
#include "crmap/sensors/hku.h"
#include "crmap/sensors/stereo_match.h"

namespace crmap {
namespace sensors {

IntegrationStats integrate_frame(Integrator& integrator, const SensorFrame& f, const FrameFilters& filters) {
    switch (f.kind) {
        case FrameKind::Points: {
            f.lidar.validate();
            if (f.points_world.size() % 3 != 0)
                throw ConfigError("integrate_frame: points_world holds " + std::to_string(f.points_world.size()) +
                                  " values, not a multiple of 3 (x, y, z per point)");
            if (f.points_world.empty()) return IntegrationStats{};  // a frame without returns says nothing
            if (!filters.remove_veiling)
                return integrate_points(integrator, PointSpan(f.points_world.data(), f.num_points()), f.T_world_sensor.t, f.lidar);
            // The veiling filter bins returns by direction in the sensor's own frame.
            const auto& R = f.T_world_sensor.R;
            const Vec3& t = f.T_world_sensor.t;
            std::vector<double> sensor(f.points_world.size());
            for (std::size_t n = 0; n < f.num_points(); ++n) {  // Rᵀ (p − t)
                const double* p = &f.points_world[3 * n];
                const double d[3] = {p[0] - t.x, p[1] - t.y, p[2] - t.z};
                for (int r = 0; r < 3; ++r) sensor[3 * n + std::size_t(r)] = R[std::size_t(r)] * d[0] + R[std::size_t(3 + r)] * d[1] + R[std::size_t(6 + r)] * d[2];
            }
            const std::vector<double> kept = remove_veiling_points(PointSpan(sensor.data(), f.num_points()), filters.veiling);
            if (kept.empty()) return IntegrationStats{};
            return integrate_scan(integrator, PointSpan(kept.data(), kept.size() / 3), f.T_world_sensor, f.lidar);
        }
        case FrameKind::DepthImage:
            f.image.validate("integrate_frame: the depth image");
            return integrate_depth_image(integrator, {f.image.pixels.data(), f.image.width, f.image.height, 0}, f.intrinsics,
                                         f.T_world_sensor, f.stereo, f.image_options);
        case FrameKind::DisparityImage:
            return integrate_disparity_image(integrator, f.image, f.calibration, f.T_world_sensor, f.stereo, f.image_options);
    }
    throw ConfigError("integrate_frame: unknown frame kind");
}

SensorFrame points_frame(std::vector<double> points_world, const Vec3& origin_world, const LidarModel& lidar, std::string source) {
    SensorFrame f;
    f.kind = FrameKind::Points;
    f.source = std::move(source);
    f.points_world = std::move(points_world);
    f.T_world_sensor.t = origin_world;
    f.lidar = lidar;
    return f;
}

namespace {

enum class InputKind { File, Folder };

struct Format {
    const char* name;
    InputKind kind;
    bool many;         // one or more inputs (else exactly one)
    const char* what;  // the input, for messages
};

const Format kFormats[] = {
    {"hku", InputKind::Folder, false, "the lidar3d_hku1 folder"},
    {"pcd", InputKind::File, true, "one or more files"},
    {"xyz", InputKind::File, true, "one or more files"},
    {"ply", InputKind::File, true, "one or more files"},
    {"graph", InputKind::File, false, "one .graph file"},
    {"carmen", InputKind::File, false, "one CARMEN log"},
    {"tum", InputKind::Folder, false, "the rgbd_tum_fr2_pioneer folder"},
    {"middlebury", InputKind::Folder, false, "one Middlebury scene folder"},
};

// The inputs are as many as the format reads and of its kind: a folder given for a file (or the reverse)
// is named here, before a reader fails on it with a stream error that names nothing. Missing paths are
// left to the readers, whose errors name them.
const Format& check_inputs(const DatasetSpec& spec) {
    const auto it = std::find_if(std::begin(kFormats), std::end(kFormats),
                                 [&](const Format& f) { return spec.format == f.name; });
    if (it == std::end(kFormats)) {
        std::string known;
        for (const auto& name : dataset_formats()) known += (known.empty() ? "" : ", ") + name;
        throw ConfigError("unknown data set format '" + spec.format + "' (known: " + known + ")");
    }
    const std::size_t n = spec.inputs.size();
    if (it->many ? n == 0 : n != 1)
        throw ConfigError("format " + spec.format + ": expected " + it->what + ", got " + std::to_string(n) + " inputs");
    if (spec.image.stride < 1)  // checked here, not at the first frame
        throw ConfigError("format " + spec.format + ": image stride must be >= 1, got " + std::to_string(spec.image.stride));
    if (spec.lidar) spec.lidar->validate();
    if (spec.stereo) spec.stereo->validate();
    for (const std::string& in : spec.inputs) {
        std::error_code ec;  // a path that cannot be examined is left to the reader, as a missing one
        const bool folder = std::filesystem::is_directory(in, ec);
        if (it->kind == InputKind::File && folder) throw ConfigError(in + ": is a folder; format " + spec.format + " reads a file");
        if (it->kind == InputKind::Folder && std::filesystem::exists(in, ec) && !folder)
            throw ConfigError(in + ": is not a folder; format " + spec.format + " reads a folder");
    }
    return *it;
}

// A source over frames built up front or from a shared reader.
template <class Data, class Make>
FrameSource source_over(std::string name, std::shared_ptr<const Data> data, std::size_t size, Make make) {
    FrameSource s;
    s.name = std::move(name);
    s.size = size;
    s.frame = [data = std::move(data), make, size, name = s.name](std::size_t i) {
        if (i >= size)
            throw ConfigError(name + ": frame " + std::to_string(i) + " asked for, the data set has " + std::to_string(size) +
                              (size == 1 ? " frame" : " frames"));
        return make(*data, i);
    };
    return s;
}

}  // namespace

const std::vector<std::string>& dataset_formats() {
    static const std::vector<std::string> names = [] {
        std::vector<std::string> v;
        for (const Format& f : kFormats) v.push_back(f.name);
        return v;
    }();
    return names;
}

FrameSource open_dataset(const DatasetSpec& spec) {
    check_inputs(spec);
    const std::string name = spec.format + " " + spec.inputs.front();
    const std::string& in = spec.inputs.front();
    if (spec.format == "hku") {
        auto seq = std::make_shared<const HkuSequence>(HkuSequence::open(in));
        const std::optional<LidarModel> lidar = spec.lidar;
        return source_over(name, seq, seq->size(), [lidar](const HkuSequence& s, std::size_t i) {
            SensorFrame f = s.frame(i);
            if (lidar) f.lidar = *lidar;
            return f;
        });
    }
    if (spec.format == "pcd" || spec.format == "xyz" || spec.format == "ply") {
        auto files = std::make_shared<const std::vector<std::string>>(spec.inputs);
        const LidarModel lidar = spec.lidar.value_or(LidarModel{});
        const Vec3 origin = spec.cloud_origin_world;
        const std::string format = spec.format;
        return source_over(name, files, files->size(), [=](const std::vector<std::string>& paths, std::size_t i) {
            // read_ply throws BackendError in a build without PCL; its message says so.
            const PointCloudXYZ cloud = format == "pcd" ? read_pcd(paths[i]) : format == "ply" ? read_ply(paths[i]) : read_xyz(paths[i]);
            SensorFrame f = points_frame(std::vector<double>(cloud.xyz.begin(), cloud.xyz.end()), origin, lidar, paths[i]);
            f.time_s = double(i);
            return f;
        });
    }
    if (spec.format == "graph") {
        auto nodes = std::make_shared<const std::vector<ScanNode>>(read_scan_graph(in));
        const LidarModel lidar = spec.lidar.value_or(LidarModel{});
        return source_over(name, nodes, nodes->size(), [lidar, in](const std::vector<ScanNode>& g, std::size_t i) {
            SensorFrame f = g[i].frame(lidar);
            f.source = in;
            return f;
        });
    }
    if (spec.format == "carmen") {
        auto scans = std::make_shared<const std::vector<CarmenScan>>(read_carmen(in));
        const LidarModel lidar = spec.lidar.value_or(CarmenScan::lidar_model());
        const double no_return = spec.carmen_no_return_at_m.value_or(CarmenScan::kNoReturnAtM);
        return source_over(name, scans, scans->size(), [=](const std::vector<CarmenScan>& log, std::size_t i) {
            SensorFrame f = log[i].frame(lidar, no_return);
            f.source = in;
            return f;
        });
    }
    if (spec.format == "tum") {
        auto seq = std::make_shared<const TumSequence>(TumSequence::open(in));
        const std::optional<StereoModel> stereo = spec.stereo;
        const DepthImageOptions image = spec.image;
        return source_over(name, seq, seq->frames.size(), [=](const TumSequence& s, std::size_t i) {
            SensorFrame f = s.frame(i);
            if (stereo) f.stereo = *stereo;
            f.image_options = image;
            return f;
        });
    }
    // middlebury: one frame, the left view's disparity.
    auto scene = std::make_shared<const MiddleburyScene>(MiddleburyScene::open(in));
    const StereoModel model = spec.stereo.value_or(scene->sgbm_model(spec.middlebury_max_range_m));
    const bool sgbm = spec.middlebury_sgbm;
    const DepthImageOptions image = spec.image;
    return source_over(name, scene, 1, [=](const MiddleburyScene& s, std::size_t) {
        SensorFrame f = s.frame(sgbm ? match_stereo_sgbm(s.left_path, s.right_path, s.calib.ndisp) : s.disparity_gt, model);
        f.image_options = image;
        return f;
    });
}

}  // namespace sensors
}  // namespace crmap
