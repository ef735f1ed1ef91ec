// crmap exchange-sim: parses its options, runs the simulation (or builds the message-size table) and
// prints the result as text or as one JSON object.
#include "exchange_cmd.h"

#include <CLI/CLI.hpp>
#include <nlohmann/json.hpp>

#include <cstdio>
#include <memory>

#include "common.h"
#include "crmap/bench/exchange_sim.h"

namespace crmap_cli {
namespace {

namespace bench = crmap::bench;

struct ExchangeSimCommand {
    bench::ExchangeSimOptions sim;
    bool json = false;
    bool table = false;  ///< print the message-size table (exchange.md formats) instead
};

void print_table(const bench::MessageSizeTable& t) {
    const double k = double(t.scans), updates = double(t.voxel_updates);
    auto row = [&](const char* name, double bytes) {
        std::printf("| %s | %s | %.0f | %.3f |\n", name, human_bytes(bytes).c_str(), bytes / k, bytes / updates);
    };
    std::printf("%s: %zu scans at %.2g m, %.0f voxel updates (%d-bit codes, %zu-byte tags)\n\n", t.log.c_str(), t.scans,
                t.voxel_size_m, updates, t.code_bits, t.tag_bytes);
    std::printf("| format | total | average bytes per scan | bytes per voxel update |\n|---|---|---|---|\n");
    row("CellList (12 B per changed cell)", t.cell_list);
    row("BoundingBox (4 B per box cell + 16 B)", t.bounding_box);
    row("BestGrid (the smaller)", t.best_grid);
    row("PoseGraph (4 B per beam + 12 B)", t.pose_graph);
    row("crmap voxel mode, 56 B packets", t.voxel_mode_56);
    row("crmap voxel mode, 250 B packets", t.voxel_mode_250);
    row("crmap voxel mode, 1344 B packets", t.voxel_mode_1344);
    row("crmap voxel mode, one message per scan", t.voxel_mode_unbounded);
    row("crmap scan mode (scan + pose, one packet)", t.scan_mode);
    std::printf("\nScan mode is smaller than 56 B voxel packets for %zu of %zu scans.\n",
                t.scans_where_scan_mode_is_smaller_than_56B_voxel_mode, t.scans);
}

void print_sim_report(const bench::ExchangeSimResult& r) {
    const bench::ExchangeSimOptions& o = r.options;
    std::printf("%s: %zu scans, %d robots, %zu-byte packets at %.3g Hz, loss %.0f %% per copy, %d copies, %d-bit codes, "
                "%s mode (%zu scans sent as scans)\n\n",
                o.data.c_str(), r.scans, o.robots, o.payload_bytes, o.rate_hz, 100.0 * o.loss, o.repeats, o.code_bits,
                o.mode.c_str(), r.scans_sent_as_scans);
    std::printf("| robot | scans | bytes sent | bytes per voxel update (all / sent) | packets applied / received | duplicates dropped | "
                "rejected | unsent factors | MAE vs joint | ray consistency |\n|---|---|---|---|---|---|---|---|---|---|\n");
    for (const auto& pr : r.per_robot)
        std::printf("| %d | %zu | %s | %.3f / %.3f | %zu / %zu | %zu | %zu | %zu | %.4f | %.3f |\n", pr.robot, pr.scans,
                    human_bytes(double(pr.bytes_sent)).c_str(), pr.bytes_per_voxel_update, pr.bytes_per_sent_update,
                    pr.packets_applied, pr.packets_received, pr.duplicates_dropped, pr.rejected_bad_tag + pr.rejected_malformed,
                    pr.factors_unsent, pr.mae_vs_joint, pr.ray_consistency_all_scans);
    std::printf("\njoint map ray consistency %.3f; packets applied %.2f %% of those offered; duplicate applications %zu; "
                "forged/corrupted sent %zu, rejected %zu, applied %zu; simulated %.0f s in %.0f s\n",
                r.ray_consistency_joint, 100.0 * r.packets_applied_fraction, r.duplicate_applications,
                r.forged_or_corrupted_sent, r.packets_rejected, r.forged_applied, r.simulated_s, r.wall_s);
}

int run(ExchangeSimCommand cmd) {
    cmd.sim.data_dir = resolve_data_dir(cmd.sim.data_dir);
    if (cmd.table) {
        const auto t = bench::message_size_table(cmd.sim);
        if (cmd.json)
            std::printf("%s\n", bench::to_json(t).dump().c_str());
        else
            print_table(t);
        return 0;
    }
    const auto r = bench::run_exchange_sim(cmd.sim);
    if (cmd.json)
        std::printf("%s\n", bench::to_json(r).dump().c_str());
    else
        print_sim_report(r);
    return 0;
}

}  // namespace

Command add_exchange_sim_command(CLI::App& app) {
    auto cmd = std::make_shared<ExchangeSimCommand>();
    bench::ExchangeSimOptions& xs = cmd->sim;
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
    xs_cmd->add_flag("--json", cmd->json, "Print one JSON object");
    xs_cmd->add_flag("--table", cmd->table, "Print message sizes per scan: CellList, BoundingBox, BestGrid, PoseGraph and ours");
    return {xs_cmd, [cmd] { return run(*cmd); }};
}

}  // namespace crmap_cli
