// `crmap experiment <name>`: the sensor experiments on real and analytic data, each printing a table
// and writing JSON.
#pragma once

#include <string>

namespace crmap_cli {

struct ExperimentOptions {
    std::string name;      // stereo, tum, fusion, veiling, pose
    std::string data_dir;  // the folder holding the data sets; empty: $CRMAP_DATA, else ../shared/data
    std::string json_path;
    std::string backend = "cpu";
};

int run_experiment(const ExperimentOptions& options);

}  // namespace crmap_cli
