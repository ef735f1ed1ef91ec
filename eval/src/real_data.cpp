// Ray consistency of held-out real data for CRM and the log-odds maps (scenario.h: run_real_data).
#include <algorithm>
#include <cmath>

#include "crmap/errors.h"
#include "crmap/eval/logodds.h"
#include "crmap/eval/metrics.h"
#include "crmap/eval/scenario.h"
#include "crmap/integrator.h"
#include "crmap/map.h"
#include "crmap/sensors/camera.h"
#include "crmap/sensors/datasets.h"
#include "crmap/sensors/hku.h"
#include "crmap/sensors/lidar.h"
#include "crmap/sensors/pcd.h"
#include "crmap/sensors/stereo_match.h"

namespace crmap {
namespace eval {

namespace {

// One CRM map and the two log-odds maps, fed the same rays, and the counts of those rays per voxel.
struct Maps {
    Map crm;
    Integrator integ;
    std::unique_ptr<LogOddsMap> octo, ramp;
    RayCounts mapped;
    Maps(double s, const CrmSettings& settings)
        : crm(settings.map_at(s)), integ(crm, settings.integrator), octo(make_octomap(s)), ramp(make_octomap_ramp(s)), mapped(s) {}
    // The log-odds maps and the ray counts (CRM integrates the same rays through its own frontend).
    void insert_logodds(const std::vector<double>& pts, const Vec3& origin, double max_range_m) {
        const PointSpan span(pts.data(), pts.size() / 3);
        octo->insert_points(span, origin, max_range_m);
        ramp->insert_points(span, origin, max_range_m);
        mapped.add(span, origin, max_range_m);
    }
};

// The decision rules the held-out consistency is also reported for (the rule study of docs/evaluation.md):
// P(m > level) against (occupied, free) probabilities at the default wait, then the wait
// (unknown_std_fraction) and the free probability at the default level.
std::vector<StateThresholds> decision_rules() {
    std::vector<StateThresholds> rules;
    for (double level : {0.5, 0.3, 0.2, 0.1})
        for (auto [occ, fre] : {std::pair<double, double>{0.8, 0.2}, {0.5, 0.2}}) {
            StateThresholds t;
            t.occupied_level = level;
            t.occupied_probability = occ;
            t.free_probability = fre;
            rules.push_back(t);
        }
    // The wait for evidence and the free threshold, at the default level and probability.
    for (double fraction : {0.8, 0.95, 1.0})
        for (double fre : {0.2, 0.3}) {
            StateThresholds t;
            t.unknown_std_fraction = fraction;
            t.free_probability = fre;
            rules.push_back(t);
        }
    return rules;
}

// Ray failures summed over clouds: each fraction weighted by its cloud's rays, the mapped share at FREE
// returns by the rays it is a mean over.
struct FailureSums {
    RayFailures weighted;           // fractions × rays; return_free_mapped_rays summed
    double mapped_share_sum = 0.0;  // Σ return_free_mapped_share × return_free_mapped_rays
    void add(const RayFailures& f, double rays) {
        weighted.return_free += f.return_free * rays;
        weighted.return_unknown += f.return_unknown * rays;
        weighted.before_unknown += f.before_unknown * rays;
        weighted.before_occupied += f.before_occupied * rays;
        weighted.any += f.any * rays;
        weighted.return_unreached += f.return_unreached * rays;
        weighted.before_unreached += f.before_unreached * rays;
        if (f.return_free_mapped_rays) mapped_share_sum += f.return_free_mapped_share * double(f.return_free_mapped_rays);
        weighted.return_free_mapped_rays += f.return_free_mapped_rays;
    }
    RayFailures mean(double rays) const {
        RayFailures f = weighted;
        for (double* x : {&f.return_free, &f.return_unknown, &f.before_unknown, &f.before_occupied, &f.any, &f.return_unreached,
                          &f.before_unreached})
            *x /= rays;
        if (f.return_free_mapped_rays) f.return_free_mapped_share = mapped_share_sum / double(f.return_free_mapped_rays);
        return f;
    }
};

// Accumulates the held-out rays' consistency per map, weighted by ray count: CRM with its own state
// thresholds and with the log-odds maps' decision rule, the two log-odds maps, and CRM under each of
// decision_rules().
struct Consistency {
    double sum[4] = {0, 0, 0, 0};
    FailureSums failures[3];  // CRM, OctoMap, ramp
    std::vector<double> rule_sum = std::vector<double>(decision_rules().size(), 0.0);
    std::size_t rays = 0;
    void add(Maps& m, const std::vector<double>& pts, const Vec3& origin, double max_range_m) {
        const PointSpan span(pts.data(), pts.size() / 3);
        const StateThresholds half = logodds_like_thresholds();
        const auto crm = view_of(m.crm), crm_half = view_of(m.crm, "CRM", 1.0, &half);
        // One walk per map: the consistency of CRM, OctoMap and the ramp map is what their failures leave.
        const OccupancyView* failing[3] = {crm.get(), m.octo.get(), m.ramp.get()};
        const int slot[3] = {0, 2, 3};
        for (int k = 0; k < 3; ++k) {
            const RayFailures f = ray_failures(*failing[k], span, origin, max_range_m, &m.mapped);
            failures[k].add(f, double(span.size()));
            sum[slot[k]] += (1.0 - f.any) * double(span.size());
        }
        sum[1] += ray_consistency(*crm_half, span, origin, max_range_m) * double(span.size());
        const auto rules = decision_rules();
        for (std::size_t r = 0; r < rules.size(); ++r)
            rule_sum[r] += ray_consistency(*view_of(m.crm, "CRM", 1.0, &rules[r]), span, origin, max_range_m) * double(span.size());
        rays += span.size();
    }
    HeldOutConsistency result() const {
        const double n = double(rays ? rays : 1);
        HeldOutConsistency c;
        c.held_out_rays = rays;
        c.crm = sum[0] / n;
        c.crm_logodds_rule = sum[1] / n;
        c.logodds = sum[2] / n;
        c.logodds_ramp = sum[3] / n;
        const auto list = decision_rules();
        for (std::size_t r = 0; r < list.size(); ++r) c.crm_by_rule.emplace_back(list[r], rule_sum[r] / n);
        RayFailures* out[3] = {&c.failures_crm, &c.failures_logodds, &c.failures_logodds_ramp};
        for (int k = 0; k < 3; ++k) *out[k] = failures[k].mean(n);
        return c;
    }
};

// World points of the pixels of a depth image selected by keep(u, v), below max_range_m.
template <class Keep>
std::vector<double> depth_points(const sensors::FloatImage& depth, const sensors::PinholeIntrinsics& K, const Pose& T,
                                 double max_range_m, Keep&& keep) {
    std::vector<double> pts;
    for (int v = 0; v < depth.height; ++v)
        for (int u = 0; u < depth.width; ++u) {
            const double z = depth.at(u, v);
            if (!keep(u, v) || !(z > 0.0) || !std::isfinite(z) || z >= max_range_m) continue;
            const Vec3 p = T.apply({(u - K.cx) / K.fx * z, (v - K.cy) / K.fy * z, z});
            pts.insert(pts.end(), {p.x, p.y, p.z});
        }
    return pts;
}

TumHeldOut tum(const std::string& data, const CrmSettings& crm) {
    const auto seq = sensors::TumSequence::open(data + "/rgbd_tum_fr2_pioneer");
    const double voxel = 0.05;
    const int stride = 2;
    const sensors::StereoModel kinect = sensors::TumSequence::depth_model();
    Maps maps(voxel, crm);
    const std::size_t n = seq.frames.size();
    sensors::DepthImageOptions opt;
    opt.stride = stride;
    for (std::size_t i = 0; i + 1 < n; ++i) {
        const auto depth = seq.depth_m(i);
        const Pose& T = seq.frames[i].T_world_camera;
        sensors::integrate_depth_image(maps.integ, {depth.pixels.data(), depth.width, depth.height, 0}, seq.intrinsics, T,
                                       kinect, opt);
        maps.insert_logodds(depth_points(depth, seq.intrinsics, T, kinect.max_range_m,
                                         [&](int u, int v) { return u % stride == 0 && v % stride == 0; }),
                            T.t, kinect.max_range_m);
    }
    const Pose& T = seq.frames[n - 1].T_world_camera;
    Consistency c;
    c.add(maps, depth_points(seq.depth_m(n - 1), seq.intrinsics, T, kinect.max_range_m,
                             [](int u, int v) { return u % 4 == 0 && v % 4 == 0; }),
          T.t, kinect.max_range_m);
    return {n - 1, voxel, c.result()};
}

MiddleburyHeldOut middlebury(const std::string& data, const CrmSettings& crm) {
    const double voxel = 0.02;
    MiddleburyHeldOut out;
    out.voxel_size_m = voxel;
    Consistency all;
    for (const char* name : {"Adirondack", "Motorcycle", "Piano"}) {
        const auto scene = sensors::MiddleburyScene::open(data + "/stereo_middlebury/" + name);
        const auto& c = scene.calib;
        const auto matched = sensors::match_stereo_sgbm(scene.left_path, scene.right_path, c.ndisp);
        const double fb = c.focal_px * c.baseline_m;
        sensors::FloatImage depth = matched;  // disparity → depth (m), NaN where none
        double max_depth = 0.0;
        for (float& d : depth.pixels) {
            const double dd = double(d) + c.doffs_px;
            d = (std::isfinite(dd) && dd > 0.0) ? float(fb / dd) : std::nanf("");
            if (std::isfinite(d)) max_depth = std::fmax(max_depth, d);
        }
        const sensors::StereoModel model = scene.sgbm_model(1.2 * max_depth);
        Maps maps(voxel, crm);
        sensors::FloatImage mapped = depth;
        for (int y = 0; y < mapped.height; ++y)
            for (int x = 0; x < mapped.width; ++x)
                if ((x + y) % 2) mapped.at(x, y) = std::nanf("");
        const sensors::PinholeIntrinsics K = c.intrinsics();
        sensors::integrate_depth_image(maps.integ, {mapped.pixels.data(), mapped.width, mapped.height, 0}, K, Pose{}, model);
        maps.insert_logodds(depth_points(depth, K, Pose{}, model.max_range_m, [](int x, int y) { return (x + y) % 2 == 0; }),
                            {0, 0, 0}, model.max_range_m);
        Consistency one;
        const auto held = depth_points(depth, K, Pose{}, model.max_range_m,
                                       [](int x, int y) { return (x + y) % 2 == 1 && x % 4 == 1 && y % 4 == 0; });
        one.add(maps, held, {0, 0, 0}, model.max_range_m);
        all.add(maps, held, {0, 0, 0}, model.max_range_m);
        out.scenes.emplace_back(name, one.result());
    }
    out.all = all.result();
    return out;
}

HkuHeldOut hku(const std::string& data, const CrmSettings& crm) {
    const auto seq = sensors::HkuSequence::open(data + "/lidar3d_hku1");
    const std::size_t mapped = 60, held = 10;
    if (seq.size() < mapped + held) throw FormatError(data + "/lidar3d_hku1: fewer than 70 keyframes");
    const double voxel = 0.2;
    const sensors::LidarModel lidar = sensors::HkuSequence::lidar_model();
    Maps maps(voxel, crm);
    for (std::size_t i = 0; i < mapped; ++i) {
        const auto cloud = seq.points_world(i);
        const PointSpan span(cloud.xyz.data(), cloud.size());
        sensors::integrate_points(maps.integ, span, seq[i].origin_world, lidar);
        std::vector<double> pts(cloud.xyz.begin(), cloud.xyz.end());
        maps.insert_logodds(pts, seq[i].origin_world, lidar.max_range_m);
    }
    Consistency c;
    for (std::size_t i = mapped; i < mapped + held; ++i) {
        const auto cloud = seq.points_world(i);
        c.add(maps, std::vector<double>(cloud.xyz.begin(), cloud.xyz.end()), seq[i].origin_world, lidar.max_range_m);
    }
    return {mapped, held, voxel, c.result()};
}

}  // namespace

void RealDataOptions::validate() const {
    if (data_dir.empty()) throw ConfigError("run_real_data: RealDataOptions.data_dir is empty (the folder holding the data sets)");
    const std::vector<std::string> known = RealDataOptions{}.sets;
    for (const std::string& s : sets)
        if (std::find(known.begin(), known.end(), s) == known.end()) {
            std::string names;
            for (const std::string& k : known) names += (names.empty() ? "" : ", ") + k;
            throw ConfigError("run_real_data: unknown data set '" + s + "' (known: " + names + ")");
        }
}

RealDataResult run_real_data(const RealDataOptions& options) {
    options.validate();
    const std::string& data = options.data_dir;
    RealDataResult out;
    for (const std::string& s : options.sets) {
        if (s == "tum")
            out.tum = tum(data, options.crm);
        else if (s == "middlebury")
            out.middlebury = middlebury(data, options.crm);
        else
            out.hku = hku(data, options.crm);
    }
    return out;
}

}  // namespace eval
}  // namespace crmap
