// `crmap experiment <name>`: the sensor experiments on real and analytic data, each printing a table
// and writing JSON.
#pragma once

#include <cstdint>
#include <string>

#include "crmap/eval/scenario.h"

namespace crmap_cli {

struct ExperimentOptions {
    std::string name;      // stereo, tum, fusion, veiling, pose
    std::string data_dir;  // the folder holding the data sets; empty: $CRMAP_DATA, else ../shared/data
    std::string json_path;
    std::string backend = "cpu";
    double prior_mean = crmap::MapOptions{}.prior_mean;  // 0: the mean free path's prior
    std::uint32_t frame_evidence_rays = crmap::IntegratorOptions{}.frame_evidence_rays;

    /// The CRM maps' settings: the library's defaults with these options applied.
    crmap::eval::CrmSettings crm_settings() const {
        return crmap::eval::CrmSettings::with(backend, prior_mean, frame_evidence_rays);
    }
};

int run_experiment(const ExperimentOptions& options);

}  // namespace crmap_cli
