// crmap: the command-line tool. Parses arguments, calls the library, prints; errors become a message
// and a non-zero exit code.
#include <CLI/CLI.hpp>

#include <cmath>
#include <cstdio>

#include "crmap/errors.h"
#include "crmap/map.h"
#include "bench.h"
#include "demo.h"
#include "eval_cmd.h"
#include "exchange_cmd.h"
#include "export.h"
#include "experiments.h"
#include "map_cmd.h"
#include "relay_cmd.h"

namespace {

int run_info(const std::string& path) {
    const crmap::Map map = crmap::Map::load(path);
    const auto& o = map.options();
    std::size_t occupied = 0, free_ = 0;
    map.for_each_voxel([&](const crmap::VoxelView& v) {
        const auto s = map.classify(v.belief, v.std, o.state);
        occupied += s == crmap::VoxelState::Occupied;
        free_ += s == crmap::VoxelState::Free;
    });
    std::printf("%s\n  voxel size   %.4g m\n  levels       %d\n  prior        mean %.4g (strength %.4g), std %.4f\n"
                "  voxels       %zu stored: %zu occupied, %zu free, %zu unknown\n  memory       %zu bytes\n",
                path.c_str(), o.voxel_size_m, o.levels, o.prior_mean, o.prior_strength, double(map.prior_std()),
                map.num_voxels(), occupied, free_, map.num_voxels() - occupied - free_, map.memory_bytes());
    return 0;
}

// Counts (frames, repeats, bytes, seeds) are never negative. CLI11 2.1 converts "-3" into an unsigned
// option by wrapping it to 2^64 - 3 and lets a negative int through, so the text is checked first.
const CLI::Validator kCount(
    [](std::string& value) -> std::string {
        const auto first = value.find_first_not_of(" \t");
        if (first != std::string::npos && value[first] == '-') return "must not be negative, got " + value;
        return {};
    },
    ">= 0");

}  // namespace

int main(int argc, char** argv) {
    CLI::App app{"crmap: confidence-rich 3D mapping"};
    app.require_subcommand(1);

    crmap_cli::DemoOptions demo;
    auto* demo_cmd = app.add_subcommand("demo", "Map the real HKU LiDAR keyframes; write a .vdb map, a PNG slice and a summary");
    demo_cmd->add_option("--data", demo.data_dir, "Folder holding lidar3d_hku1/ (default: $CRMAP_DATA, else ../shared/data)");
    demo_cmd->add_option("--out", demo.out_dir, "Output folder")->capture_default_str();
    demo_cmd->add_option("--voxel-size", demo.voxel_size_m, "Voxel edge length (m)")->capture_default_str();
    demo_cmd->add_option("--levels", demo.levels, "Occupancy levels per voxel")->capture_default_str();
    demo_cmd->add_option("--prior-mean", demo.prior_mean, "Prior mean occupancy (0: from the mean free path of MapOptions; 0.5: uniform prior)")->capture_default_str();
    demo_cmd->add_option("--sigma", demo.sigma_m, "LiDAR range noise sigma (m)")->capture_default_str();
    demo_cmd->add_option("--max-range", demo.max_range_m, "LiDAR maximum range (m)")->capture_default_str();
    demo_cmd->add_option("--spurious-rate", demo.spurious_rate, "Share of spurious returns")->capture_default_str();
    demo_cmd->add_option("--keyframes", demo.max_keyframes, "Map only the first N keyframes (0: all)")->capture_default_str()->check(kCount);
    demo_cmd->add_option("--backend", demo.backend, "Integration backend")->capture_default_str();
    demo_cmd->add_flag("--synthetic", demo.synthetic, "Map the built-in synthetic room even if real data is present");

    std::string info_path;
    auto* info_cmd = app.add_subcommand("info", "Print what a saved map holds");
    info_cmd->add_option("map", info_path, "A .vdb map written by crmap")->required();

    crmap_cli::BenchOptions bench;
    auto* bench_cmd = app.add_subcommand("bench", "Throughput of every backend against OctoMap on the HKU keyframes");
    bench_cmd->add_option("--data", bench.data_dir, "Folder holding lidar3d_hku1/ (default: $CRMAP_DATA, else ../shared/data)");
    bench_cmd->add_option("--voxel-sizes", bench.voxel_sizes_m, "Voxel sizes (m)")->capture_default_str();
    bench_cmd->add_option("--backends", bench.backends, "sequential, cpu, opencl, octomap")->capture_default_str();
    bench_cmd->add_option("--keyframes", bench.keyframes, "Use the first N keyframes (0: all)")->capture_default_str()->check(kCount);
    bench_cmd->add_option("--storages", bench.storages, "Belief storage of the CRM runs: float32, float16, log8")->capture_default_str();
    bench_cmd->add_option("--tolerances", bench.compact_tolerances, "Lean-tier tolerances of the CRM runs (0: exact CRM)")->capture_default_str();
    bench_cmd->add_option("--repeats", bench.repeats, "Runs of each configuration; speeds are medians (storages rotated)")->capture_default_str()->check(kCount);
    bench_cmd->add_option("--max-range", bench.max_range_m, "Maximum range (m)")->capture_default_str();
    bench_cmd->add_option("--prior-mean", bench.prior_mean, "Prior mean occupancy of the CRM maps (0: from the mean free path)")->capture_default_str();
    bench_cmd->add_option("--max-rays-per-batch", bench.max_rays_per_batch, "Rays per batch (0: default)")->capture_default_str()->check(kCount);
    bench_cmd->add_option("--json", bench.json_path, "Write the results as JSON here");
    bench_cmd->add_option("--markdown", bench.markdown_path, "Write the results table as markdown here");

    crmap_cli::DivergenceOptions div;
    auto* div_cmd = app.add_subcommand("divergence", "How far batched CRM drifts from sequential CRM on the HKU keyframes");
    div_cmd->add_option("--data", div.data_dir, "Folder holding lidar3d_hku1/");
    div_cmd->add_option("--voxel-size", div.voxel_size_m, "Voxel size (m)")->capture_default_str();
    div_cmd->add_option("--keyframes", div.keyframes, "Use the first N keyframes (0: all)")->capture_default_str()->check(kCount);
    div_cmd->add_option("--batches", div.batches, "Rays per batch to compare (0: a whole keyframe)")->capture_default_str()->check(kCount);
    div_cmd->add_option("--prior-mean", div.prior_mean, "Prior mean occupancy (0: from the mean free path)")->capture_default_str();
    div_cmd->add_option("--json", div.json_path, "Write the results as JSON here");

    crmap_cli::MapCommandOptions mapc;
    auto* map_cmd = app.add_subcommand("map", "Map any supported input (--format) and write a .vdb (or .bt)");
    map_cmd->add_option("--format", mapc.format, "hku, pcd, xyz, ply, graph, carmen, tum, middlebury, bt");
    map_cmd->add_option("inputs", mapc.inputs, "Input files or folders");
    map_cmd->add_option("--config", mapc.config_path, "JSON settings (see --print-config for every default)");
    map_cmd->add_option("--out", mapc.out_path, "Output map: .vdb, or .bt for an OctoMap tree");
    map_cmd->add_flag("--print-config", mapc.print_config, "Print the default settings and exit");
    map_cmd->add_flag("--allow-empty", mapc.allow_empty,
                      "Write the map even if an input gives no rays (by default that is an error naming the input)");

    crmap_cli::ExportCommandOptions xp;
    auto* export_cmd = app.add_subcommand("export", "Write a saved map as a PLY coloured by mean or std and/or a PCD (needs PCL)");
    export_cmd->add_option("map", xp.map_path, "A .vdb map written by crmap")->required();
    export_cmd->add_option("--ply", xp.ply_path, "PLY output: x y z, red green blue (viridis), mean, std, state");
    export_cmd->add_option("--pcd", xp.pcd_path, "PCD output: x y z mean std state");
    export_cmd->add_option("--color", xp.color, "PLY colour: mean (0..1) or std (0..the prior's std)")->capture_default_str();
    export_cmd->add_option("--voxels", xp.voxels, "all stored voxels, or known (free or occupied) only")->capture_default_str();

    const auto run_experiment_command = crmap_cli::add_experiment_command(app);

    const auto run_eval_command = crmap_cli::add_eval_command(app, kCount);

    crmap_cli::ExchangeSimOptions xs;
    auto* xs_cmd = app.add_subcommand("exchange-sim", "K robots share map deltas over simulated lossy links (CARMEN logs, HKU keyframes)");
    xs_cmd->add_option("--data", xs.data, "intel, fr079, hku (3-D keyframes; voxel mode only) or a CARMEN log path")->capture_default_str();
    xs_cmd->add_option("--data-dir", xs.data_dir, "Folder holding laser2d_carmen/ and lidar3d_hku1/ (default: $CRMAP_DATA, else ../shared/data)");
    xs_cmd->add_option("--robots", xs.robots, "Virtual robots (time segments of the log)")->capture_default_str()->check(kCount);
    xs_cmd->add_option("--payload-bytes", xs.payload_bytes, "Packet size, tag included (56, 250, 1344; 0: one message)")->capture_default_str()->check(kCount);
    xs_cmd->add_option("--rate-hz", xs.rate_hz, "Packets per second per robot")->capture_default_str();
    xs_cmd->add_option("--loss", xs.loss, "Loss probability per copy and receiver")->capture_default_str();
    xs_cmd->add_option("--repeats", xs.repeats, "Copies the radio sends of each packet")->capture_default_str()->check(kCount);
    xs_cmd->add_option("--duplicate", xs.duplicate, "Probability of an extra delivery (relays)")->capture_default_str();
    xs_cmd->add_option("--max-delay", xs.max_delay_s, "Largest random delay (s): reordering")->capture_default_str();
    xs_cmd->add_option("--code-bits", xs.code_bits, "Bits per factor code (4..12)")->capture_default_str()->check(kCount);
    xs_cmd->add_option("--tag-bytes", xs.tag_bytes, "MAC tag bytes (4..32)")->capture_default_str()->check(kCount);
    xs_cmd->add_option("--voxel-size", xs.voxel_size_m, "Voxel size (m)")->capture_default_str();
    xs_cmd->add_option("--every", xs.every, "Use every n-th scan")->capture_default_str()->check(kCount);
    xs_cmd->add_option("--max-scans", xs.max_scans, "Use at most this many scans (0: all)")->capture_default_str()->check(kCount);
    xs_cmd->add_option("--drain", xs.drain_s, "Keep sending this long after the last scan (s)")->capture_default_str();
    xs_cmd->add_option("--seed", xs.seed, "Link fault seed")->capture_default_str()->check(kCount);
    xs_cmd->add_flag("!--no-forge", xs.forge, "Do not inject forged and corrupted packets");
    xs_cmd->add_option("--mode", xs.mode, "voxel, scan or auto (per scan, the smaller; a scan packet must fit the payload)")
        ->capture_default_str();
    xs_cmd->add_flag("--json", xs.json, "Print one JSON object");
    xs_cmd->add_flag("--table", xs.table, "Print message sizes per scan: CellList, BoundingBox, BestGrid, PoseGraph and ours");

    crmap_cli::RelayCommandOptions relay;
    auto* relay_cmd = app.add_subcommand("exchange-relay", "Forward UDP map deltas through the faults of a radio link (tests across processes)");
    relay_cmd->add_option("--listen", relay.listen, "HOST:PORT to listen on (port 0: any free port, printed first)")->capture_default_str();
    relay_cmd->add_option("--to", relay.to, "HOST:PORT to forward to (repeatable; each with its own faults)")->required();
    relay_cmd->add_option("--loss", relay.loss, "Loss probability per copy")->capture_default_str();
    relay_cmd->add_option("--burst-enter", relay.burst_enter, "Probability per copy of entering a burst (Gilbert-Elliott)")->capture_default_str();
    relay_cmd->add_option("--burst-exit", relay.burst_exit, "Probability per copy of leaving a burst")->capture_default_str();
    relay_cmd->add_option("--repeats", relay.repeats, "Copies forwarded of each datagram")->capture_default_str()->check(kCount);
    relay_cmd->add_option("--duplicate", relay.duplicate, "Probability of an extra delivery")->capture_default_str();
    relay_cmd->add_option("--max-delay", relay.max_delay_s, "Largest random delay (s): reordering")->capture_default_str();
    relay_cmd->add_option("--rate", relay.rate_bytes_per_s, "Bytes per second per destination (0: unlimited)")->capture_default_str();
    relay_cmd->add_option("--seed", relay.seed, "Fault seed")->capture_default_str()->check(kCount);
    relay_cmd->add_flag("--broadcast", relay.broadcast, "Allow broadcast destinations");
    relay_cmd->add_option("--idle-exit", relay.idle_exit_s, "Exit once idle this long after the first datagram (s; 0: never)")->capture_default_str();
    relay_cmd->add_option("--max-time", relay.max_time_s, "Exit after this long (s; 0: never)")->capture_default_str();
    relay_cmd->add_option("--max-queue-packets", relay.max_queue_packets,
                          "Copies held back by delays per destination, at most (more are dropped and counted)")
        ->capture_default_str();
    relay_cmd->add_option("--max-queue-bytes", relay.max_queue_bytes, "Bytes held back by delays per destination, at most")
        ->capture_default_str();

    CLI11_PARSE(app, argc, argv);
    try {
        if (*demo_cmd) return crmap_cli::run_demo(demo);
        if (*info_cmd) return run_info(info_path);
        if (*bench_cmd) return crmap_cli::run_bench(bench);
        if (*div_cmd) return crmap_cli::run_divergence(div);
        if (const auto rc = run_experiment_command()) return *rc;
        if (*map_cmd) return crmap_cli::run_map_command(mapc);
        if (*export_cmd) return crmap_cli::run_export(xp);
        if (const auto rc = run_eval_command()) return *rc;
        if (*xs_cmd) return crmap_cli::run_exchange_sim(xs);
        if (*relay_cmd) return crmap_cli::run_exchange_relay(relay);
    } catch (const crmap::Error& e) {
        std::fprintf(stderr, "crmap: %s\n", e.what());
        return 1;
    } catch (const std::exception& e) {
        std::fprintf(stderr, "crmap: unexpected error: %s\n", e.what());
        return 2;
    }
    return 0;
}
