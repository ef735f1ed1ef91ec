#include "crmap/eval/metrics.h"

#include <algorithm>
#include <cmath>
#include <set>
#include <string>
#include <tuple>

#include "crmap/errors.h"

namespace crmap {
namespace eval {

namespace {

class CrmView : public OccupancyView {
public:
    CrmView(const Map& map, std::string name, double std_scale, const StateThresholds& t)
        : map_(map), name_(std::move(name)), scale_(std_scale), thresholds_(t) {}
    std::string name() const override { return name_; }
    double voxel_size_m() const override { return map_.voxel_size_m(); }
    VoxelReport at(const VoxelIndex& v) const override {
        VoxelReport r;
        r.known = map_.contains(v);
        const Vec3 c = map_.center_of(v);
        float m, s;
        VoxelState st;
        map_.mean(PointSpan(&c.x, 1), &m);
        map_.std(PointSpan(&c.x, 1), &s);
        map_.state(PointSpan(&c.x, 1), &st, thresholds_);
        r.mean = m;
        r.std = scale_ * s;
        r.state = st;
        return r;
    }
    void for_each_known(const std::function<void(const VoxelIndex&)>& fn) const override {
        map_.for_each_voxel([&](const VoxelView& v) { fn(v.index); });
    }

private:
    const Map& map_;
    std::string name_;
    double scale_;
    StateThresholds thresholds_;
};

auto as_tuple(const VoxelIndex& v) { return std::make_tuple(v.i, v.j, v.k); }

}  // namespace

std::unique_ptr<OccupancyView> view_of(const Map& map, const std::string& name, double std_scale,
                                       const StateThresholds* thresholds) {
    if (!(std::isfinite(std_scale) && std_scale > 0.0)) throw ConfigError("view_of: std_scale must be finite and > 0");
    const StateThresholds t = thresholds ? *thresholds : map.options().state;
    t.validate();
    return std::make_unique<CrmView>(map, name, std_scale, t);
}

StateThresholds logodds_like_thresholds() {
    StateThresholds t;
    t.occupied_level = 0.5;  // a log-odds map's p is the chance the voxel is occupied: P(m > 0.5), not the map's level
    t.occupied_probability = 0.5;
    t.free_probability = std::nextafter(0.5, 0.0);
    t.unknown_std_fraction = 1.0;
    return t;
}

double bernoulli_std_scale(const Map& map) { return 0.5 / double(map.prior_std()); }

double pearson(const std::vector<double>& x, const std::vector<double>& y) {
    const std::size_t n = std::min(x.size(), y.size());
    if (n < 2) return 0.0;
    double mx = 0, my = 0;
    for (std::size_t k = 0; k < n; ++k) mx += x[k], my += y[k];
    mx /= double(n), my /= double(n);
    double sxy = 0, sxx = 0, syy = 0;
    for (std::size_t k = 0; k < n; ++k) {
        sxy += (x[k] - mx) * (y[k] - my);
        sxx += (x[k] - mx) * (x[k] - mx);
        syy += (y[k] - my) * (y[k] - my);
    }
    return (sxx > 0 && syy > 0) ? sxy / std::sqrt(sxx * syy) : 0.0;
}

ErrorStats error_stats(const std::vector<double>& truth, const std::vector<double>& mean, const std::vector<double>& sd) {
    if (truth.size() != mean.size() || truth.size() != sd.size())
        throw ConfigError("error_stats: truth, mean and std must have the same length (" + std::to_string(truth.size()) +
                          ", " + std::to_string(mean.size()) + ", " + std::to_string(sd.size()) + ")");
    ErrorStats s;
    std::vector<double> abs_err(truth.size());
    for (std::size_t k = 0; k < truth.size(); ++k) {
        if (!(std::isfinite(truth[k]) && std::isfinite(mean[k]) && std::isfinite(sd[k])))
            throw ConfigError("error_stats: value " + std::to_string(k) + " is not finite");
        const double e = abs_err[k] = std::fabs(truth[k] - mean[k]);
        s.mae += e;
        s.ic1 += std::fmax(0.0, e - sd[k]);
        s.ic2 += std::fmax(0.0, e - 2.0 * sd[k]);
    }
    s.voxels = truth.size();
    if (s.voxels) {
        s.mae /= double(s.voxels);
        s.ic1_per_voxel = s.ic1 / double(s.voxels);
        s.ic2_per_voxel = s.ic2 / double(s.voxels);
    }
    s.pearson_abs_error_std = pearson(abs_err, sd);
    return s;
}

ErrorStats error_stats(const OccupancyView& map, const std::vector<VoxelIndex>& voxels,
                       const std::function<double(const VoxelIndex&)>& truth) {
    std::vector<double> t, m, sd;
    t.reserve(voxels.size()), m.reserve(voxels.size()), sd.reserve(voxels.size());
    for (const VoxelIndex& v : voxels) {
        const VoxelReport r = map.at(v);
        t.push_back(truth(v));
        m.push_back(r.mean);
        sd.push_back(r.std);
    }
    return error_stats(t, m, sd);
}

double Confusion::occupied_recall() const {
    const std::size_t called = counts[1][1] + counts[1][2];
    return called ? double(counts[1][2]) / double(called) : 0.0;
}

double Confusion::occupied_precision() const {
    const std::size_t called = counts[0][2] + counts[1][2];
    return called ? double(counts[1][2]) / double(called) : 0.0;
}

double Confusion::wrong_call_rate() const {
    const std::size_t called = counts[0][1] + counts[0][2] + counts[1][1] + counts[1][2];
    return called ? double(counts[0][2] + counts[1][1]) / double(called) : 0.0;
}

double Confusion::unknown_rate() const {
    const std::size_t all = counts[0][0] + counts[0][1] + counts[0][2] + counts[1][0] + counts[1][1] + counts[1][2];
    return all ? double(counts[0][0] + counts[1][0]) / double(all) : 0.0;
}

Confusion confusion(const std::vector<double>& truth, const std::vector<VoxelState>& states,
                    const std::vector<double>& mean, const std::vector<double>& sd) {
    if (truth.size() != states.size() || truth.size() != mean.size() || truth.size() != sd.size())
        throw ConfigError("confusion: truth, states, mean and std must have the same length");
    Confusion c;
    for (std::size_t k = 0; k < truth.size(); ++k) {
        const int s = states[k] == VoxelState::Occupied ? 2 : states[k] == VoxelState::Free ? 1 : 0;
        ++c.counts[truth[k] >= 0.5 ? 1 : 0][s];
        c.ic1_by_state[s] += std::fmax(0.0, std::fabs(truth[k] - mean[k]) - sd[k]);
    }
    return c;
}

Confusion confusion(const OccupancyView& map, const std::vector<VoxelIndex>& voxels,
                    const std::function<double(const VoxelIndex&)>& truth) {
    std::vector<double> t, m, sd;
    std::vector<VoxelState> st;
    for (const VoxelIndex& v : voxels) {
        const VoxelReport r = map.at(v);
        t.push_back(truth(v));
        st.push_back(r.state);
        m.push_back(r.mean);
        sd.push_back(r.std);
    }
    return confusion(t, st, m, sd);
}

std::vector<VoxelIndex> common_known_voxels(const std::vector<const OccupancyView*>& views) {
    if (views.empty()) return {};
    std::set<std::tuple<int, int, int>> common;
    views[0]->for_each_known([&](const VoxelIndex& v) { common.insert(as_tuple(v)); });
    for (std::size_t k = 1; k < views.size(); ++k) {
        std::set<std::tuple<int, int, int>> next;
        views[k]->for_each_known([&](const VoxelIndex& v) {
            if (common.count(as_tuple(v))) next.insert(as_tuple(v));
        });
        common.swap(next);
    }
    std::vector<VoxelIndex> out;
    out.reserve(common.size());
    for (const auto& t : common) out.push_back({std::get<0>(t), std::get<1>(t), std::get<2>(t)});
    return out;
}

namespace {

// For each held-out ray (origin to a finite point closer than max_range_m): calls
// judge(hit voxel, voxels before it) with the distinct voxels sampled every quarter voxel from the
// origin up to `stop_voxels` voxels short of the return; judge says whether the ray counts.
template <class Judge>
double fraction_of_rays(double s, const PointSpan& pts, const Vec3& o, double max_range_m, int stop_voxels, Judge&& judge) {
    // Every walked voxel index must fit an int: the origin inside ±2^30 voxels and the rays at most
    // 2^26 voxels long (then no point they reach is beyond ±2^31, and a ray takes at most 2^28 samples).
    if (!(std::isfinite(max_range_m) && max_range_m > 0.0))
        throw ConfigError("ray consistency: max_range_m must be finite and > 0, got " + std::to_string(max_range_m));
    if (max_range_m / s > double(1 << 26))
        throw ConfigError("ray consistency: max_range_m " + std::to_string(max_range_m) + " m spans more than 2^26 voxels of " +
                          std::to_string(s) + " m");
    for (const double c : {o.x, o.y, o.z})
        if (!(std::fabs(c / s) < double(1 << 30)))
            throw ConfigError("ray consistency: origin_world is not finite or lies beyond 2^30 voxels of the map's origin");
    auto voxel = [&](double x, double y, double z) {
        return VoxelIndex{int(std::floor(x / s + 0.5)), int(std::floor(y / s + 0.5)), int(std::floor(z / s + 0.5))};
    };
    std::size_t rays = 0, counted = 0;
    std::vector<VoxelIndex> before;
    for (std::size_t n = 0; n < pts.size(); ++n) {
        const Vec3 p = pts[n];
        const double dx = p.x - o.x, dy = p.y - o.y, dz = p.z - o.z;
        const double r = std::sqrt(dx * dx + dy * dy + dz * dz);
        if (!std::isfinite(r) || r <= 0.0 || r >= max_range_m) continue;
        ++rays;
        const VoxelIndex hit = voxel(p.x, p.y, p.z);
        before.clear();
        const int samples = int(std::floor((r - stop_voxels * s) / (0.25 * s)));
        for (int k = 0; k <= samples; ++k) {
            const double t = 0.25 * s * k / r;
            const VoxelIndex v = voxel(o.x + t * dx, o.y + t * dy, o.z + t * dz);
            if ((!before.empty() && v == before.back()) || v == hit) continue;
            before.push_back(v);
        }
        counted += judge(hit, before);
    }
    return rays ? double(counted) / double(rays) : 0.0;
}

}  // namespace

double ray_consistency(const OccupancyView& map, const PointSpan& pts, const Vec3& o, double max_range_m) {
    return fraction_of_rays(map.voxel_size_m(), pts, o, max_range_m, 1, [&](const VoxelIndex& hit, const std::vector<VoxelIndex>& before) {
        if (map.at(hit).state != VoxelState::Occupied) return false;
        for (const VoxelIndex& v : before)
            if (map.at(v).state != VoxelState::Free) return false;
        return true;
    });
}

RayFailures ray_failures(const OccupancyView& map, const PointSpan& pts, const Vec3& o, double max_range_m,
                         const RayCounts* mapped) {
    if (mapped && mapped->voxel_size_m() != map.voxel_size_m())
        throw ConfigError("ray_failures: the mapped ray counts are of another voxel size than the map");
    std::size_t rays = 0, return_free = 0, return_unknown = 0, before_unknown = 0, before_occupied = 0, any = 0;
    std::size_t return_unreached = 0, before_unreached = 0, shared = 0;
    double share_sum = 0.0;
    fraction_of_rays(map.voxel_size_m(), pts, o, max_range_m, 1, [&](const VoxelIndex& hit, const std::vector<VoxelIndex>& before) {
        ++rays;
        const VoxelReport at_return = map.at(hit);
        bool unknown = false, occupied = false, unreached = false;
        for (const VoxelIndex& v : before) {
            const VoxelReport r = map.at(v);
            unknown = unknown || r.state == VoxelState::Unknown;
            occupied = occupied || r.state == VoxelState::Occupied;
            unreached = unreached || !r.known;
        }
        return_free += at_return.state == VoxelState::Free;
        return_unknown += at_return.state == VoxelState::Unknown;
        return_unreached += !at_return.known;
        before_unknown += unknown;
        before_occupied += occupied;
        before_unreached += unreached;
        any += at_return.state != VoxelState::Occupied || unknown || occupied;
        if (mapped && at_return.state == VoxelState::Free) {
            const double share = mapped->share(hit);
            if (!std::isnan(share)) {
                share_sum += share;
                ++shared;
            }
        }
        return true;
    });
    const double n = double(std::max<std::size_t>(rays, 1));
    RayFailures f;
    f.return_free = double(return_free) / n;
    f.return_unknown = double(return_unknown) / n;
    f.before_unknown = double(before_unknown) / n;
    f.before_occupied = double(before_occupied) / n;
    f.any = double(any) / n;
    f.return_unreached = double(return_unreached) / n;
    f.before_unreached = double(before_unreached) / n;
    if (shared) f.return_free_mapped_share = share_sum / double(shared);
    f.return_free_mapped_rays = shared;
    return f;
}

double ray_contradiction(const OccupancyView& map, const PointSpan& pts, const Vec3& o, double max_range_m, int margin_voxels) {
    return fraction_of_rays(map.voxel_size_m(), pts, o, max_range_m, margin_voxels + 1,
                            [&](const VoxelIndex&, const std::vector<VoxelIndex>& before) {
                                for (const VoxelIndex& v : before)
                                    if (map.at(v).state == VoxelState::Occupied) return true;
                                return false;
                            });
}

RayCounts::RayCounts(double voxel_size_m) : voxel_size_m_(voxel_size_m) {
    if (!(std::isfinite(voxel_size_m) && voxel_size_m > 0.0)) throw ConfigError("RayCounts: voxel_size_m must be finite and > 0");
}

void RayCounts::add(const PointSpan& pts, const Vec3& o, double max_range_m) {
    fraction_of_rays(voxel_size_m_, pts, o, max_range_m, 0, [&](const VoxelIndex& hit, const std::vector<VoxelIndex>& before) {
        auto& h = counts_[hit];
        ++h.first;
        ++h.second;
        for (const VoxelIndex& v : before) ++counts_[v].second;
        return true;
    });
}

double RayCounts::share(const VoxelIndex& v) const {
    const auto it = counts_.find(v);
    if (it == counts_.end()) return std::numeric_limits<double>::quiet_NaN();
    return double(it->second.first) / double(it->second.second);
}

std::map<std::tuple<int, int, int>, double> RayCounts::shares() const {
    std::map<std::tuple<int, int, int>, double> out;
    for (const auto& [key, c] : counts_) out.emplace(as_tuple(key), double(c.first) / double(c.second));
    return out;
}

std::map<std::tuple<int, int, int>, double> blocked_share(const PointSpan& pts, const Vec3& o, double max_range_m,
                                                          double voxel_size_m) {
    RayCounts counts(voxel_size_m);
    counts.add(pts, o, max_range_m);
    return counts.shares();
}

}  // namespace eval
}  // namespace crmap
