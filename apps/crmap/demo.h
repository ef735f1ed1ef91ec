// `crmap demo`: maps the real HKU LiDAR keyframes (or a synthetic room when they are absent) with
// crmap::bench::run_demo and prints its progress and summary.
#pragma once

#include "common.h"

namespace crmap_cli {

/// Registers `crmap demo` on `app` (its defaults are crmap::bench::DemoOptions').
Command add_demo_command(CLI::App& app);

}  // namespace crmap_cli
