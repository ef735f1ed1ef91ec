#include "crmap/bench/demo.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <filesystem>
#include <nlohmann/json.hpp>
#include <vector>

#include "crmap/bench/text.h"
#include "crmap/errors.h"
#include "crmap/sensors/frame.h"
#include "crmap/sensors/scene.h"

namespace crmap {
namespace bench {

namespace {

using Clock = std::chrono::steady_clock;
double seconds_since(Clock::time_point t) { return std::chrono::duration<double>(Clock::now() - t).count(); }

// The size of a file, 0 if it cannot be read.
std::uint64_t file_bytes(const std::string& p) {
    std::error_code ec;
    const std::uintmax_t size = std::filesystem::file_size(p, ec);
    return ec ? 0 : std::uint64_t(size);
}

// The synthetic fallback: the analytic room, scanned from a loop of 40 poses.
std::vector<sensors::SensorFrame> synthetic_frames(const sensors::LidarModel& model) {
    const auto scene = sensors::Scene::box_room_with_pillar();
    sensors::SimulatedLidar lidar;
    lidar.rays_azimuth = 720;
    lidar.rays_elevation = 32;
    lidar.elevation_min_rad = -0.7;
    lidar.elevation_max_rad = 0.7;
    std::vector<sensors::SensorFrame> frames;
    for (int k = 0; k < 40; ++k) {
        const double a = 6.283185307179586 * k / 40.0;
        const Vec3 origin{-0.5 + 3.0 * std::cos(a), 2.5 * std::sin(a), 1.2};
        const auto pts = lidar.scan(scene, origin, std::uint64_t(k));
        frames.push_back(sensors::points_frame(std::vector<double>(pts.begin(), pts.end()), origin, model, "synthetic room"));
        frames.back().time_s = double(k);
    }
    return frames;
}

sensors::LidarModel demo_lidar(const DemoOptions& opt) {
    sensors::LidarModel lidar;
    lidar.sigma_m = opt.sigma_m;
    lidar.max_range_m = opt.max_range_m;
    lidar.spurious_rate = opt.spurious_rate;
    lidar.validate();
    return lidar;
}

// Integrates the frames (the keyframes, else the synthetic scans); the sensor path in order.
std::vector<Vec3> map_frames(const DemoOptions& opt, const Map& map, Integrator& integrator, DemoResult& r) {
    const sensors::LidarModel lidar = demo_lidar(opt);
    sensors::HkuSequence seq;
    std::vector<sensors::SensorFrame> synthetic;
    if (r.real)
        seq = sensors::HkuSequence::open(r.data);
    else
        synthetic = synthetic_frames(lidar);
    r.frames = r.real ? seq.size() : synthetic.size();
    if (opt.max_keyframes > 0) r.frames = std::min(r.frames, std::size_t(opt.max_keyframes));
    if (opt.announce) {
        if (!integrator.fallback_reason().empty()) opt.announce("crmap demo: backend auto uses cpu: " + integrator.fallback_reason());
        opt.announce(printf_string("crmap demo: %s, %zu %s, %.2f m voxels, %d levels, prior mean %.3f, backend %s",
                                   r.real ? "HKU MARS lab LiDAR keyframes (Livox Avia; FAST-LIO2 + SC-PGO poses)" : "synthetic room",
                                   r.frames, r.real ? "keyframes" : "scans", opt.voxel_size_m, opt.levels,
                                   double(map.prior_mean()), opt.backend.c_str()));
    }
    std::vector<Vec3> path;
    std::size_t next_report = 0;
    const auto t_map = Clock::now();
    for (std::size_t i = 0; i < r.frames; ++i) {
        const auto t_read = Clock::now();
        sensors::SensorFrame f = r.real ? seq.frame(i) : synthetic[i];
        f.lidar = lidar;  // the model of the options (the data set's by default)
        r.read_s += seconds_since(t_read);
        path.push_back(f.T_world_sensor.t);
        r.total += sensors::integrate_frame(integrator, f);
        if ((i + 1 >= next_report || i + 1 == r.frames) && opt.progress) {
            opt.progress(i + 1, r.frames, r.total, map.num_voxels());
            next_report = i + 1 + std::max<std::size_t>(1, r.frames / 10);
        }
    }
    r.map_s = seconds_since(t_map);
    return path;
}

// Saves the map and draws its slice at the sensor's median height.
void write_outputs(const DemoOptions& opt, const Map& map, const std::vector<Vec3>& path, DemoResult& r) {
    const std::string stem = opt.out_dir + (r.real ? "/hku_map" : "/synthetic_map");
    r.map_file = stem + ".vdb";
    r.slice_png = stem + "_slice.png";
    const auto t_save = Clock::now();
    map.save(r.map_file);
    r.save_s = seconds_since(t_save);
    r.map_file_bytes = file_bytes(r.map_file);
    std::vector<double> origin_z;
    for (const auto& p : path) origin_z.push_back(p.z);
    std::sort(origin_z.begin(), origin_z.end());
    r.slice_z_m = origin_z.empty() ? 0.0 : origin_z[origin_z.size() / 2];
    sensors::SliceOptions so;
    so.z_m = r.slice_z_m;
    so.sensor_path_world = path;
    so.title = std::string("crmap demo, ") +
               (r.real ? "HKU MARS lab LiDAR (" + std::to_string(r.frames) + " keyframes)"
                       : "synthetic room (" + std::to_string(r.frames) + " scans)") +
               ": slice through z = " + printf_string("%.2f", r.slice_z_m) + " m, the median sensor height";
    const sensors::SliceImage slice = sensors::render_slice(map, so);
    sensors::write_png(r.slice_png, slice.image);
    r.slice = slice.layout;
}

// The picture, so that a reader can map a world point to its pixel: x runs from x_range_m[0] at a
// panel's left edge to x_range_m[1] at its right, y from y_range_m[1] at the top to y_range_m[0] at
// the bottom; rectangles are [x, y, width, height] in pixels from the top-left corner.
nlohmann::json slice_json(const std::string& png, const sensors::SliceLayout& sl) {
    const auto rect = [](const sensors::PixelRect& r) { return nlohmann::json::array({r.x, r.y, r.width, r.height}); };
    const auto bar = [&](const sensors::PixelRect& r) { return sl.annotated ? rect(r) : nlohmann::json(nullptr); };  // null: none drawn
    nlohmann::json picture;
    picture["png"] = png;
    picture["width_px"] = sl.width_px;
    picture["height_px"] = sl.height_px;
    picture["annotated"] = sl.annotated;
    picture["note"] = sl.voxels_x == 0 ? "no voxel stored at that height: blank"
                      : sl.annotated   ? "axes in m, tick labels, colour bars, scale bar, titles, sensor path"
                                       : "plain panels: built without OpenCV (imgproc), no axes, colour bars or path";
    picture["layer_z_m"] = sl.z_m;
    picture["pixels_per_voxel"] = sl.pixels_per_voxel;
    picture["voxels"] = {sl.voxels_x, sl.voxels_y};
    picture["x_range_m"] = {sl.x_min_m, sl.x_max_m};
    picture["y_range_m"] = {sl.y_min_m, sl.y_max_m};
    picture["panels"] = {
        {{"quantity", "mean occupancy"}, {"colours", "grey: 0 free = white, 1 occupied = black"},
         {"rect_px", rect(sl.mean_panel)}, {"colorbar_px", bar(sl.mean_colorbar)}, {"range", {0.0, 1.0}}},
        {{"quantity", "std: raw histogram sigma"}, {"colours", "viridis: 0 dark purple, prior sigma yellow"},
         {"rect_px", rect(sl.std_panel)}, {"colorbar_px", bar(sl.std_colorbar)}, {"range", {0.0, sl.std_bar_max}}}};
    picture["sensor_path_points"] = sl.path_points;
    picture["sensor_path_rgb"] = sl.annotated ? nlohmann::json{sl.path_rgb[0], sl.path_rgb[1], sl.path_rgb[2]} : nlohmann::json(nullptr);
    return picture;
}

}  // namespace

DemoResult run_demo(const DemoOptions& opt) {
    const auto t_start = Clock::now();
    // The output folder first (with its parents), so that a folder that cannot be made fails before the
    // mapping, not after it.
    if (opt.out_dir.empty()) throw ConfigError("demo: out_dir is empty (\".\" is the current folder)");
    std::error_code ec;
    std::filesystem::create_directories(opt.out_dir, ec);
    if (ec || !std::filesystem::is_directory(opt.out_dir))
        throw IoError("demo: cannot make the output folder " + opt.out_dir + (ec ? ": " + ec.message() : ": not a folder"));
    DemoResult r;
    r.real = !opt.synthetic && std::filesystem::is_directory(opt.hku_dir, ec);
    r.data = r.real ? opt.hku_dir : "synthetic";
    MapOptions mo;
    mo.voxel_size_m = opt.voxel_size_m;
    mo.levels = opt.levels;
    mo.prior_mean = opt.prior_mean;
    Map map(mo);
    IntegratorOptions io;
    io.backend = backend_from_string(opt.backend);
    Integrator integrator(map, io);
    const std::vector<Vec3> path = map_frames(opt, map, integrator, r);
    write_outputs(opt, map, path, r);
    r.voxels = map.num_voxels();
    r.memory_bytes = map.memory_bytes();
    r.effective_prior_mean = map.prior_mean();
    r.total_s = seconds_since(t_start);
    return r;
}

nlohmann::json to_json(const DemoResult& r, const DemoOptions& opt) {
    const IntegrationStats& t = r.total;
    nlohmann::json j;
    j["data"] = r.data;
    j["frames"] = r.frames;
    j["voxel_size_m"] = opt.voxel_size_m;
    j["levels"] = opt.levels;
    j["prior_mean"] = opt.prior_mean;
    j["effective_prior_mean"] = r.effective_prior_mean;
    j["backend"] = opt.backend;
    j["rays"] = t.rays;
    j["returns"] = t.returns;
    j["no_returns"] = t.no_returns;
    j["points_skipped"] = t.points_skipped;
    j["voxel_updates"] = t.voxel_updates;
    j["updates_skipped"] = t.updates_skipped;
    j["voxels"] = r.voxels;
    j["memory_bytes"] = r.memory_bytes;
    j["integration_s"] = t.seconds;
    j["rays_per_s"] = double(t.rays) / t.seconds;
    j["map_file"] = r.map_file;
    j["map_file_bytes"] = r.map_file_bytes;
    j["slice_png"] = r.slice_png;
    j["slice_z_m"] = r.slice_z_m;
    j["slice"] = slice_json(r.slice_png, r.slice);
    j["total_s"] = r.total_s;
    return j;
}

}  // namespace bench
}  // namespace crmap
