// Internal layout of a Map, shared by the engine's translation units (never installed).
#pragma once

#include <openvdb/openvdb.h>

#include <cstddef>
#include <cstdint>
#include <memory>
#include <vector>

#include "crmap/kernels/crm_math.h"
#include "crmap/kernels/crm_types.h"
#include "crmap/map.h"
#include "crmap/traversal.h"
#include "flat_array.h"

namespace crmap {
namespace detail {

/// The 8-bit log mode's decode table (crm_log8_table), built once per process.
const float* log8_table();

/// Bytes of one belief record of `levels` levels in a storage mode.
std::size_t record_bytes(int levels, BeliefStorage storage);

/// Fixed pages of one belief record per voxel: `levels` float32 masses, `levels` float16 codes
/// (crm_encode_f16) or a log8 record (crm_encode_log8) for a map with compact storage. Appending never moves existing records, so a
/// 1.5 GB pool grows without a copy. Slot s lives in page s / kPageVoxels.
class BeliefPool {
public:
    // 2^20 records (210 MB of float32 histograms of 50 levels; a page's untouched rest is never resident):
    // the opencl backend on a device that shares host memory runs K2 once per page, in place.
    static constexpr std::size_t kPageShift = 20;
    static constexpr std::size_t kPageVoxels = std::size_t(1) << kPageShift;

    explicit BeliefPool(int levels = 0, BeliefStorage storage = BeliefStorage::Float32);
    BeliefPool(const BeliefPool& o);
    BeliefPool& operator=(const BeliefPool& o);
    BeliefPool(BeliefPool&&) noexcept = default;
    BeliefPool& operator=(BeliefPool&&) noexcept = default;

    std::size_t size() const { return size_; }
    int levels() const { return levels_; }
    BeliefStorage storage() const { return storage_; }
    /// Bytes of one voxel's record.
    std::size_t record_bytes() const { return record_bytes_; }
    /// Number of pages (each page_bytes() long, one block) and the first byte of page p.
    std::size_t num_pages() const { return pages_.size(); }
    unsigned char* page(std::size_t p) { return pages_[p].get(); }
    std::size_t page_bytes() const { return kPageVoxels * record_bytes_; }
    unsigned char* bytes(std::size_t slot) {
        return pages_[slot >> kPageShift].get() + (slot & (kPageVoxels - 1)) * record_bytes_;
    }
    const unsigned char* bytes(std::size_t slot) const {
        return pages_[slot >> kPageShift].get() + (slot & (kPageVoxels - 1)) * record_bytes_;
    }
    /// The record as float32 masses (Float32 storage only).
    float* f32(std::size_t slot) { return reinterpret_cast<float*>(bytes(slot)); }
    /// The record as float16 codes (Float16 storage only).
    crm_u16* f16(std::size_t slot) { return reinterpret_cast<crm_u16*>(bytes(slot)); }
    /// The belief of a slot as float32 masses (decoded for compact storage).
    void read(std::size_t slot, float* out) const { decode(bytes(slot), out); }
    /// The belief a record holds, as float32 masses.
    void decode(const unsigned char* record, float* out) const;
    /// Stores a normalised belief into a slot (encoded for compact storage).
    void write(std::size_t slot, const float* belief);
    /// The record that write(·, belief) would store.
    std::vector<unsigned char> encode(const float* belief) const;
    /// The record of a belief that was read back from this storage (a map file's): the record it was
    /// decoded from, so saving and loading changes nothing; encode() for any other belief.
    std::vector<unsigned char> encode_stored(const float* belief) const;
    /// Encodes a belief into record_bytes() bytes at `record`.
    void encode_into(const float* belief, unsigned char* record) const;
    /// Appends a record copied from `record` (record_bytes() bytes) and returns its slot.
    std::size_t append_record(const unsigned char* record);
    /// Appends `count` records, uninitialised, and returns the first new slot.
    std::size_t grow(std::size_t count);
    /// Drops the records from `count` on (a batch that failed after growing the pool); keeps the pages.
    void truncate(std::size_t count) { size_ = count < size_ ? count : size_; }
    /// The memory the records occupy, in whole 4 KiB pages (a page's untouched rest is never resident).
    std::size_t used_bytes() const { return (size_ * record_bytes_ + 4095) / 4096 * 4096; }

private:
    int levels_ = 0;
    BeliefStorage storage_ = BeliefStorage::Float32;
    std::size_t record_bytes_ = 0;
    std::size_t size_ = 0;
    struct PageDeleter {
        std::size_t bytes;
        void operator()(unsigned char* p) const { release_large(p, bytes); }
    };
    std::vector<std::unique_ptr<unsigned char[], PageDeleter>> pages_;
    void add_page();
};

struct MapImpl;

/// A copy of a map's per-voxel values on a compute device that may be newer than the host's: the opencl
/// backend's resident map (opencl_backend.cpp). While one is attached (MapImpl::device) the host keeps
/// the index grid, the sizes and the histogram index; the beliefs, compact records and cached
/// statistics the device updated come back lazily, when the host reads them (MapImpl::sync_host).
class DeviceCopy {
public:
    virtual ~DeviceCopy() = default;
    /// Copies every value the device holds newer than the host back into `map`'s arrays. Safe to call
    /// from concurrent const readers of the map (the readers' contract excludes writers meanwhile).
    virtual void pull(const MapImpl& map) = 0;
    /// `map` is detached from this copy (destroyed, or about to be changed on the host): forget it.
    virtual void forget(const MapImpl& map) = 0;
};

struct MapImpl {
    MapOptions options;
    openvdb::Int32Grid::Ptr index;  // active value = slot; background −1
    // Beliefs: with compact_tolerance 0 the pool holds slot s's histogram at s. With the lean tier, a voxel
    // is a compact record (compact[s], hist[s] = −1) until it is promoted; its histogram then lives at
    // pool slot hist[s].
    BeliefPool pool;
    FlatArray<crm_compact> compact;  // by slot (lean tier only)
    FlatArray<std::int32_t> hist;    // by slot: pool slot of its histogram, −1 while compact (lean tier only)
    std::vector<float> tier_table;     // crm_compact_expand's table: ln prior_j, ln(1 − m_j), t_j and powers
    FlatArray<float> mean;  // by slot: read by every ray pass
    FlatArray<float> var;   // by slot, float32 storage only (compact modes decode for a query)
    std::vector<float> prior;               // the prior as stored (decoded, for compact storage)
    std::vector<unsigned char> prior_record;  // its record in the pool's storage
    std::vector<float> levels;
    float prior_mean = 0.5f;
    float prior_var = 0.0f;

    /// The device copy attached to this map, if any (see DeviceCopy); null while the host holds every value.
    mutable DeviceCopy* device = nullptr;
    /// Names the set of stored voxels: a value no other map or state of this one has had (a process-wide
    /// counter), renewed whenever the host adds voxels (add_prior_voxels). A device index of the voxels
    /// built or kept up to date at one value is current while the map keeps it.
    std::uint64_t topology = next_topology();
    static std::uint64_t next_topology();

    explicit MapImpl(const MapOptions& o);
    /// Copies `o` as the host holds it; call o.sync_host() first.
    MapImpl(const MapImpl& o);
    MapImpl& operator=(const MapImpl&) = delete;
    ~MapImpl() {
        if (device) device->forget(*this);
    }

    /// Brings the host's arrays up to date with an attached device copy. Every read of beliefs, compact
    /// records or cached statistics outside a device batch comes after it.
    void sync_host() const {
        if (device) device->pull(*this);
    }
    /// Makes the host the only holder of the map's values (sync_host, then the device copy is detached),
    /// before the host changes them; the device copy re-attaches with a full upload at its next batch.
    void release_device() {
        if (!device) return;
        device->pull(*this);
        device->forget(*this);
        device = nullptr;
    }

    /// Whether the lean tier is on (compact_tolerance > 0).
    bool tiered() const { return options.compact_tolerance > 0.0; }
    /// Whether the variance is cached per voxel: in float32 storage without the lean tier, where it is 2 %
    /// of a voxel's memory; compact storage and compact records compute it from the belief when asked.
    bool caches_variance() const { return options.storage == BeliefStorage::Float32 && !tiered(); }
    /// Number of stored voxels.
    std::size_t size() const { return mean.size(); }
    /// The pool slot of a voxel's histogram, −1 while it is a compact record.
    std::int32_t hist_slot(std::size_t slot) const { return tiered() ? hist[slot] : std::int32_t(slot); }
    /// A voxel's belief as float32 masses (decoded, or materialised from its compact record).
    void read_belief(std::size_t slot, float* out) const;
    /// Materialises a compact record (crm_compact_expand with this map's tables).
    void expand(const crm_compact& c, float* out) const {
        crm_compact_expand(c, tier_table.data(), levels.data(), options.levels, out);
    }
    /// The statistics of 1 ≤ count ≤ CRM_COMPACT_BATCH compact records at once (crm_compact_stats16 with
    /// this map's tables: the values one record at a time gives); vars, bounds and totals may be null.
    void compact_stats(const crm_compact* c, int count, float* means, float* vars, double* bounds, float* totals) const {
        crm_compact_stats16(c, count, tier_table.data(), levels.data(), options.levels, options.compact_tolerance, means, vars,
                            bounds, totals);
    }
    /// The mean of a compact record's belief, as K2 caches it (crm_compact_belief).
    float compact_mean(const crm_compact& c) const {
        float p[CRM_MAX_LEVELS], m = 0.0f;
        crm_compact_belief(c, tier_table.data(), levels.data(), options.levels, 0.0, p, &m, nullptr);
        return m;
    }
    /// The variance of a stored voxel; `scratch` holds `levels` floats.
    float variance(std::size_t slot, float* scratch) const;
    /// The variance of a stored voxel whose belief (read_belief) is `belief`: the cached one where the
    /// map caches it, else the belief's.
    float variance_of(std::size_t slot, const float* belief) const;
    /// Writes a voxel's cached statistics (the variance only where it is cached).
    void set_stats(std::size_t slot, float mean_value, float var_value) {
        mean[slot] = mean_value;
        if (caches_variance()) var[slot] = var_value;
    }
    /// Makes room in the caches for exactly `count` more voxels (a map being loaded knows its size; growth
    /// while mapping doubles, FlatArray::resize).
    void reserve_caches(std::size_t count);

    /// Appends `count` voxels with the prior belief, mean and variance to the pool and caches (slots
    /// pool.size() onwards; the caller has written them into the index grid). Fills the records in
    /// parallel when asked.
    void add_prior_voxels(std::size_t count, bool parallel);
    /// Throws CapacityError when `fresh` new voxels would exceed MapOptions::max_voxels (0: no budget);
    /// `what` names what would add them ("this call", "these factors").
    void check_room(std::size_t fresh, const std::string& what) const;
    /// Throws the CapacityError of an exceeded budget: "map voxel budget exceeded: max_voxels = B, " and
    /// `why` (what exceeds it).
    [[noreturn]] void budget_exceeded(const std::string& why) const;
    /// Gives `count` compact voxels (slots[0 .. count)) histogram slots, in that order, without filling
    /// them (the caller writes each one's belief). Returns the first new pool slot.
    std::size_t assign_histograms(const std::int32_t* slots, std::size_t count);
    /// Drops the voxels from slot `slots` on and the pool records from `records` on: what a batch that
    /// failed had appended before the index grid took its voxels (none of them is in the grid).
    void truncate_voxels(std::size_t slots, std::size_t records);
};

/// A hash of voxel coordinates, for sets of the voxels a call would create (the voxel budget).
struct CoordHash {
    std::size_t operator()(const openvdb::Coord& c) const {
        return std::size_t(std::uint32_t(c.x())) * 0x9E3779B97F4A7C15ull ^ std::size_t(std::uint32_t(c.y())) * 0xC2B2AE3D27D4EB4Full ^
               std::size_t(std::uint32_t(c.z())) * 0x165667B19E3779F9ull;
    }
};

/// The engine's back door into a Map (integrators, I/O). Not part of the public API.
struct MapAccess {
    static MapImpl& impl(Map& m) { return m.impl(); }
    static const MapImpl& impl(const Map& m) { return m.impl(); }
};

/// The cell-centred convention x/s + ½, whose floor is the index of the voxel containing x: defined once,
/// in the public crmap/traversal.h, and shared by queries and ray traversal.
using crmap::shifted_index_coordinate;

/// Largest |index| accepted for a voxel coordinate (keeps every traversal inside int32).
constexpr double kMaxIndex = 1073741824.0;  // 2^30

/// The discretised prior belief of crm.md §1 (uniform for μ = 0.5, κ = 2), each mass ≥ the floor.
std::vector<float> make_prior(int levels, double prior_mean, double prior_strength);

/// P(m > 0.5) of a belief, counting half of a level at exactly 0.5 (crm.md §5).
/// P(m > level) of a belief; a level that equals `level` exactly counts half.
double probability_above(const float* belief, int levels, double level);

/// Compact records that wait, up to CRM_COMPACT_BATCH, for their statistics to be taken together
/// (MapImpl::compact_stats: one record at a time leaves the vector units idle), each with what it belongs
/// to (`Tag`): push calls settle(records, tags, count) when the batch is full, flush with whatever waits.
template <class Tag>
class CompactBatch {
public:
    template <class Settle>
    void push(const crm_compact& record, const Tag& tag, Settle&& settle) {
        records_[count_] = record;
        tags_[count_] = tag;
        if (++count_ == CRM_COMPACT_BATCH) flush(settle);
    }
    template <class Settle>
    void flush(Settle&& settle) {
        if (count_ > 0) settle(records_, tags_, count_);
        count_ = 0;
    }

private:
    crm_compact records_[CRM_COMPACT_BATCH];
    Tag tags_[CRM_COMPACT_BATCH];
    int count_ = 0;
};

}  // namespace detail
}  // namespace crmap
