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
    /// Integrates one cloud measured from origin_world; points at or beyond max_range_m (≤ 0: no limit)
    /// carve free space to it, as OctoMap's insertPointCloud does.
    virtual void insert_points(const PointSpan& points_world, const Vec3& origin_world, double max_range_m) = 0;
    virtual std::size_t num_voxels() const = 0;
    virtual std::size_t memory_bytes() const = 0;
};

std::unique_ptr<LogOddsMap> make_octomap(double voxel_size_m, const LogOddsModel& model = LogOddsModel{},
                                         const std::string& name = "OctoMap");

/// The CRM papers' log-odds baseline: an inverse sensor model that is a ramp in the signed distance
/// d = r_l − z of a voxel's centre projection r_l from the return z along the ray,
///   L(d) = miss_step for d < −ramp_width_m, rising linearly to hit_step at d = 0, hit_step for
///   0 ≤ d ≤ top_width_m, no update beyond,
/// with the voxel that contains the return always at hit_step (ours: with ramp and top narrower than a
/// voxel, a centre projection just short of the return would otherwise give the return's own voxel a
/// miss). Every voxel is updated once per ray; no clamping.
struct RampModel {
    double hit_step = 0.15;    ///< log-odds added at the return
    double miss_step = -0.15;  ///< log-odds added in free space
    double ramp_width_m = 0.05;
    double top_width_m = 0.05;
    /// Throws ConfigError naming the first invalid field.
    void validate() const;
    /// L(d) above (the return's own voxel aside).
    double update(double signed_distance_m) const;
};

/// A log-odds map in an OctoMap 1.9.7 tree updated with the ramp model (OctoMap's updateNode per
/// voxel and ray, clamping off); it reports like make_octomap's.
std::unique_ptr<LogOddsMap> make_octomap_ramp(double voxel_size_m, const RampModel& model = RampModel{},
                                              const std::string& name = "log-odds ramp");

}  // namespace eval
}  // namespace crmap
