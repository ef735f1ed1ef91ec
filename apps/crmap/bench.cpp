#include "bench.h"

#include <CLI/CLI.hpp>

#include <cstdio>
#include <memory>
#include <nlohmann/json.hpp>
#include <string>

#include "common.h"
#include "crmap/bench/census.h"
#include "crmap/bench/divergence.h"
#include "crmap/bench/throughput.h"
#include "crmap/errors.h"

namespace crmap_cli {

namespace {

struct BenchCommandOptions {
    crmap::bench::ThroughputOptions run;
    std::string data_dir;       // holds lidar3d_hku1/; empty: $CRMAP_DATA, else ../shared/data
    std::string json_path;      // "" : none
    std::string markdown_path;  // "" : none
};

struct DivergenceCommandOptions {
    crmap::bench::DivergenceOptions run;
    std::string data_dir;
    std::string json_path;
};

struct CensusCommandOptions {
    crmap::bench::CensusOptions run;
    std::string data_dir;
    std::string json_path;
};

// The HKU sequence the commands measure on; throws IoError naming the folder when it is absent.
std::string hku_dir(const std::string& data_option) {
    const std::string dir = resolve_data_dir(data_option) + "/lidar3d_hku1";
    if (!is_dir(dir)) throw crmap::IoError("no HKU data at " + dir + " (set CRMAP_DATA or --data)");
    return dir;
}

void print_progress(const std::string& text) {
    std::fputs(text.c_str(), stdout);
    std::fflush(stdout);
}

int run_bench(BenchCommandOptions& o) {
    o.run.hku_dir = hku_dir(o.data_dir);
    o.run.progress = print_progress;
    const crmap::bench::ThroughputResult result = crmap::bench::run_throughput(o.run);
    const std::string md = crmap::bench::markdown_table(result);
    std::printf("\n%s", md.c_str());
    if (!o.json_path.empty()) write_file_atomic(o.json_path, crmap::bench::to_json(result).dump(2) + "\n");
    if (!o.markdown_path.empty()) write_file_atomic(o.markdown_path, md);
    return 0;
}

int run_divergence(DivergenceCommandOptions& o) {
    o.run.hku_dir = hku_dir(o.data_dir);
    o.run.progress = print_progress;
    const crmap::bench::DivergenceResult result = crmap::bench::run_divergence(o.run);
    std::printf("\n%zu voxels, sequential %.0f rays/s\n\n%s", result.voxels, result.sequential_rays_per_s,
                crmap::bench::markdown_table(result).c_str());
    if (!o.json_path.empty()) write_file_atomic(o.json_path, crmap::bench::to_json(result).dump(2) + "\n");
    return 0;
}

int run_census(CensusCommandOptions& o) {
    o.run.hku_dir = hku_dir(o.data_dir);
    o.run.progress = print_progress;
    const crmap::bench::CensusResult result = crmap::bench::run_census(o.run);
    std::printf("\n%zu keyframes at %.2f m, %zu voxels, factors classified at tolerance %g\n\n%s", result.keyframes, result.voxel_size_m,
                result.voxels, result.tolerance, crmap::bench::markdown_table(result).c_str());
    if (!o.json_path.empty()) write_file_atomic(o.json_path, crmap::bench::to_json(result).dump(2) + "\n");
    return 0;
}

CLI::App* add_bench(CLI::App& app, BenchCommandOptions& o) {
    auto* cmd = app.add_subcommand("bench", "Throughput of every backend against OctoMap on the HKU keyframes");
    cmd->add_option("--data", o.data_dir, "Folder holding lidar3d_hku1/ (default: $CRMAP_DATA, else ../shared/data)");
    cmd->add_option("--voxel-sizes", o.run.voxel_sizes_m, "Voxel sizes (m)")->capture_default_str();
    cmd->add_option("--backends", o.run.backends, "sequential, cpu, opencl, octomap")->capture_default_str();
    cmd->add_option("--keyframes", o.run.keyframes, "Use the first N keyframes (0: all)")->capture_default_str()->check(kCount);
    cmd->add_option("--storages", o.run.storages, "Belief storage of the CRM runs: float32, float16, log8")->capture_default_str();
    cmd->add_option("--tolerances", o.run.compact_tolerances, "Lean-tier tolerances of the CRM runs (0: exact CRM)")->capture_default_str();
    cmd->add_option("--repeats", o.run.repeats, "Runs of each configuration; speeds are medians (storages rotated)")
        ->capture_default_str()
        ->check(kCount);
    cmd->add_option("--max-range", o.run.max_range_m, "Maximum range (m)")->capture_default_str();
    cmd->add_option("--prior-mean", o.run.prior_mean, "Prior mean occupancy of the CRM maps (0: from the mean free path)")->capture_default_str();
    cmd->add_option("--max-rays-per-batch", o.run.max_rays_per_batch, "Rays per batch (0: default)")->capture_default_str()->check(kCount);
    cmd->add_option("--early-keyframes", o.run.early_keyframes,
                    "Also report each run's speed over its first N keyframes (0: not reported)")
        ->capture_default_str()
        ->check(kCount);
    cmd->add_flag("!--input-order-batches", o.run.interleave_batches,
                  "Batch each keyframe's rays in input order instead of interleaved across it");
    cmd->add_option("--json", o.json_path, "Write the results as JSON here")->check(kOutputFile);
    cmd->add_option("--markdown", o.markdown_path, "Write the results table as markdown here")->check(kOutputFile);
    return cmd;
}

CLI::App* add_divergence(CLI::App& app, DivergenceCommandOptions& o) {
    auto* cmd = app.add_subcommand("divergence", "How far batched CRM drifts from sequential CRM on the HKU keyframes");
    cmd->add_option("--data", o.data_dir, "Folder holding lidar3d_hku1/");
    cmd->add_option("--voxel-size", o.run.voxel_size_m, "Voxel size (m)")->capture_default_str();
    cmd->add_option("--keyframes", o.run.keyframes, "Use the first N keyframes (0: all)")->capture_default_str()->check(kCount);
    cmd->add_option("--batches", o.run.batches, "Rays per batch to compare (0: a whole keyframe)")->capture_default_str()->check(kCount);
    cmd->add_option("--prior-mean", o.run.prior_mean, "Prior mean occupancy (0: from the mean free path)")->capture_default_str();
    cmd->add_option("--json", o.json_path, "Write the results as JSON here")->check(kOutputFile);
    return cmd;
}

CLI::App* add_census(CLI::App& app, CensusCommandOptions& o) {
    auto* cmd = app.add_subcommand("census", "The lean tier's factor census: the kinds of factor exact CRM applies on the HKU keyframes");
    cmd->add_option("--data", o.data_dir, "Folder holding lidar3d_hku1/");
    cmd->add_option("--voxel-size", o.run.voxel_size_m, "Voxel size (m)")->capture_default_str();
    cmd->add_option("--keyframes", o.run.keyframes, "Use the first N keyframes (0: all)")->capture_default_str()->check(kCount);
    cmd->add_option("--tolerance", o.run.tolerance, "The tolerance the factors are classified at")->capture_default_str();
    cmd->add_option("--json", o.json_path, "Write the results as JSON here")->check(kOutputFile);
    return cmd;
}

}  // namespace

std::vector<Command> add_bench_commands(CLI::App& app) {
    auto bench = std::make_shared<BenchCommandOptions>();
    auto divergence = std::make_shared<DivergenceCommandOptions>();
    auto census = std::make_shared<CensusCommandOptions>();
    return {{add_bench(app, *bench), [bench] { return run_bench(*bench); }},
            {add_divergence(app, *divergence), [divergence] { return run_divergence(*divergence); }},
            {add_census(app, *census), [census] { return run_census(*census); }}};
}

}  // namespace crmap_cli
