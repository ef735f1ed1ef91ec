#include "demo.h"

#include <cstdio>
#include <memory>
#include <nlohmann/json.hpp>
#include <string>

#include "crmap/bench/demo.h"
#include "crmap/errors.h"

namespace crmap_cli {

namespace {

struct DemoCommand {
    crmap::bench::DemoOptions options;
    std::string data_dir;  // holds lidar3d_hku1/; empty: $CRMAP_DATA, else ../shared/data
};

void print_summary(const crmap::bench::DemoResult& r) {
    const crmap::IntegrationStats& t = r.total;
    const crmap::sensors::SliceLayout& sl = r.slice;
    std::printf("\nsummary\n");
    std::printf("  data         %s\n", r.real ? r.data.c_str() : "built-in synthetic room (sensors::Scene::box_room_with_pillar)");
    std::printf("  rays         %s (%s returns, %s no-returns, %s points skipped)\n", grouped(t.rays).c_str(),
                grouped(t.returns).c_str(), grouped(t.no_returns).c_str(), grouped(t.points_skipped).c_str());
    std::printf("  voxels       %s stored, %s (%.0f B per voxel)\n", grouped(r.voxels).c_str(), human_bytes(double(r.memory_bytes)).c_str(),
                r.voxels > 0 ? double(r.memory_bytes) / double(r.voxels) : 0.0);
    std::printf("  integration  %.2f s, %.0f rays/s, %.2f M voxel updates/s (%s updates skipped)\n", t.seconds,
                double(t.rays) / t.seconds, double(t.voxel_updates) / t.seconds / 1e6, grouped(t.updates_skipped).c_str());
    std::printf("  reading      %.2f s; mapping loop %.2f s; saving %.2f s\n", r.read_s, r.map_s, r.save_s);
    std::printf("  map file     %s (%s)\n", r.map_file.c_str(), human_bytes(double(r.map_file_bytes)).c_str());
    std::printf("  slice        %s (%d x %d px, layer z = %.2f m, %d px per voxel: mean occupancy left, std (raw histogram sigma) right)\n",
                r.slice_png.c_str(), sl.width_px, sl.height_px, sl.z_m, sl.pixels_per_voxel);
    if (sl.voxels_x == 0)
        std::printf("               no voxel is stored at that height: the picture is blank\n");
    else if (sl.annotated)
        std::printf("               axes in m, colour bars, scale bar and the sensor path of %zu positions drawn over both panels\n",
                    sl.path_points);
    else
        std::printf("               plain panels only: this build has no OpenCV (imgproc) for axes, colour bars and the sensor path\n");
    std::printf("  total        %.2f s\n", r.total_s);
}

int run_demo(DemoCommand& cmd) {
    crmap::bench::DemoOptions& o = cmd.options;
    o.hku_dir = resolve_data_dir(cmd.data_dir) + "/lidar3d_hku1";
    // A folder named with --data that holds no data is a mistake to report; only the default falls back.
    if (!o.synthetic && !cmd.data_dir.empty() && !is_dir(o.hku_dir))
        throw crmap::ConfigError("crmap demo: --data " + cmd.data_dir + " holds no lidar3d_hku1/ folder (--synthetic maps the built-in room)");
    if (!o.synthetic && !is_dir(o.hku_dir))
        std::printf("crmap demo: no real data at %s (set CRMAP_DATA or --data to the folder holding lidar3d_hku1/);\n"
                    "            mapping the built-in synthetic room instead.\n",
                    o.hku_dir.c_str());
    o.announce = [](const std::string& line) {
        std::printf("%s\n", line.c_str());
        std::fflush(stdout);
    };
    o.progress = [](std::size_t done, std::size_t frames, const crmap::IntegrationStats& s, std::size_t voxels) {
        std::printf("  [%4zu/%zu] %3.0f%%  rays %-11s voxels %-11s %7.0f rays/s\n", done, frames, 100.0 * double(done) / double(frames),
                    grouped(s.rays).c_str(), grouped(voxels).c_str(), double(s.rays) / s.seconds);
        std::fflush(stdout);
    };
    const crmap::bench::DemoResult r = crmap::bench::run_demo(o);
    print_summary(r);
    write_file_atomic(o.out_dir + "/summary.json", crmap::bench::to_json(r, o).dump(2) + "\n");
    return 0;
}

}  // namespace

Command add_demo_command(CLI::App& app) {
    auto cmd = std::make_shared<DemoCommand>();
    crmap::bench::DemoOptions& o = cmd->options;
    CLI::App* sub = app.add_subcommand("demo", "Map the real HKU LiDAR keyframes; write a .vdb map, a PNG slice and a summary");
    sub->add_option("--data", cmd->data_dir, "Folder holding lidar3d_hku1/ (default: $CRMAP_DATA, else ../shared/data)");
    sub->add_option("--out", o.out_dir, "Output folder")->capture_default_str();
    sub->add_option("--voxel-size", o.voxel_size_m, "Voxel edge length (m)")->capture_default_str();
    sub->add_option("--levels", o.levels, "Occupancy levels per voxel")->capture_default_str();
    sub->add_option("--prior-mean", o.prior_mean, "Prior mean occupancy (0: from the mean free path of MapOptions; 0.5: uniform prior)")->capture_default_str();
    sub->add_option("--sigma", o.sigma_m, "LiDAR range noise sigma (m)")->capture_default_str();
    sub->add_option("--max-range", o.max_range_m, "LiDAR maximum range (m)")->capture_default_str();
    sub->add_option("--spurious-rate", o.spurious_rate, "Share of spurious returns")->capture_default_str();
    sub->add_option("--keyframes", o.max_keyframes, "Map only the first N keyframes (0: all)")->capture_default_str()->check(kCount);
    sub->add_option("--backend", o.backend, "Integration backend")->capture_default_str();
    sub->add_flag("--synthetic", o.synthetic, "Map the built-in synthetic room even if real data is present");
    return {sub, [cmd] { return run_demo(*cmd); }};
}

}  // namespace crmap_cli
