#include "demo.h"

#include <sys/stat.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <memory>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "crmap/integrator.h"
#include "crmap/map.h"
#include "crmap/sensors/hku.h"
#include "crmap/sensors/lidar.h"
#include "crmap/sensors/scene.h"
#include "crmap/sensors/slice_image.h"
#include "common.h"

namespace crmap_cli {

namespace {

// The synthetic fallback: the analytic room, scanned from a loop of 40 poses.
std::vector<crmap::sensors::SensorFrame> synthetic_frames(const crmap::sensors::LidarModel& model) {
    const auto scene = crmap::sensors::Scene::box_room_with_pillar();
    crmap::sensors::SimulatedLidar lidar;
    lidar.rays_azimuth = 720;
    lidar.rays_elevation = 32;
    lidar.elevation_min_rad = -0.7;
    lidar.elevation_max_rad = 0.7;
    std::vector<crmap::sensors::SensorFrame> frames;
    for (int k = 0; k < 40; ++k) {
        const double a = 6.283185307179586 * k / 40.0;
        const crmap::Vec3 origin{-0.5 + 3.0 * std::cos(a), 2.5 * std::sin(a), 1.2};
        const auto pts = lidar.scan(scene, origin, std::uint64_t(k));
        frames.push_back(crmap::sensors::points_frame(std::vector<double>(pts.begin(), pts.end()), origin, model, "synthetic room"));
        frames.back().time_s = double(k);
    }
    return frames;
}

// What the mapping did, for the outputs and the summary.
struct DemoRun {
    bool real = false;
    std::string hku_dir;
    std::size_t frames = 0;
    crmap::IntegrationStats total;
    double read_s = 0.0, map_s = 0.0, save_s = 0.0;
    std::vector<crmap::Vec3> sensor_path;  // the origins integrated, in order: drawn over the slice
    std::string stem;                      // <out>/hku_map or <out>/synthetic_map
    double slice_z = 0.0;
    crmap::sensors::SliceLayout slice;
};

crmap::sensors::LidarModel demo_lidar(const DemoOptions& opt) {
    crmap::sensors::LidarModel lidar;
    lidar.sigma_m = opt.sigma_m;
    lidar.max_range_m = opt.max_range_m;
    lidar.spurious_rate = opt.spurious_rate;
    lidar.validate();
    return lidar;
}

// Integrates the frames (the keyframes, else the synthetic scans), printing progress every tenth.
void map_frames(const DemoOptions& opt, crmap::Map& map, crmap::Integrator& integrator, DemoRun& run) {
    const crmap::sensors::LidarModel lidar = demo_lidar(opt);
    crmap::sensors::HkuSequence seq;
    std::vector<crmap::sensors::SensorFrame> synthetic;
    if (run.real)
        seq = crmap::sensors::HkuSequence::open(run.hku_dir);
    else
        synthetic = synthetic_frames(lidar);
    run.frames = run.real ? seq.size() : synthetic.size();
    if (opt.max_keyframes > 0) run.frames = std::min(run.frames, std::size_t(opt.max_keyframes));
    if (!integrator.fallback_reason().empty())
        std::printf("crmap demo: backend auto uses cpu: %s\n", integrator.fallback_reason().c_str());
    std::printf("crmap demo: %s, %zu %s, %.2f m voxels, %d levels, prior mean %.3f, backend %s\n",
                run.real ? "HKU MARS lab LiDAR keyframes (Livox Avia; FAST-LIO2 + SC-PGO poses)" : "synthetic room",
                run.frames, run.real ? "keyframes" : "scans", opt.voxel_size_m, opt.levels, double(map.prior_mean()),
                opt.backend.c_str());
    std::fflush(stdout);
    std::size_t next_report = 0;
    const auto t_map = Clock::now();
    for (std::size_t i = 0; i < run.frames; ++i) {
        const auto t_read = Clock::now();
        crmap::sensors::SensorFrame f = run.real ? seq.frame(i) : synthetic[i];
        f.lidar = lidar;  // the model of the options (the data set's by default)
        run.read_s += seconds_since(t_read);
        run.sensor_path.push_back(f.T_world_sensor.t);
        run.total += crmap::sensors::integrate_frame(integrator, f);
        if (i + 1 >= next_report || i + 1 == run.frames) {
            std::printf("  [%4zu/%zu] %3.0f%%  rays %-11s voxels %-11s %7.0f rays/s\n", i + 1, run.frames,
                        100.0 * double(i + 1) / double(run.frames), grouped(run.total.rays).c_str(),
                        grouped(map.num_voxels()).c_str(), double(run.total.rays) / run.total.seconds);
            std::fflush(stdout);
            next_report = i + 1 + std::max<std::size_t>(1, run.frames / 10);
        }
    }
    run.map_s = seconds_since(t_map);
}

// Saves the map and draws its slice at the sensor's median height.
void write_outputs(const DemoOptions& opt, const crmap::Map& map, DemoRun& run) {
    ::mkdir(opt.out_dir.c_str(), 0755);
    run.stem = opt.out_dir + (run.real ? "/hku_map" : "/synthetic_map");
    const auto t_save = Clock::now();
    map.save(run.stem + ".vdb");
    run.save_s = seconds_since(t_save);
    std::vector<double> origin_z;
    for (const auto& p : run.sensor_path) origin_z.push_back(p.z);
    std::sort(origin_z.begin(), origin_z.end());
    run.slice_z = origin_z.empty() ? 0.0 : origin_z[origin_z.size() / 2];
    crmap::sensors::SliceOptions so;
    so.z_m = run.slice_z;
    so.sensor_path_world = run.sensor_path;
    so.title = std::string("crmap demo, ") +
               (run.real ? "HKU MARS lab LiDAR (" + std::to_string(run.frames) + " keyframes)"
                         : "synthetic room (" + std::to_string(run.frames) + " scans)") +
               ": slice through z = " + crmap::bench::printf_string("%.2f", run.slice_z) + " m, the median sensor height";
    const crmap::sensors::SliceImage slice = crmap::sensors::render_slice(map, so);
    crmap::sensors::write_png(run.stem + "_slice.png", slice.image);
    run.slice = slice.layout;
}

void print_summary(const crmap::Map& map, const DemoRun& run, double total_s) {
    const crmap::IntegrationStats& t = run.total;
    const crmap::sensors::SliceLayout& sl = run.slice;
    const double voxels = double(map.num_voxels());
    std::printf("\nsummary\n");
    std::printf("  data         %s\n", run.real ? run.hku_dir.c_str() : "built-in synthetic room (sensors::Scene::box_room_with_pillar)");
    std::printf("  rays         %s (%s returns, %s no-returns, %s points skipped)\n", grouped(t.rays).c_str(),
                grouped(t.returns).c_str(), grouped(t.no_returns).c_str(), grouped(t.points_skipped).c_str());
    std::printf("  voxels       %s stored, %s (%.0f B per voxel)\n", grouped(map.num_voxels()).c_str(),
                human_bytes(double(map.memory_bytes())).c_str(), voxels > 0 ? double(map.memory_bytes()) / voxels : 0.0);
    std::printf("  integration  %.2f s, %.0f rays/s, %.2f M voxel updates/s (%s updates skipped)\n", t.seconds,
                double(t.rays) / t.seconds, double(t.voxel_updates) / t.seconds / 1e6, grouped(t.updates_skipped).c_str());
    std::printf("  reading      %.2f s; mapping loop %.2f s; saving %.2f s\n", run.read_s, run.map_s, run.save_s);
    std::printf("  map file     %s (%s)\n", (run.stem + ".vdb").c_str(), human_bytes(double(file_size(run.stem + ".vdb"))).c_str());
    std::printf("  slice        %s (%d x %d px, layer z = %.2f m, %d px per voxel: mean occupancy left, std (raw histogram sigma) right)\n",
                (run.stem + "_slice.png").c_str(), sl.width_px, sl.height_px, sl.z_m, sl.pixels_per_voxel);
    if (sl.voxels_x == 0)
        std::printf("               no voxel is stored at that height: the picture is blank\n");
    else if (sl.annotated)
        std::printf("               axes in m, colour bars, scale bar and the sensor path of %zu positions drawn over both panels\n",
                    sl.path_points);
    else
        std::printf("               plain panels only: this build has no OpenCV (imgproc) for axes, colour bars and the sensor path\n");
    std::printf("  total        %.2f s\n", total_s);
}

// The picture, so that a reader can map a world point to its pixel: x runs from x_range_m[0] at a
// panel's left edge to x_range_m[1] at its right, y from y_range_m[1] at the top to y_range_m[0] at
// the bottom; rectangles are [x, y, width, height] in pixels from the top-left corner.
nlohmann::json slice_json(const std::string& png, const crmap::sensors::SliceLayout& sl) {
    const auto rect = [](const crmap::sensors::PixelRect& r) { return nlohmann::json::array({r.x, r.y, r.width, r.height}); };
    const auto bar = [&](const crmap::sensors::PixelRect& r) { return sl.annotated ? rect(r) : nlohmann::json(nullptr); };  // null: none drawn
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

nlohmann::json summary_json(const DemoOptions& opt, const crmap::Map& map, const DemoRun& run, double total_s) {
    const crmap::IntegrationStats& t = run.total;
    nlohmann::json j;
    j["data"] = run.real ? run.hku_dir : "synthetic";
    j["frames"] = run.frames;
    j["voxel_size_m"] = opt.voxel_size_m;
    j["levels"] = opt.levels;
    j["prior_mean"] = opt.prior_mean;
    j["effective_prior_mean"] = map.prior_mean();
    j["backend"] = opt.backend;
    j["rays"] = t.rays;
    j["returns"] = t.returns;
    j["no_returns"] = t.no_returns;
    j["points_skipped"] = t.points_skipped;
    j["voxel_updates"] = t.voxel_updates;
    j["updates_skipped"] = t.updates_skipped;
    j["voxels"] = map.num_voxels();
    j["memory_bytes"] = map.memory_bytes();
    j["integration_s"] = t.seconds;
    j["rays_per_s"] = double(t.rays) / t.seconds;
    j["map_file"] = run.stem + ".vdb";
    j["map_file_bytes"] = file_size(run.stem + ".vdb");
    j["slice_png"] = run.stem + "_slice.png";
    j["slice_z_m"] = run.slice_z;
    j["slice"] = slice_json(run.stem + "_slice.png", run.slice);
    j["total_s"] = total_s;
    return j;
}

}  // namespace

int run_demo(const DemoOptions& opt) {
    const auto t_start = Clock::now();
    DemoRun run;
    run.hku_dir = resolve_data_dir(opt.data_dir) + "/lidar3d_hku1";
    run.real = !opt.synthetic && is_dir(run.hku_dir);
    if (!opt.synthetic && !run.real)
        std::printf("crmap demo: no real data at %s (set CRMAP_DATA or --data to the folder holding lidar3d_hku1/);\n"
                    "            mapping the built-in synthetic room instead.\n",
                    run.hku_dir.c_str());
    crmap::MapOptions mo;
    mo.voxel_size_m = opt.voxel_size_m;
    mo.levels = opt.levels;
    mo.prior_mean = opt.prior_mean;
    crmap::Map map(mo);
    crmap::IntegratorOptions io;
    io.backend = crmap::backend_from_string(opt.backend);
    crmap::Integrator integrator(map, io);
    map_frames(opt, map, integrator, run);
    write_outputs(opt, map, run);
    print_summary(map, run, seconds_since(t_start));
    write_file_atomic(opt.out_dir + "/summary.json", summary_json(opt, map, run, seconds_since(t_start)).dump(2) + "\n");
    return 0;
}

Command add_demo_command(CLI::App& app) {
    auto opt = std::make_shared<DemoOptions>();
    auto& o = *opt;
    CLI::App* cmd = app.add_subcommand("demo", "Map the real HKU LiDAR keyframes; write a .vdb map, a PNG slice and a summary");
    cmd->add_option("--data", o.data_dir, "Folder holding lidar3d_hku1/ (default: $CRMAP_DATA, else ../shared/data)");
    cmd->add_option("--out", o.out_dir, "Output folder")->capture_default_str();
    cmd->add_option("--voxel-size", o.voxel_size_m, "Voxel edge length (m)")->capture_default_str();
    cmd->add_option("--levels", o.levels, "Occupancy levels per voxel")->capture_default_str();
    cmd->add_option("--prior-mean", o.prior_mean, "Prior mean occupancy (0: from the mean free path of MapOptions; 0.5: uniform prior)")->capture_default_str();
    cmd->add_option("--sigma", o.sigma_m, "LiDAR range noise sigma (m)")->capture_default_str();
    cmd->add_option("--max-range", o.max_range_m, "LiDAR maximum range (m)")->capture_default_str();
    cmd->add_option("--spurious-rate", o.spurious_rate, "Share of spurious returns")->capture_default_str();
    cmd->add_option("--keyframes", o.max_keyframes, "Map only the first N keyframes (0: all)")->capture_default_str()->check(kCount);
    cmd->add_option("--backend", o.backend, "Integration backend")->capture_default_str();
    cmd->add_flag("--synthetic", o.synthetic, "Map the built-in synthetic room even if real data is present");
    return {cmd, [opt] { return run_demo(*opt); }};
}

}  // namespace crmap_cli
