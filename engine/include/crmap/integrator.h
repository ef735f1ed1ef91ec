// Ray integration: turns rays with their forward model into belief updates (crm.md §2–§4).
//
// An Integrator owns its parameters and backend and takes the map by reference. The sensors layer
// (crmap/sensors/...) turns points, scans and images into RayInput values; this layer only knows
// rays, voxels and the math of crmap/kernels/crm_math.h.
#pragma once

#include <cstddef>
#include <string>
#include <vector>

#include "crmap/geometry.h"
#include "crmap/kernels/crm_types.h"
#include "crmap/map.h"

namespace crmap {

/// Compute backends. `Sequential` is the reference: exact sequential CRM, one ray at a time, each
/// ray applied to the map the previous ray left (crm.md §2).
enum class Backend { Sequential };

/// "sequential" → Backend::Sequential. Throws ConfigError listing the known names.
Backend backend_from_string(const std::string& name);
std::string to_string(Backend backend);

struct IntegratorOptions {
    Backend backend = Backend::Sequential;
};

/// One ray as the sensors layer forms it: where it starts, where it points, how far to walk, and
/// its measurement with the sensor's forward model (crm_ray's kind, z and σ terms; the step fields
/// are filled by the integrator).
struct RayInput {
    Vec3 origin_world;
    Vec3 direction_world;  ///< unit length (±1e-6)
    double extent_m = 0.0; ///< traverse the voxels crossed by [0, extent_m] along the ray (crm.md §4)
    crm_ray model{};
};

/// What one call did. Counts add up over calls with +=.
struct IntegrationStats {
    std::size_t rays = 0;             ///< rays integrated (returns + no-returns)
    std::size_t returns = 0;          ///< rays with a return inside the sensor's range
    std::size_t no_returns = 0;       ///< rays that carved free space only
    std::size_t points_skipped = 0;   ///< input points not integrated (non-finite, at the origin)
    std::size_t voxel_updates = 0;    ///< factors applied to beliefs
    std::size_t updates_skipped = 0;  ///< factors skipped because an evidence sum vanished (crm.md §4)
    std::size_t voxels_created = 0;   ///< voxels allocated with the prior
    double seconds = 0.0;             ///< wall time of the call

    IntegrationStats& operator+=(const IntegrationStats& o);
};

class Integrator {
public:
    /// Binds to `map`, which must outlive the integrator. Throws ConfigError on bad options.
    explicit Integrator(Map& map, IntegratorOptions options = IntegratorOptions{});

    const IntegratorOptions& options() const { return options_; }
    Map& map() { return map_; }

    /// Integrates `rays` in order. Every ray is validated first (finite origin inside the index
    /// range, unit direction, finite non-negative extent, a known kind with finite positive model
    /// terms); on any invalid ray a ConfigError naming it is thrown and the map is not changed.
    IntegrationStats integrate(const std::vector<RayInput>& rays);

private:
    Map& map_;
    IntegratorOptions options_;
};

}  // namespace crmap
