// `crmap map`: builds a map from any supported input and writes it as .vdb (or .bt).
#pragma once

#include "common.h"

#include <string>
#include <vector>

namespace crmap_cli {

struct MapCommandOptions {
    std::string format;  // hku, pcd, xyz, graph, carmen, tum, middlebury, bt
    std::vector<std::string> inputs;
    std::string config_path;  // JSON; "" : defaults
    std::string out_path;     // .vdb (or .bt to export an OctoMap tree)
    bool print_config = false;
    bool allow_empty = false;  // write the map even if an input gives no rays (otherwise an error naming it)
};

int run_map_command(const MapCommandOptions& options);

/// Registers `crmap map` on `app`.
Command add_map_command(CLI::App& app);

}  // namespace crmap_cli
