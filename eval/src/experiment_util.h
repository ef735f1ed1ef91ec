// Private helpers of the experiments (crmap/eval/experiments.h).
#pragma once

#include <algorithm>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "crmap/errors.h"
#include "crmap/eval/experiments.h"
#include "crmap/eval/metrics.h"

namespace crmap {
namespace eval {
namespace experiment {

/// The median (the upper one of an even count; 0 for none).
inline double median_of(std::vector<double> v) {
    if (v.empty()) return 0.0;
    std::nth_element(v.begin(), v.begin() + long(v.size() / 2), v.end());
    return v[v.size() / 2];
}

inline nlohmann::json stats_json(const ErrorStats& s) {
    return {{"voxels", s.voxels}, {"mae", s.mae}, {"pearson_abs_error_std", s.pearson_abs_error_std},
            {"ic1", s.ic1}, {"ic2", s.ic2}, {"ic1_per_voxel", s.ic1_per_voxel}, {"ic2_per_voxel", s.ic2_per_voxel}};
}

/// The data folder of `options`; throws ConfigError naming the experiment if there is none.
inline const std::string& data_dir(const ExperimentOptions& options, const char* experiment) {
    if (options.data_dir.empty())
        throw ConfigError(std::string(experiment) + " experiment: ExperimentOptions.data_dir is empty (the folder holding the data sets)");
    return options.data_dir;
}

}  // namespace experiment
}  // namespace eval
}  // namespace crmap
