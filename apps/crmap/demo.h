// `crmap demo`: maps the real HKU LiDAR keyframes (or a synthetic room when they are absent) and writes
// a .vdb map, a PNG slice and a summary.
#pragma once

#include "common.h"

#include <string>

#include "crmap/map.h"
#include "crmap/sensors/hku.h"

namespace crmap_cli {

struct DemoOptions {
    std::string data_dir;  // holds lidar3d_hku1/; empty: $CRMAP_DATA, else ../shared/data
    std::string out_dir = "build/demo";
    double voxel_size_m = 0.2;
    int levels = 50;
    double prior_mean = crmap::MapOptions{}.prior_mean;  // 0: the mean free path's prior (docs/prior.md)
    double sigma_m = crmap::sensors::HkuSequence::lidar_model().sigma_m;
    double max_range_m = crmap::sensors::HkuSequence::lidar_model().max_range_m;
    double spurious_rate = crmap::sensors::HkuSequence::lidar_model().spurious_rate;
    int max_keyframes = 0;  // 0: all
    std::string backend = "cpu";
    bool synthetic = false;  // force the built-in synthetic scene
};

/// Runs the demo, printing progress and the summary to stdout. Returns the process exit code.
int run_demo(const DemoOptions& options);

/// Registers `crmap demo` on `app`.
Command add_demo_command(CLI::App& app);

}  // namespace crmap_cli
