#include "crmap/eval/logodds.h"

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
        tree_.insertPointCloud(cloud, octomap::point3d(float(o.x) + h, float(o.y) + h, float(o.z) + h), max_range_m);
    }
    std::size_t num_voxels() const override { return tree_.getNumLeafNodes(); }
    std::size_t memory_bytes() const override { return tree_.memoryUsage(); }

private:
    octomap::OcTree tree_;
    std::string name_;
};

}  // namespace

std::unique_ptr<LogOddsMap> make_octomap(double s, const LogOddsModel& m, const std::string& name) {
    if (!(s > 0.0)) throw ConfigError("make_octomap: voxel_size_m must be > 0");
    return std::make_unique<OctoMapView>(s, m, name);
}

#else

std::unique_ptr<LogOddsMap> make_octomap(double, const LogOddsModel&, const std::string&) {
    throw BackendError("make_octomap: this build of crmap has no OctoMap support (install liboctomap-dev and rebuild)");
}

#endif

}  // namespace eval
}  // namespace crmap
