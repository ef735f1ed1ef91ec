// Measures of a map (crm.md §6), for CRM maps and for log-odds maps in the same harness. Evaluation
// code: it consumes the public API and stays out of the engine.
#pragma once

#include <cstdint>
#include <functional>
#include <limits>
#include <map>
#include <memory>
#include <string>
#include <tuple>
#include <unordered_map>
#include <vector>

#include "crmap/geometry.h"
#include "crmap/map.h"

namespace crmap {
namespace eval {

/// What a map says about one voxel: whether it was ever updated, its mean occupancy (CRM m̂, or a
/// log-odds map's occupancy probability), its std (CRM σ, or the Bernoulli std √(p(1 − p)) of a
/// log-odds map, crm.md §5) and its planner state.
struct VoxelReport {
    bool known = false;
    double mean = 0.5;
    double std = 0.5;
    VoxelState state = VoxelState::Unknown;
};

/// A map to evaluate, looked up per voxel of a common grid (voxel (i, j, k) centred at (i, j, k)·s).
class OccupancyView {
public:
    virtual ~OccupancyView() = default;
    virtual std::string name() const = 0;
    virtual double voxel_size_m() const = 0;
    virtual VoxelReport at(const VoxelIndex& v) const = 0;
    /// Every voxel the map updated.
    virtual void for_each_known(const std::function<void(const VoxelIndex&)>& fn) const = 0;
};

/// A CRM map (raw histogram std, crm.md §5; state with the map's thresholds, or `thresholds` if
/// given). `std_scale` multiplies the reported σ: 1 for the raw σ, or bernoulli_std_scale(map) for
/// crm.md §5's σ·(0.5/σ_prior).
std::unique_ptr<OccupancyView> view_of(const Map& map, const std::string& name = "CRM", double std_scale = 1.0,
                                       const StateThresholds* thresholds = nullptr);

/// Thresholds that decide as a log-odds map does: occupied when P(m > 0.5) ≥ 0.5, else free; unknown
/// only while σ exceeds the prior's (and where never seen).
StateThresholds logodds_like_thresholds();

/// 0.5 / σ_prior: the scale that puts a CRM σ on a Bernoulli std's footing (the prior reads 0.5, as
/// an unknown log-odds voxel's √(p(1 − p)) does), crm.md §5.
double bernoulli_std_scale(const Map& map);

/// e = truth − mean over `voxels` (crm.md §6): MAE, Pearson r(|e|, σ) and Ic(γ) = Σ max(0, |e| − γσ)
/// for γ = 1 and 2 (also per voxel, to compare maps of different extent).
struct ErrorStats {
    std::size_t voxels = 0;
    double mae = 0.0;
    double pearson_abs_error_std = 0.0;
    double ic1 = 0.0, ic2 = 0.0;
    double ic1_per_voxel = 0.0, ic2_per_voxel = 0.0;
};

/// `truth(v)` is 1 for an occupied voxel, 0 for a free one.
ErrorStats error_stats(const OccupancyView& map, const std::vector<VoxelIndex>& voxels,
                       const std::function<double(const VoxelIndex&)>& truth);

/// The same over equally long series of truth, mean and σ per voxel. Throws ConfigError if the
/// lengths differ or a value is not finite.
ErrorStats error_stats(const std::vector<double>& truth, const std::vector<double>& mean, const std::vector<double>& std);

/// Planner states against binary truth: counts[t][s] for truth t (0 free, 1 occupied) and state s
/// (VoxelState: 0 unknown, 1 free, 2 occupied), with the derived rates, and Ic(γ = 1) split by state
/// (where the unowned error lies).
struct Confusion {
    std::size_t counts[2][3] = {{0, 0, 0}, {0, 0, 0}};
    double ic1_by_state[3] = {0.0, 0.0, 0.0};
    /// Occupied voxels called occupied, over occupied voxels called free or occupied (0 if none).
    double occupied_recall() const;
    /// Voxels called occupied that are occupied, over all called occupied (0 if none).
    double occupied_precision() const;
    /// Voxels called free or occupied whose call is wrong, over all called (0 if none).
    double wrong_call_rate() const;
    /// Voxels called unknown, over all.
    double unknown_rate() const;
};

/// The states of `map` over `voxels` against truth(v) ∈ {0, 1} (values ≥ 0.5 count as occupied).
Confusion confusion(const OccupancyView& map, const std::vector<VoxelIndex>& voxels,
                    const std::function<double(const VoxelIndex&)>& truth);
/// The same from series of truth, states, means and σ. Throws ConfigError if the lengths
/// differ.
Confusion confusion(const std::vector<double>& truth, const std::vector<VoxelState>& states,
                    const std::vector<double>& mean, const std::vector<double>& std);

/// The voxels every view updated (crm.md §6: compare methods over voxels both updated), sorted.
std::vector<VoxelIndex> common_known_voxels(const std::vector<const OccupancyView*>& views);

/// Ray consistency (crm.md §6): the fraction of held-out rays (origin to each finite point closer than
/// max_range_m) for which every voxel before the hit voxel is free and the hit voxel occupied. Throws
/// ConfigError (as ray_failures and RayCounts::add do) for a max_range_m that is not finite and > 0 or
/// spans more than 2^26 voxels, or an origin beyond ±2^30 voxels.
double ray_consistency(const OccupancyView& map, const PointSpan& points_world, const Vec3& origin_world,
                       double max_range_m);

/// Per-voxel counts of reference rays (origin to each finite point closer than max_range_m, walked as
/// ray_consistency walks them), accumulated over any number of clouds: how many rays reach each voxel
/// and how many of them end in it. On CRM's own footing (model.md §1: m is the share of rays a voxel
/// blocks) the ratio is the voxel's occupancy as those rays saw it.
class RayCounts {
public:
    /// Throws ConfigError unless voxel_size_m is finite and > 0.
    explicit RayCounts(double voxel_size_m);
    /// Adds the rays from origin_world to each of points_world.
    void add(const PointSpan& points_world, const Vec3& origin_world, double max_range_m);
    /// The share of the rays reaching voxel v that end in it; NaN when no ray reached it.
    double share(const VoxelIndex& v) const;
    /// share() of every voxel some ray reached, keyed by (i, j, k).
    std::map<std::tuple<int, int, int>, double> shares() const;
    double voxel_size_m() const { return voxel_size_m_; }

private:
    double voxel_size_m_;
    std::unordered_map<VoxelIndex, std::pair<std::uint32_t, std::uint32_t>, VoxelIndexHash> counts_;  // (ended, reached)
};

/// How held-out rays fail ray consistency, as fractions of the rays ray_consistency counts (walked as it
/// walks them): the return's voxel FREE or UNKNOWN instead of OCCUPIED; some voxel before it UNKNOWN, or
/// OCCUPIED, instead of FREE. One ray may fail in several ways; `any` is 1 − ray_consistency. The
/// `unreached` shares count the rays whose return voxel, or some voxel before it, the map never updated
/// (UNKNOWN under every decision rule).
struct RayFailures {
    double return_free = 0.0, return_unknown = 0.0;
    double before_unknown = 0.0, before_occupied = 0.0;
    double any = 0.0;
    double return_unreached = 0.0, before_unreached = 0.0;
    /// With the mapped rays' counts (ray_failures' `mapped`): over the rays whose return voxel is FREE,
    /// the mean share of the mapped rays reaching that voxel that ended in it (voxels no mapped ray
    /// reached left out; NaN when no such ray). Low: the map calls FREE what its own rays mostly passed.
    double return_free_mapped_share = std::numeric_limits<double>::quiet_NaN();
    std::size_t return_free_mapped_rays = 0;  ///< the rays return_free_mapped_share is the mean over
};
RayFailures ray_failures(const OccupancyView& map, const PointSpan& points_world, const Vec3& origin_world, double max_range_m,
                         const RayCounts* mapped = nullptr);

/// The fraction of held-out rays that the map contradicts: some voxel classified occupied lies on the
/// ray more than `margin_voxels` voxels before its return (a phantom obstacle the ray passed through).
double ray_contradiction(const OccupancyView& map, const PointSpan& points_world, const Vec3& origin_world,
                         double max_range_m, int margin_voxels = 2);

/// Occupancy on CRM's own footing from one cloud of reference rays: RayCounts::shares() of those rays.
/// A binary truth calls a voxel occupied when any surface point lies in it; this one says how much of
/// what passes it blocks.
std::map<std::tuple<int, int, int>, double> blocked_share(const PointSpan& points_world, const Vec3& origin_world,
                                                          double max_range_m, double voxel_size_m);

/// Pearson correlation of two equally long series (0 if either is constant).
double pearson(const std::vector<double>& x, const std::vector<double>& y);

}  // namespace eval
}  // namespace crmap
