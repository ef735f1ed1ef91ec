#include "crmap/eval/logodds.h"

#include <algorithm>
#include <cmath>
#include <optional>

#include "crmap/errors.h"

#if CRMAP_HAVE_OCTOMAP
#include <octomap/OcTree.h>

#include <cmath>
#endif

namespace crmap {
namespace eval {

#if CRMAP_HAVE_OCTOMAP

namespace {

constexpr int kKeyOffset = 32768;

class OctoMapView : public LogOddsMap {
public:
    OctoMapView(double s, const LogOddsModel& m, std::string name) : tree_(s), name_(std::move(name)) {
        tree_.setProbHit(m.prob_hit);
        tree_.setProbMiss(m.prob_miss);
        tree_.setClampingThresMin(m.clamp_min);
        tree_.setClampingThresMax(m.clamp_max);
    }
    OctoMapView(double s, const RampModel& ramp, std::string name) : tree_(s), name_(std::move(name)), ramp_(ramp) {
        // Clamping off: thresholds at log-odds ±41, beyond reach of any run here.
        tree_.setClampingThresMin(1e-18);
        tree_.setClampingThresMax(1.0 - 1e-16);
    }
    std::string name() const override { return name_; }
    double voxel_size_m() const override { return tree_.getResolution(); }
    VoxelReport at(const VoxelIndex& v) const override {
        VoxelReport r;
        const long k[3] = {long(v.i) + kKeyOffset, long(v.j) + kKeyOffset, long(v.k) + kKeyOffset};
        for (long c : k)
            if (c < 0 || c > 65535) return r;
        const octomap::OcTreeNode* node =
            tree_.search(octomap::OcTreeKey(octomap::key_type(k[0]), octomap::key_type(k[1]), octomap::key_type(k[2])));
        if (!node) return r;
        r.known = true;
        r.mean = node->getOccupancy();
        r.std = std::sqrt(r.mean * (1.0 - r.mean));  // Bernoulli std (crm.md §5)
        r.state = tree_.isNodeOccupied(node) ? VoxelState::Occupied : VoxelState::Free;
        return r;
    }
    void for_each_known(const std::function<void(const VoxelIndex&)>& fn) const override {
        for (auto it = tree_.begin_leafs(), end = tree_.end_leafs(); it != end; ++it) {
            const octomap::OcTreeKey key = it.getIndexKey();
            const int cells = 1 << (16 - int(it.getDepth()));
            for (int dx = 0; dx < cells; ++dx)
                for (int dy = 0; dy < cells; ++dy)
                    for (int dz = 0; dz < cells; ++dz)
                        fn({int(key[0]) - kKeyOffset + dx, int(key[1]) - kKeyOffset + dy, int(key[2]) - kKeyOffset + dz});
        }
    }
    void insert_points(const PointSpan& pts, const Vec3& o, double max_range_m) override {
        octomap::Pointcloud cloud;
        cloud.reserve(pts.size());
        for (std::size_t n = 0; n < pts.size(); ++n) {
            const Vec3 p = pts[n];
            if (std::isfinite(p.x) && std::isfinite(p.y) && std::isfinite(p.z)) cloud.push_back(float(p.x), float(p.y), float(p.z));
        }
        // OctoMap's cells are offset by half a voxel from crmap's (see octomap_io.h): shift the rays
        // by half a voxel so that both maps see the same geometry in their own grid.
        const float h = float(0.5 * tree_.getResolution());
        for (auto& p : cloud) p += octomap::point3d(h, h, h);
        const octomap::point3d origin(float(o.x) + h, float(o.y) + h, float(o.z) + h);
        if (!ramp_) {
            tree_.insertPointCloud(cloud, origin, max_range_m);
            return;
        }
        // The ramp model, ray by ray: the voxels OctoMap's ray casting crosses up to top_width_m past
        // the return (or to max_range_m for a no-return), each updated by L(r_l − z).
        octomap::KeyRay keys;
        for (const auto& p : cloud) {
            octomap::point3d d = p - origin;
            const double z = d.norm();
            if (!(z > 0.0)) continue;
            d /= float(z);
            const bool no_return = max_range_m > 0.0 && z >= max_range_m * (1.0 - 1e-6);  // ≤ 0: unlimited, as OctoMap
            const double reach = no_return ? max_range_m : z + ramp_->top_width_m;
            const octomap::point3d end = origin + d * float(reach);
            octomap::OcTreeKey hit_key;
            if (!tree_.coordToKeyChecked(p, hit_key) || !tree_.computeRayKeys(origin, end, keys)) continue;
            for (const octomap::OcTreeKey& k : keys) {
                const double r = (tree_.keyToCoord(k) - origin).dot(d);
                const double up = no_return ? ramp_->miss_step : (k == hit_key ? ramp_->hit_step : ramp_->update(r - z));
                if (up != 0.0) tree_.updateNode(k, float(up), true);
            }
            // computeRayKeys stops before the end's voxel: the return's own voxel, if not crossed yet.
            if (!no_return && std::find(keys.begin(), keys.end(), hit_key) == keys.end()) tree_.updateNode(hit_key, float(ramp_->hit_step), true);
        }
        tree_.updateInnerOccupancy();
    }
    std::size_t num_voxels() const override { return tree_.getNumLeafNodes(); }
    std::size_t memory_bytes() const override { return tree_.memoryUsage(); }

private:
    octomap::OcTree tree_;
    std::string name_;
    std::optional<RampModel> ramp_;  // set: the ramp model instead of OctoMap's own
};

}  // namespace

std::unique_ptr<LogOddsMap> make_octomap(double s, const LogOddsModel& m, const std::string& name) {
    if (!(s > 0.0)) throw ConfigError("make_octomap: voxel_size_m must be > 0");
    return std::make_unique<OctoMapView>(s, m, name);
}

std::unique_ptr<LogOddsMap> make_octomap_ramp(double s, const RampModel& m, const std::string& name) {
    if (!(s > 0.0)) throw ConfigError("make_octomap_ramp: voxel_size_m must be > 0");
    m.validate();
    return std::make_unique<OctoMapView>(s, m, name);
}

#else

std::unique_ptr<LogOddsMap> make_octomap(double, const LogOddsModel&, const std::string&) {
    throw BackendError("make_octomap: this build of crmap has no OctoMap support (install liboctomap-dev and rebuild)");
}

std::unique_ptr<LogOddsMap> make_octomap_ramp(double, const RampModel&, const std::string&) {
    throw BackendError("make_octomap_ramp: this build of crmap has no OctoMap support (install liboctomap-dev and rebuild)");
}

#endif

void RampModel::validate() const {
    auto finite = [](double v) { return std::isfinite(v); };
    if (!(finite(hit_step) && hit_step > 0.0)) throw ConfigError("RampModel.hit_step must be finite and > 0");
    if (!(finite(miss_step) && miss_step < 0.0)) throw ConfigError("RampModel.miss_step must be finite and < 0");
    if (!(finite(ramp_width_m) && ramp_width_m > 0.0)) throw ConfigError("RampModel.ramp_width_m must be finite and > 0");
    if (!(finite(top_width_m) && top_width_m >= 0.0)) throw ConfigError("RampModel.top_width_m must be finite and >= 0");
}

double RampModel::update(double d) const {
    if (d < -ramp_width_m) return miss_step;
    if (d < 0.0) return miss_step + (hit_step - miss_step) * (d + ramp_width_m) / ramp_width_m;
    if (d <= top_width_m) return hit_step;
    return 0.0;
}

}  // namespace eval
}  // namespace crmap
