// The log-odds baseline in the evaluation harness: OctoMap 1.9.7 fed the same rays as CRM. Available
// when crmap was built with OctoMap; otherwise make_octomap throws BackendError.
#pragma once

#include <memory>

#include "crmap/eval/metrics.h"

namespace crmap {
namespace eval {

/// OctoMap's sensor model: hit/miss probabilities and clamping thresholds (OctoMap's defaults 0.7,
/// 0.4, 0.1192, 0.971).
struct LogOddsModel {
    double prob_hit = 0.7;
    double prob_miss = 0.4;
    double clamp_min = 0.1192;
    double clamp_max = 0.971;
};

/// A log-odds map at `voxel_size_m` that integrates point clouds with OctoMap's insertPointCloud and
/// can be evaluated like a CRM map (voxel i of crmap ↔ OctoMap key i + 32768: the grids coincide
/// up to half a voxel, as in sensors/octomap_io.h).
class LogOddsMap : public OccupancyView {
public:
    virtual void insert_points(const PointSpan& points_world, const Vec3& origin_world, double max_range_m) = 0;
    virtual std::size_t num_voxels() const = 0;
    virtual std::size_t memory_bytes() const = 0;
};

std::unique_ptr<LogOddsMap> make_octomap(double voxel_size_m, const LogOddsModel& model = LogOddsModel{},
                                         const std::string& name = "OctoMap");

}  // namespace eval
}  // namespace crmap
