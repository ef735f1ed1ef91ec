// Internal layout of a Map, shared by the engine's translation units (never installed).
#pragma once

#include <openvdb/openvdb.h>

#include <cstddef>
#include <cstdint>
#include <memory>
#include <vector>

#include "crmap/map.h"

namespace crmap {
namespace detail {

/// Fixed pages of `levels` float32 masses per voxel: appending never moves existing records, so a
/// 1.5 GB pool grows without a copy. Slot s lives in page s / kPageVoxels.
class BeliefPool {
public:
    static constexpr std::size_t kPageShift = 16;
    static constexpr std::size_t kPageVoxels = std::size_t(1) << kPageShift;

    explicit BeliefPool(int levels = 0) : levels_(levels) {}
    BeliefPool(const BeliefPool& o);
    BeliefPool& operator=(const BeliefPool& o);
    BeliefPool(BeliefPool&&) noexcept = default;
    BeliefPool& operator=(BeliefPool&&) noexcept = default;

    std::size_t size() const { return size_; }
    int levels() const { return levels_; }
    float* record(std::size_t slot) {
        return pages_[slot >> kPageShift].get() + (slot & (kPageVoxels - 1)) * std::size_t(levels_);
    }
    const float* record(std::size_t slot) const {
        return pages_[slot >> kPageShift].get() + (slot & (kPageVoxels - 1)) * std::size_t(levels_);
    }
    /// Appends a record initialised from `init` (levels floats) and returns its slot.
    std::size_t append(const float* init);
    /// Appends `count` records, uninitialised, and returns the first new slot.
    std::size_t grow(std::size_t count);
    std::size_t capacity_bytes() const { return pages_.size() * kPageVoxels * std::size_t(levels_) * sizeof(float); }

private:
    int levels_ = 0;
    std::size_t size_ = 0;
    std::vector<std::unique_ptr<float[]>> pages_;
};

struct MapImpl {
    MapOptions options;
    openvdb::Int32Grid::Ptr index;  // active value = slot; background −1
    BeliefPool pool;
    std::vector<float> mean;  // by slot
    std::vector<float> var;   // by slot
    std::vector<float> prior;
    std::vector<float> levels;
    float prior_mean = 0.5f;
    float prior_var = 0.0f;

    explicit MapImpl(const MapOptions& o);
    MapImpl(const MapImpl& o);

    /// Appends `count` voxels with the prior belief, mean and variance to the pool and caches (slots
    /// pool.size() onwards; the caller has written them into the index grid). Fills the records in
    /// parallel when asked.
    void add_prior_voxels(std::size_t count, bool parallel);
};

/// The engine's back door into a Map (integrators, I/O). Not part of the public API.
struct MapAccess {
    static MapImpl& impl(Map& m) { return *m.impl_; }
    static const MapImpl& impl(const Map& m) { return *m.impl_; }
};

/// Index of the voxel containing world coordinate x for voxel size s: floor(x/s + ½). The one
/// definition of the cell-centred convention, shared by queries and ray traversal.
inline double shifted_index_coordinate(double x_m, double inv_voxel_size) { return x_m * inv_voxel_size + 0.5; }

/// Largest |index| accepted for a voxel coordinate (keeps every traversal inside int32).
constexpr double kMaxIndex = 1073741824.0;  // 2^30

/// The discretised prior belief of crm.md §1 (uniform for μ = 0.5, κ = 2), each mass ≥ the floor.
std::vector<float> make_prior(int levels, double prior_mean, double prior_strength);

/// P(m > 0.5) of a belief, counting half of a level at exactly 0.5 (crm.md §5).
double probability_above_half(const float* belief, int levels);

}  // namespace detail
}  // namespace crmap
