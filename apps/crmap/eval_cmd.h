// `crmap eval`: the evaluation scenarios of crmap/eval/scenario.h, their JSON and their plots.
#pragma once

#include <cstdint>
#include <string>
#include <vector>

#include "crmap/eval/scenario.h"

namespace crmap_cli {

struct EvalOptions {
    std::string scenario = "default";  // default, lidar, stereo, sweep, real
    std::string data_dir;              // real: the data sets (default $CRMAP_DATA, else ../shared/data)
    std::vector<std::string> real_sets{"tum", "middlebury", "hku"};
    bool json = false;                 // print the result JSON to stdout (and write files only with --out)
    std::string out_dir;               // empty: crmap-eval-<scenario> (unless --json)
    bool plots = true;
    double voxel_size_m = 0.1;
    double sigma_voxels = 1.0;
    int rounds = 3;
    std::uint64_t seed = 1;
    std::string backend = "cpu";
    double prior_mean = crmap::MapOptions{}.prior_mean;  // 0: the mean free path's prior
    std::uint32_t frame_evidence_rays = crmap::IntegratorOptions{}.frame_evidence_rays;
    std::vector<double> sweep_sigmas{0.25, 0.5, 1.0, 2.0, 3.0};

    /// The CRM map's settings: the library's defaults with these options applied.
    crmap::eval::CrmSettings crm_settings() const {
        return crmap::eval::CrmSettings::with(backend, prior_mean, frame_evidence_rays);
    }
};

int run_eval(const EvalOptions& options);

}  // namespace crmap_cli
