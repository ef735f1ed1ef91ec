#include "crmap/integrator.h"

#include <chrono>
#include <cmath>
#include <sstream>

#include "crmap/errors.h"
#include "crmap/kernels/crm_math.h"
#include "map_impl.h"
#include "traversal.h"

namespace crmap {

IntegrationStats& IntegrationStats::operator+=(const IntegrationStats& o) {
    rays += o.rays;
    returns += o.returns;
    no_returns += o.no_returns;
    points_skipped += o.points_skipped;
    voxel_updates += o.voxel_updates;
    updates_skipped += o.updates_skipped;
    voxels_created += o.voxels_created;
    seconds += o.seconds;
    return *this;
}

Backend backend_from_string(const std::string& name) {
    if (name == "sequential") return Backend::Sequential;
    throw ConfigError("backend: unknown name '" + name + "' (known: sequential)");
}

std::string to_string(Backend backend) {
    switch (backend) {
        case Backend::Sequential:
            return "sequential";
    }
    return "unknown";
}

Integrator::Integrator(Map& map, IntegratorOptions options) : map_(map), options_(options) {}

namespace {

void validate_ray(const RayInput& ray, std::size_t n, double voxel_size_m) {
    auto fail = [&](const std::string& what) {
        std::ostringstream msg;
        msg << "rays[" << n << "]: " << what;
        throw ConfigError(msg.str());
    };
    const Vec3& o = ray.origin_world;
    const double inv = 1.0 / voxel_size_m;
    for (double c : {o.x, o.y, o.z})
        if (!(std::fabs(detail::shifted_index_coordinate(c, inv)) < detail::kMaxIndex))
            fail("origin_world is not finite or outside the map's index range");
    const Vec3& d = ray.direction_world;
    const double norm2 = d.x * d.x + d.y * d.y + d.z * d.z;
    if (!(std::fabs(norm2 - 1.0) <= 2e-6)) fail("direction_world is not a unit vector");
    if (!(ray.extent_m >= 0.0 && std::isfinite(ray.extent_m))) fail("extent_m is not finite and >= 0");
    for (double c : {o.x + d.x * ray.extent_m, o.y + d.y * ray.extent_m, o.z + d.z * ray.extent_m})
        if (!(std::fabs(detail::shifted_index_coordinate(c, inv)) < detail::kMaxIndex))
            fail("the ray leaves the map's index range");
    const crm_ray& m = ray.model;
    if (m.kind == CRM_RAY_NO_RETURN) return;
    if (m.kind != CRM_RAY_RANGE) fail("model.kind is not a known ray kind");
    if (!(std::isfinite(m.z) && m.z >= 0.0)) fail("model.z is not a finite range");
    if (!(std::isfinite(m.inv_two_var) && m.inv_two_var > 0.0)) fail("model.inv_two_var is not finite and > 0");
    if (!(std::isfinite(m.gauss_scale) && m.gauss_scale >= 0.0)) fail("model.gauss_scale is not finite and >= 0");
    if (!(std::isfinite(m.spurious) && m.spurious > 0.0)) fail("model.spurious is not finite and > 0");
}

}  // namespace

// Sequential CRM (crm.md §2): each ray is traversed, its new voxels are created with the prior, K1
// computes its factors from the current means and K2 applies them, before the next ray starts.
IntegrationStats Integrator::integrate(const std::vector<RayInput>& rays) {
    const auto t0 = std::chrono::steady_clock::now();
    auto& impl = detail::MapAccess::impl(map_);
    const double s = impl.options.voxel_size_m;
    for (std::size_t n = 0; n < rays.size(); ++n) validate_ray(rays[n], n, s);

    IntegrationStats stats;
    const int n_levels = impl.options.levels;
    auto acc = impl.index->getAccessor();
    std::vector<crm_step> steps;
    std::vector<double> scratch;
    std::vector<crm_factor> factors;
    for (const RayInput& in : rays) {
        steps.clear();
        detail::traverse_voxels(in.origin_world, in.direction_world, in.extent_m, s,
                                [&](const openvdb::Coord& c, double r) {
                                    std::int32_t slot;
                                    if (!acc.probeValue(c, slot)) {
                                        slot = impl.create_voxel(c, acc);
                                        ++stats.voxels_created;
                                    }
                                    steps.push_back(crm_step{slot, float(r)});
                                });
        crm_ray ray = in.model;
        ray.step_begin = 0;
        ray.step_count = crm_u32(steps.size());
        scratch.resize(2 * steps.size());
        factors.resize(steps.size());
        ++stats.rays;
        if (ray.kind == CRM_RAY_NO_RETURN)
            ++stats.no_returns;
        else
            ++stats.returns;
        if (!crm_ray_factors(ray, steps.data(), impl.mean.data(), scratch.data(), factors.data(), nullptr)) {
            stats.updates_skipped += steps.size();
            continue;
        }
        for (std::size_t l = 0; l < steps.size(); ++l) {
            const auto slot = std::size_t(steps[l].slot);
            float* belief = impl.pool.record(slot);
            if (crm_apply_factor(belief, impl.levels.data(), n_levels, factors[l])) {
                crm_belief_stats(belief, impl.levels.data(), n_levels, &impl.mean[slot], &impl.var[slot]);
                ++stats.voxel_updates;
            } else {
                ++stats.updates_skipped;
            }
        }
    }
    stats.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    return stats;
}

}  // namespace crmap
