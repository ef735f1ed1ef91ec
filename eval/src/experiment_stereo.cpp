// Real stereo: Middlebury pairs matched with SGBM; σ_d from the matching errors against ground truth;
// CRM and OctoMap maps from the same rays against the ground-truth surface (experiments.h).
#include <cmath>
#include <set>
#include <sstream>
#include <tuple>

#include "crmap/eval/experiments.h"
#include "crmap/eval/logodds.h"
#include "crmap/integrator.h"
#include "crmap/map.h"
#include "crmap/sensors/camera.h"
#include "crmap/sensors/datasets.h"
#include "crmap/sensors/stereo_match.h"
#include "experiment_util.h"
#include "text.h"

namespace crmap {
namespace eval {

namespace {

using nlohmann::json;
using text::f3;
using text::f4;
using Key = std::tuple<int, int, int>;
Key key_of(const VoxelIndex& v) { return {v.i, v.j, v.k}; }

constexpr double kVoxelM = 0.02;
constexpr int kStride = 2;  // every kStride-th pixel in x and y is mapped

// σ_d: robust spread (1.4826 · MAD) of matched − true disparity over non-occluded pixels; ε: the share
// of errors beyond 4σ (the spurious term covers them, crm.md §3).
void matching_errors(const sensors::MiddleburyScene& scene, const sensors::FloatImage& matched, StereoSceneResult& out) {
    std::vector<double> err;
    for (std::size_t k = 0; k < matched.pixels.size(); ++k) {
        const double a = matched.pixels[k], g = scene.disparity_gt.pixels[k];
        if (std::isfinite(a) && std::isfinite(g) && scene.mask_nonoccluded.samples[k] == 255) err.push_back(a - g);
    }
    const double med = experiment::median_of(err);
    std::vector<double> dev;
    for (double e : err) dev.push_back(std::fabs(e - med));
    const double sigma_d = std::max(0.05, 1.4826 * experiment::median_of(dev));
    std::size_t outliers = 0;
    for (double e : err) outliers += std::fabs(e - med) > 4.0 * sigma_d;
    out.sigma_disparity_px = sigma_d;
    out.outlier_rate = std::clamp(double(outliers) / double(std::max<std::size_t>(1, err.size())), 0.005, 0.5);
    out.matched_pixels = err.size();
}

// Camera-frame points of the pixels (every `stride`-th) of a disparity image closer than max_range_m.
std::vector<double> disparity_points(const sensors::FloatImage& disparity, const sensors::StereoCalibration& c, int stride,
                                     double max_range_m) {
    const double fb = c.focal_px * c.baseline_m;
    std::vector<double> pts;
    for (int y = 0; y < disparity.height; y += stride)
        for (int x = 0; x < disparity.width; x += stride) {
            const double d = double(disparity.at(x, y)) + c.doffs_px;
            if (!std::isfinite(d) || d <= 0.0 || fb / d >= max_range_m) continue;
            const double z = fb / d;
            pts.insert(pts.end(), {(x - c.cx) / c.focal_px * z, (y - c.cy) / c.focal_px * z, z});
        }
    return pts;
}

// The voxels the true surface lies in, and its largest depth.
std::set<Key> true_surface(const sensors::MiddleburyScene& scene, const Map& map, double& max_depth) {
    const auto& c = scene.calib;
    const double fb = c.focal_px * c.baseline_m;
    std::set<Key> truth;
    max_depth = 0.0;
    for (int y = 0; y < scene.disparity_gt.height; ++y)
        for (int x = 0; x < scene.disparity_gt.width; ++x) {
            const double d = double(scene.disparity_gt.at(x, y)) + c.doffs_px;
            if (!std::isfinite(d) || d <= 0.0) continue;
            const double z = fb / d;
            max_depth = std::max(max_depth, z);
            const Vec3 p{(x - c.cx) / c.focal_px * z, (y - c.cy) / c.focal_px * z, z};
            truth.insert(key_of(map.index_of(p)));
        }
    return truth;
}

// Where the unowned error lies: Ic(γ = 1) over the truly occupied and the truly free voxels.
Ic1Split ic1_split(const OccupancyView& view, const std::vector<VoxelIndex>& voxels,
                   const std::function<double(const VoxelIndex&)>& truth) {
    Ic1Split s;
    for (const VoxelIndex& v : voxels) {
        const auto r = view.at(v);
        const double t = truth(v), e = std::fabs(t - r.mean), u = std::fmax(0.0, e - r.std);
        (t > 0.5 ? s.truth_occupied : s.truth_free) += u;
        s.voxels_truth_occupied += t > 0.5;
    }
    return s;
}

// The map against the share of true rays each voxel blocks, over the compared voxels those rays reach.
ErrorStats vs_share(const OccupancyView& view, const std::vector<VoxelIndex>& voxels, const std::map<Key, double>& share) {
    std::vector<double> t, m, sd;
    for (const VoxelIndex& v : voxels) {
        const auto it = share.find(key_of(v));
        if (it == share.end()) continue;
        const auto r = view.at(v);
        t.push_back(it->second);
        m.push_back(r.mean);
        sd.push_back(r.std);
    }
    return error_stats(t, m, sd);
}

StereoSceneResult stereo_scene(const std::string& data, const char* name, const CrmSettings& crm) {
    StereoSceneResult out;
    out.name = name;
    out.voxel_size_m = kVoxelM;
    const auto scene = sensors::MiddleburyScene::open(data + "/stereo_middlebury/" + name);
    const auto& c = scene.calib;
    const auto matched = sensors::match_stereo_sgbm(scene.left_path, scene.right_path, c.ndisp);
    matching_errors(scene, matched, out);

    Map map(crm.map_at(kVoxelM));
    double max_depth = 0.0;
    const std::set<Key> truth = true_surface(scene, map, max_depth);
    sensors::StereoModel model;
    model.sigma_disparity_px = out.sigma_disparity_px;
    model.spurious_rate = out.outlier_rate;
    model.max_range_m = 1.2 * max_depth;
    model.min_range_m = 0.5;
    Integrator integ(map, crm.integrator);
    sensors::FloatImage strided = matched;
    for (int y = 0; y < strided.height; ++y)
        for (int x = 0; x < strided.width; ++x)
            if (x % kStride || y % kStride) strided.at(x, y) = std::nanf("");
    out.rays = sensors::integrate_disparity_image(integ, strided, c, Pose{}, model).rays;
    // The log-odds map gets the same rays: the matched points of the same pixels.
    auto octo = make_octomap(kVoxelM);
    const std::vector<double> pts = disparity_points(matched, c, kStride, model.max_range_m);
    octo->insert_points(PointSpan(pts.data(), pts.size() / 3), {0, 0, 0}, model.max_range_m);

    const auto crm_view = view_of(map);
    const auto voxels = common_known_voxels({crm_view.get(), octo.get()});
    auto truth_fn = [&](const VoxelIndex& v) { return truth.count(key_of(v)) ? 1.0 : 0.0; };
    out.crm = error_stats(*crm_view, voxels, truth_fn);
    out.octomap = error_stats(*octo, voxels, truth_fn);
    out.crm_ic1_split = ic1_split(*crm_view, voxels, truth_fn);
    out.octomap_ic1_split = ic1_split(*octo, voxels, truth_fn);
    // The share of true rays each voxel blocks (CRM's m), from the true disparity of the mapped pixels.
    const std::vector<double> gt_pts = disparity_points(scene.disparity_gt, c, kStride, model.max_range_m);
    const auto share = blocked_share(PointSpan(gt_pts.data(), gt_pts.size() / 3), {0, 0, 0}, model.max_range_m, kVoxelM);
    out.crm_vs_blocked_share = vs_share(*crm_view, voxels, share);
    out.octomap_vs_blocked_share = vs_share(*octo, voxels, share);
    out.crm_std_scale = bernoulli_std_scale(map);
    const auto scaled = view_of(map, "CRM, scaled σ", out.crm_std_scale);
    out.crm_scaled = error_stats(*scaled, voxels, truth_fn);
    out.crm_scaled_vs_blocked_share = vs_share(*scaled, voxels, share);
    return out;
}

json split_json(const Ic1Split& s) {
    return {{"ic1_truth_occupied", s.truth_occupied}, {"ic1_truth_free", s.truth_free},
            {"voxels_truth_occupied", s.voxels_truth_occupied}};
}

}  // namespace

StereoExperiment run_stereo_experiment(const ExperimentOptions& options) {
    const std::string& data = experiment::data_dir(options, "stereo");
    StereoExperiment out;
    for (const char* name : {"Adirondack", "Motorcycle", "Piano"}) out.scenes.push_back(stereo_scene(data, name, options.crm));
    return out;
}

json to_json(const StereoExperiment& result) {
    using experiment::stats_json;
    json out;
    for (const StereoSceneResult& s : result.scenes)
        out[s.name] = {{"sigma_disparity_px", s.sigma_disparity_px}, {"outlier_rate", s.outlier_rate},
                       {"matched_pixels", s.matched_pixels}, {"rays", s.rays}, {"crm", stats_json(s.crm)},
                       {"octomap", stats_json(s.octomap)}, {"voxel_size_m", s.voxel_size_m},
                       {"crm_ic1_split", split_json(s.crm_ic1_split)}, {"octomap_ic1_split", split_json(s.octomap_ic1_split)},
                       {"crm_vs_blocked_share", stats_json(s.crm_vs_blocked_share)},
                       {"octomap_vs_blocked_share", stats_json(s.octomap_vs_blocked_share)},
                       {"crm_std_scale", s.crm_std_scale},
                       {"crm_scaled", stats_json(s.crm_scaled)},
                       {"crm_scaled_vs_blocked_share", stats_json(s.crm_scaled_vs_blocked_share)}};
    return out;
}

std::string markdown(const StereoExperiment& result) {
    std::ostringstream md;
    md << "| scene | σ_d (px) | outliers ε | voxels compared | MAE CRM | MAE OctoMap | Pearson CRM | Pearson OctoMap | "
          "Ic(γ=1)/voxel CRM | Ic(γ=1)/voxel CRM, scaled σ | Ic(γ=1)/voxel OctoMap |\n|---|---|---|---|---|---|---|---|---|---|---|\n";
    for (const StereoSceneResult& s : result.scenes) {
        const ErrorStats &a = s.crm, &b = s.octomap;
        md << "| " << s.name << " | " << f3(s.sigma_disparity_px) << " | " << f3(s.outlier_rate) << " | " << a.voxels << " | "
           << f4(a.mae) << " | " << f4(b.mae) << " | " << f3(a.pearson_abs_error_std) << " | " << f3(b.pearson_abs_error_std)
           << " | " << f4(a.ic1_per_voxel) << " | " << f4(s.crm_scaled.ic1_per_voxel) << " | " << f4(b.ic1_per_voxel) << " |\n";
    }
    md << "\nAgainst the share of true rays each voxel blocks (CRM's m), over the compared voxels those rays reach:\n\n"
          "| scene | voxels | MAE CRM | MAE OctoMap | Pearson CRM | Pearson OctoMap | Ic(γ=1)/voxel CRM | Ic(γ=1)/voxel CRM, scaled σ | "
          "Ic(γ=1)/voxel OctoMap |\n|---|---|---|---|---|---|---|---|---|\n";
    for (const StereoSceneResult& s : result.scenes) {
        const ErrorStats &a = s.crm_vs_blocked_share, &b = s.octomap_vs_blocked_share;
        md << "| " << s.name << " | " << a.voxels << " | " << f4(a.mae) << " | " << f4(b.mae) << " | "
           << f3(a.pearson_abs_error_std) << " | " << f3(b.pearson_abs_error_std) << " | " << f4(a.ic1_per_voxel) << " | "
           << f4(s.crm_scaled_vs_blocked_share.ic1_per_voxel) << " | " << f4(b.ic1_per_voxel) << " |\n";
    }
    if (!result.scenes.empty())
        md << "\nScaled σ: CRM's σ times 0.5/σ_prior = " << f3(result.scenes.front().crm_std_scale)
           << " (crm.md §5, the footing of a Bernoulli std); MAE and Pearson do not depend on the scale.\n";
    return md.str();
}

}  // namespace eval
}  // namespace crmap
