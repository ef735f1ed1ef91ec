// The CRM map: per-voxel beliefs over the occupancy level m ∈ [0, 1] (crm.md §1), stored sparsely.
//
// Storage (architecture.md): an OpenVDB Int32 grid holds the topology, its active value is a slot
// index into a paged pool of N float32 masses per voxel; the mean and variance of every belief are
// cached in separate arrays so that a ray pass reads 4 bytes per step, not 4·N. Voxels are created
// with the prior the first time a ray crosses them; voxels never crossed report the prior and take
// no memory. Voxel (i, j, k) is centred at (i, j, k) · voxel_size_m (OpenVDB's cell-centred index
// convention), so it covers [(i − ½) s, (i + ½) s) along x, and likewise along y and z.
//
// Threading contract: const member functions (queries, save, iteration) may run concurrently with
// each other. Nothing may run concurrently with a non-const call (integration, load, assignment).
#pragma once

#include <cstddef>
#include <cstdint>
#include <functional>
#include <memory>
#include <string>
#include <vector>

#include "crmap/geometry.h"

namespace crmap {

namespace detail {
struct MapImpl;
struct MapAccess;
}  // namespace detail

/// How beliefs are classified for planners (crm.md §5). P = P(m > occupied_level), with half the mass of
/// a level exactly at occupied_level counted on each side (at 0.5 the uniform prior has P = 0.5 for every N).
struct StateThresholds {
    /// Occupied when P ≥ this. 0.5 (an obstacle as soon as it is more likely than not) gave higher
    /// held-out ray consistency than 0.8 on HKU, TUM and Middlebury (docs/evaluation.md, "Decision rule").
    double occupied_probability = 0.5;
    double free_probability = 0.2;      ///< free when P ≤ this
    /// A call the prior alone would make (free, under a prior with a small mean) waits for evidence: it
    /// is unknown while σ > this × the prior's σ. A call against the prior's needs no such wait.
    double unknown_std_fraction = 0.9;
    /// The occupancy level that makes a voxel an obstacle: P = P(m > occupied_level). m is the fraction
    /// of rays the voxel blocks, and a surface that crosses a voxel partly blocks only some of them.
    /// 0.3 (an obstacle when it more likely than not blocks more than 30 % of what passes; free only when
    /// that is unlikely) gave higher held-out ray consistency than 0.5 on HKU, TUM and Middlebury
    /// (docs/evaluation.md, "Decision rule").
    double occupied_level = 0.3;

    /// Throws ConfigError unless 0 ≤ free < occupied ≤ 1, 0 < unknown_std_fraction ≤ 1 and
    /// 0 < occupied_level < 1.
    void validate() const;
};

/// How a map stores its beliefs, chosen at construction; every API and backend works in
/// every mode.
enum class BeliefStorage : std::uint8_t {
    /// N float32 masses: 4·N bytes per voxel.
    Float32 = 0,
    /// N IEEE binary16 masses relative to the belief's largest, 2·N bytes per voxel. Each mass keeps 11
    /// significant bits (relative error ≤ 2^-11) and no mass drops below 2^-24 of the largest (the
    /// floor: no level is locked at zero); beliefs are renormalised when decoded and updated in float32.
    /// The variance is not cached: queries compute it from the decoded belief.
    Float16 = 1,
    /// One scale byte and N 8-bit codes of ln(largest / mass), N + 1 bytes per voxel. The code step is
    /// 1/64 nat for beliefs whose smallest mass is within e^-4 of the largest, doubling per scale to 1/4
    /// nat for confident beliefs; masses never drop below e^-63.75 ≈ 2e-28 of the largest (the floor).
    /// Rounding is dithered (unbiased: small evidence is kept in expectation, not rounded away), so each
    /// stored mass carries up to one step of error. Decoding renormalises; updates run in float32. The
    /// variance is not cached (as in Float16): queries compute it from the decoded belief.
    Log8 = 2,
};

/// "float32", "float16", "log8" ("unknown" for a value that is none of them).
std::string to_string(BeliefStorage storage);
/// Parses to_string's names; throws ConfigError for anything else.
BeliefStorage storage_from_string(const std::string& name);

/// Where a map's memory goes (Map::memory_usage), in bytes as allocated.
/// What a map's data occupies, by part: the bytes its values hold (address space reserved for growth and
/// never touched is not counted, since it is not resident).
struct MemoryUsage {
    std::size_t index_bytes = 0;    ///< the OpenVDB grid of slots (topology and one int32 per voxel)
    std::size_t belief_bytes = 0;   ///< the belief pool's pages (records of the map's storage)
    std::size_t cache_bytes = 0;    ///< the per-voxel mean (read by every ray pass) and variance
    std::size_t compact_bytes = 0;  ///< the lean tier: compact records and the histogram index by voxel
    std::size_t other_bytes = 0;    ///< fixed parts: options, prior, levels
    std::size_t total() const { return index_bytes + belief_bytes + cache_bytes + compact_bytes + other_bytes; }
};

/// Everything a map is made with. Defaults are the ISER setting (crm.md §1).
struct MapOptions {
    double voxel_size_m = 0.1;  ///< voxel edge length s (m), in [1e-4, 1e3]; with a prior from
                                ///< prior_free_path_m λ, also 1 − e^(−s/λ) < 1 (s below about 37 λ)
    int levels = 50;            ///< N, number of occupancy levels m_j = j/(N − 1), 2..256
    /// μ of the prior, in (0, 1); 0.5 with strength 2 is the uniform prior of the papers (which learns
    /// nothing from far returns at fine voxels, crm.md §1). 0, the default: derived from
    /// prior_free_path_m for this voxel size (effective_prior_mean).
    double prior_mean = 0.0;
    double prior_strength = 2.0;  ///< κ of the discretised Beta(μκ, (1 − μ)κ) prior, > 0
    StateThresholds state;      ///< default thresholds of Map::state()
    /// Voxel budget: an integration that would store more voxels than this throws CapacityError and
    /// changes nothing (0: no budget). Memory per voxel is the belief record (4·levels bytes in
    /// float32, 2·levels in float16, levels + 1 in log8) plus the index and caches (Map::memory_usage),
    /// so a budget bounds the map's memory and keeps a long run from an out-of-memory kill.
    std::size_t max_voxels = 0;
    /// How beliefs are stored (memory against precision; Map::memory_bytes counts it).
    BeliefStorage storage = BeliefStorage::Float32;
    /// The lean tier's tolerance τ, in [0, 0.1]. 0: exact CRM, every voxel a histogram from its first
    /// update. τ > 0: a voxel holds a compact record of 40 bytes (crm_compact) while every factor it
    /// receives is a pass-through (1 − m) + δ·m with δ ≤ τ or a near-identity 1 + x·m with |x| ≤ τ (as
    /// sums) or one of the record's CRM_COMPACT_LINES other factors (held exactly), and while the bound
    /// on the total variation between that record and the exact belief, which holds whatever evidence
    /// follows, stays ≤ τ (kernels/crm_math.h, "The lean tier"); at the first factor or bound beyond
    /// that, the histogram is materialised in the map's storage and updated exactly from then on.
    double compact_tolerance = 0.03;
    /// The scene's mean free path λ (m) behind a prior_mean of 0: the prior chance that an unknown voxel of
    /// edge s blocks a ray is 1 − e^(−s/λ), the same belief about the world at every voxel size (crm.md §1).
    /// λ = 2 m was chosen from held-out ray consistency on HKU, TUM, Middlebury and CARMEN at 0.02–0.4 m
    /// (docs/prior.md): the one value that fails at no voxel size above 2 cm.
    double prior_free_path_m = 2.0;

    /// The prior mean the map is made with: prior_mean when it is set, else 1 − e^(−voxel_size_m / λ).
    double effective_prior_mean() const;

    /// Throws ConfigError naming the first invalid field and its value.
    void validate() const;
};

/// Planner state of a voxel (crm.md §5).
enum class VoxelState : std::uint8_t { Unknown = 0, Free = 1, Occupied = 2 };

/// Integer voxel coordinates.
struct VoxelIndex {
    std::int32_t i = 0;
    std::int32_t j = 0;
    std::int32_t k = 0;
    bool operator==(const VoxelIndex& o) const { return i == o.i && j == o.j && k == o.k; }
};

/// A hash of VoxelIndex for unordered containers: the spatial hash of Teschner et al. (three large
/// primes), as voxel hashing commonly uses.
struct VoxelIndexHash {
    std::size_t operator()(const VoxelIndex& v) const noexcept {
        return std::size_t(std::uint32_t(v.i) * 73856093u ^ std::uint32_t(v.j) * 19349669u ^ std::uint32_t(v.k) * 83492791u);
    }
};

/// A stored voxel as seen during iteration. `belief` points at `levels` float32 masses (decoded, for
/// compact storage) that stay valid for the duration of the callback.
struct VoxelView {
    VoxelIndex index;
    float mean = 0.0f;
    float std = 0.0f;
    const float* belief = nullptr;
};

class Map {
public:
    /// Creates an empty map. Throws ConfigError if `options` is invalid.
    explicit Map(const MapOptions& options = MapOptions{});
    ~Map();
    Map(const Map& other);
    Map& operator=(const Map& other);
    /// Moves the map; `other` may then only be assigned to or destroyed: any other use throws
    /// ConfigError ("moved from"), as does an integrator over it.
    Map(Map&& other) noexcept;
    Map& operator=(Map&& other) noexcept;

    const MapOptions& options() const;
    double voxel_size_m() const;
    int levels() const;

    /// Number of stored (ever crossed) voxels.
    std::size_t num_voxels() const;
    /// Number of stored voxels held as compact records (the lean tier; 0 when compact_tolerance is 0).
    std::size_t num_compact_voxels() const;
    /// Bytes held by the map: index grid, belief pool pages, mean and variance caches.
    std::size_t memory_bytes() const;
    /// memory_bytes() by part.
    MemoryUsage memory_usage() const;

    /// The prior belief (levels masses), its mean and its standard deviation (crm.md §1, §5).
    const std::vector<float>& prior_belief() const;
    float prior_mean() const;
    float prior_std() const;
    /// The occupancy levels m_j = j/(N − 1) as float.
    const std::vector<float>& level_values() const;
    /// The lean tier's table, which the kernel functions of crmap/kernels/crm_math.h that hold a belief as
    /// a compact record (crm_compact_belief, crm_compact_expand, crm_update_compact) take with
    /// level_values() to give this map's results: CRM_TIER_ROWS rows of levels() floats, ln prior_j of
    /// the discretised prior (crm.md §1), ln(1 − m_j) and t_j = m_j / (1 − m_j), the last two 0 at
    /// m = 1, then m_j², m_j³, t_j² and t_j³ (crm_tier_table_powers). Empty
    /// when options().compact_tolerance is 0 (the map keeps no compact records).
    const std::vector<float>& tier_table() const;

    /// The voxel that contains a world point (floor(p/s + ½) per axis). Throws ConfigError if the
    /// point is not finite or lies outside the ±2^30-voxel index range.
    VoxelIndex index_of(const Vec3& p_world) const;
    /// index_of for every point into `out` (room for points_world.size()); the ConfigError of a bad
    /// point names its position ("point 3 of 10: ..."), and `out` may then be partly written.
    void index_of(const PointSpan& points_world, VoxelIndex* out) const;
    /// The centre of a voxel in world coordinates (m).
    Vec3 center_of(const VoxelIndex& index) const;
    /// Whether the voxel is stored (has been crossed by a ray).
    bool contains(const VoxelIndex& index) const;

    // Batched point queries. `out` has room for points.size() values (belief: size × levels,
    // row-major). Points in never-seen voxels report the prior. Throws ConfigError, writing nothing,
    // if a point is not finite or out of range, naming the first such point's position in points_world.

    /// Mean occupancy m̂ of the voxel containing each point.
    void mean(const PointSpan& points_world, float* out) const;
    /// Standard deviation σ of the belief (the raw histogram std, crm.md §5).
    void std(const PointSpan& points_world, float* out) const;
    /// The whole belief: levels masses per point.
    void belief(const PointSpan& points_world, float* out) const;
    /// Planner state with the map's default thresholds (options().state).
    void state(const PointSpan& points_world, VoxelState* out) const;
    /// Planner state with explicit thresholds.
    void state(const PointSpan& points_world, VoxelState* out, const StateThresholds& thresholds) const;

    /// Classifies one belief (levels masses) with the given thresholds. Throws ConfigError if belief is null.
    VoxelState classify(const float* belief, float std, const StateThresholds& thresholds) const;

    /// Sets the belief of every voxel in `voxels` (creating those not stored) to `belief`, `levels`
    /// masses that are finite, ≥ 0 and of positive sum; they are renormalised and floored as updates
    /// are (crm.md §4), and the cached mean and variance refreshed. For imports and tests. Throws
    /// ConfigError (naming the first bad mass or voxel), or CapacityError when the new voxels would
    /// exceed MapOptions::max_voxels, and changes nothing.
    void set_belief(const std::vector<VoxelIndex>& voxels, const float* belief);

    /// Calls fn once per stored voxel, in a deterministic order (OpenVDB leaf order).
    void for_each_voxel(const std::function<void(const VoxelView&)>& fn) const;

    /// Writes the map to one OpenVDB file: float grids `occupancy_mean` and `occupancy_std` (which
    /// standard OpenVDB tools read) with metadata holding the options, then every voxel's belief as
    /// the map holds it (histogram or compact record) in crmap's compressed belief section, and a
    /// checksum trailer (docs/storage.md, "Map files"). Beyond the map it holds the two grids and one
    /// chunk of records (at most 16 MiB). The file is written beside `path` under a temporary name and
    /// renamed over it, so a failed save leaves any previous file intact; temporaries that saves killed
    /// earlier left beside `path` (their process gone) are removed first. Throws IoError.
    void save(const std::string& path) const;

    /// Reads a map written by save() (format versions 1 to 4), restoring every belief bit for bit. The
    /// checksum is verified before the file is parsed, and what is parsed is the file it verified (on
    /// Linux): another process may save over `path` meanwhile. Throws IoError if it cannot be read,
    /// FormatError (with the reason) if it is truncated, corrupt, foreign or inconsistent; no partially
    /// loaded map is returned.
    static Map load(const std::string& path);

private:
    friend struct detail::MapAccess;
    std::unique_ptr<detail::MapImpl> impl_;
    detail::MapImpl& impl() const;  // throws ConfigError when moved from
};

}  // namespace crmap
