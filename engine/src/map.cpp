#include "crmap/map.h"

#include <tbb/blocked_range.h>
#include <tbb/parallel_for.h>

#include <algorithm>
#include <atomic>
#include <cmath>
#include <cstring>
#include <mutex>
#include <sstream>
#include <unordered_set>

#include "crmap/errors.h"
#include "crmap/kernels/crm_math.h"
#include "map_impl.h"

namespace crmap {

namespace {

void ensure_openvdb_initialized() {
    static std::once_flag once;
    std::call_once(once, [] { openvdb::initialize(); });
}

constexpr double kMinVoxelSizeM = 1e-4;
constexpr double kMaxVoxelSizeM = 1e3;

std::string describe(double v) {
    std::ostringstream s;
    s.precision(17);
    s << v;
    return s.str();
}

}  // namespace

void StateThresholds::validate() const {
    if (!(free_probability >= 0.0 && free_probability < occupied_probability && occupied_probability <= 1.0))
        throw ConfigError("state thresholds: need 0 <= free_probability < occupied_probability <= 1, got free=" +
                          describe(free_probability) + " occupied=" + describe(occupied_probability));
    if (!(unknown_std_fraction > 0.0 && unknown_std_fraction <= 1.0))
        throw ConfigError("state thresholds: unknown_std_fraction must be in (0, 1], got " +
                          describe(unknown_std_fraction));
    if (!(occupied_level > 0.0 && occupied_level < 1.0))
        throw ConfigError("state thresholds: occupied_level must be in (0, 1), got " + describe(occupied_level));
}

void MapOptions::validate() const {
    // OpenVDB's linear transform refuses scales whose determinant is below its tolerance (about 1e-8 m
    // voxels); a tenth of a millimetre to a kilometre covers every range sensor.
    if (!(std::isfinite(voxel_size_m) && voxel_size_m >= kMinVoxelSizeM && voxel_size_m <= kMaxVoxelSizeM))
        throw ConfigError("voxel_size_m must be in [" + describe(kMinVoxelSizeM) + ", " + describe(kMaxVoxelSizeM) +
                          "] m, got " + describe(voxel_size_m));
    if (levels < 2 || levels > CRM_MAX_LEVELS)
        throw ConfigError("levels must be in [2, " + std::to_string(CRM_MAX_LEVELS) + "], got " +
                          std::to_string(levels));
    if (!(prior_mean == 0.0 || (prior_mean > 0.0 && prior_mean < 1.0)))
        throw ConfigError("prior_mean must be in (0, 1), or 0 for the mean free path's, got " + describe(prior_mean));
    if (!(std::isfinite(prior_free_path_m) && prior_free_path_m > 0.0))
        throw ConfigError("prior_free_path_m must be finite and > 0, got " + describe(prior_free_path_m));
    const double mu = effective_prior_mean();
    if (!(mu > 0.0 && mu < 1.0))
        throw ConfigError("the prior mean from voxel_size_m / prior_free_path_m = " + describe(voxel_size_m / prior_free_path_m) +
                          " is " + describe(mu) + ", not in (0, 1)");
    if (!(std::isfinite(prior_strength) && prior_strength > 0.0))
        throw ConfigError("prior_strength must be finite and > 0, got " + describe(prior_strength));
    state.validate();
    if (storage != BeliefStorage::Float32 && storage != BeliefStorage::Float16 && storage != BeliefStorage::Log8)
        throw ConfigError("storage must be float32, float16 or log8, got " + std::to_string(int(storage)));
    if (!(compact_tolerance >= 0.0 && compact_tolerance <= 0.1))
        throw ConfigError("compact_tolerance must be in [0, 0.1], got " + describe(compact_tolerance));
}

double MapOptions::effective_prior_mean() const {
    return prior_mean > 0.0 ? prior_mean : -std::expm1(-voxel_size_m / prior_free_path_m);
}

std::string to_string(BeliefStorage storage) {
    switch (storage) {
    case BeliefStorage::Float32: return "float32";
    case BeliefStorage::Float16: return "float16";
    case BeliefStorage::Log8: return "log8";
    }
    return "unknown";  // not a BeliefStorage (MapOptions::validate refuses it)
}

BeliefStorage storage_from_string(const std::string& name) {
    for (BeliefStorage s : {BeliefStorage::Float32, BeliefStorage::Float16, BeliefStorage::Log8})
        if (name == to_string(s)) return s;
    throw ConfigError("storage: must be 'float32', 'float16' or 'log8', got '" + name + "'");
}

namespace detail {

const float* log8_table() {
    static const std::vector<float> table = [] {
        std::vector<float> t(CRM_LOG8_TABLE);
        crm_log8_table(t.data());
        return t;
    }();
    return table.data();
}

std::size_t record_bytes(int levels, BeliefStorage storage) {
    const auto n = std::size_t(levels);
    switch (storage) {
    case BeliefStorage::Float16: return n * sizeof(crm_u16);
    case BeliefStorage::Log8: return n + 1;
    default: return n * sizeof(float);
    }
}

BeliefPool::BeliefPool(int levels, BeliefStorage storage)
    : levels_(levels), storage_(storage), record_bytes_(detail::record_bytes(levels, storage)) {}

BeliefPool::BeliefPool(const BeliefPool& o)
    : levels_(o.levels_), storage_(o.storage_), record_bytes_(o.record_bytes_), size_(o.size_) {
    pages_.reserve(o.pages_.size());
    for (std::size_t p = 0; p < o.pages_.size(); ++p) {
        add_page();  // only the records in use are copied: the rest of a page is never touched
        const std::size_t first = p * kPageVoxels, used = size_ > first ? std::min(kPageVoxels, size_ - first) : 0;
        std::memcpy(pages_.back().get(), o.pages_[p].get(), used * record_bytes_);
    }
}

BeliefPool& BeliefPool::operator=(const BeliefPool& o) {
    if (this != &o) *this = BeliefPool(o);
    return *this;
}

void BeliefPool::decode(const unsigned char* record, float* out) const {
    switch (storage_) {
    case BeliefStorage::Float16: crm_decode_f16(reinterpret_cast<const crm_u16*>(record), levels_, out); break;
    case BeliefStorage::Log8: crm_decode_log8(record, levels_, log8_table(), out); break;
    default: std::memcpy(out, record, record_bytes_);
    }
}

void BeliefPool::encode_into(const float* belief, unsigned char* record) const {
    switch (storage_) {
    case BeliefStorage::Float16: crm_encode_f16(belief, levels_, reinterpret_cast<crm_u16*>(record)); break;
    case BeliefStorage::Log8: crm_encode_log8(belief, levels_, 0u, record); break;
    default: std::memcpy(record, belief, record_bytes_);
    }
}

void BeliefPool::write(std::size_t slot, const float* belief) { encode_into(belief, bytes(slot)); }

std::vector<unsigned char> BeliefPool::encode_stored(const float* belief) const {
    std::vector<unsigned char> record = encode(belief);
    if (storage_ != BeliefStorage::Log8) return record;
    // A decoded log8 belief re-encodes to its codes at its own scale, but rounding can move its smallest
    // mass across another scale's reach; so look for the scale that reproduces it exactly.
    std::vector<float> back(std::size_t(levels_), 0.0f);
    auto reproduces = [&] {
        decode(record.data(), back.data());
        return std::memcmp(back.data(), belief, back.size() * sizeof(float)) == 0;
    };
    if (reproduces()) return record;
    for (int s = 0; s < CRM_LOG8_SCALES; ++s) {
        crm_encode_log8_at(belief, levels_, s, 0u, record.data());
        if (reproduces()) return record;
    }
    return encode(belief);
}

std::vector<unsigned char> BeliefPool::encode(const float* belief) const {
    std::vector<unsigned char> record(record_bytes_);
    encode_into(belief, record.data());
    return record;
}

std::size_t BeliefPool::append_record(const unsigned char* record) {
    const std::size_t slot = grow(1);
    std::memcpy(bytes(slot), record, record_bytes_);
    return slot;
}

void BeliefPool::add_page() {
    pages_.emplace_back(static_cast<unsigned char*>(allocate_large(page_bytes())), PageDeleter{page_bytes()});
}

std::size_t BeliefPool::grow(std::size_t count) {
    const std::size_t first = size_;
    while (pages_.size() * kPageVoxels < first + count) add_page();
    size_ += count;
    return first;
}

MapImpl::MapImpl(const MapOptions& o) : options(o), pool(o.levels, o.storage) {
    ensure_openvdb_initialized();
    index = openvdb::Int32Grid::create(-1);
    index->setTransform(openvdb::math::Transform::createLinearTransform(o.voxel_size_m));
    index->setName("slot");
    levels.resize(std::size_t(o.levels));
    for (int j = 0; j < o.levels; ++j) levels[std::size_t(j)] = crm_level(j, o.levels);
    const std::vector<float> exact = make_prior(o.levels, o.effective_prior_mean(), o.prior_strength);
    if (tiered()) {
        // The lean tier's tables, in double and rounded once; a new voxel is the all-zero record, so the
        // prior is what that record materialises to.
        const auto n = std::size_t(o.levels);
        tier_table.assign(CRM_TIER_ROWS * n, 0.0f);
        for (std::size_t j = 0; j < n; ++j) {
            const double m = double(levels[j]);
            tier_table[j] = float(std::log(double(exact[j])));
            if (j + 1 < n) {
                tier_table[CRM_TIER_LN_1M * n + j] = float(std::log1p(-m));
                tier_table[CRM_TIER_ODDS * n + j] = float(m / (1.0 - m));
            }
        }
        crm_tier_table_powers(tier_table.data(), levels.data(), o.levels);
        prior.resize(n);
        expand(crm_compact{}, prior.data());
        prior_record = pool.encode(prior.data());
    } else {
        // The prior as the pool stores it: what a new voxel reads back.
        prior_record = pool.encode(exact.data());
        prior.resize(exact.size());
        pool.decode(prior_record.data(), prior.data());
    }
    crm_belief_stats(prior.data(), levels.data(), o.levels, &prior_mean, &prior_var);
}

MapImpl::MapImpl(const MapImpl& o)
    : options(o.options),
      index(o.index->deepCopy()),
      pool(o.pool),
      compact(o.compact),
      hist(o.hist),
      tier_table(o.tier_table),
      mean(o.mean),
      var(o.var),
      prior(o.prior),
      prior_record(o.prior_record),
      levels(o.levels),
      prior_mean(o.prior_mean),
      prior_var(o.prior_var) {}

void MapImpl::read_belief(std::size_t slot, float* out) const {
    const std::int32_t h = hist_slot(slot);
    if (h >= 0)
        pool.read(std::size_t(h), out);
    else
        expand(compact[slot], out);
}

float MapImpl::variance(std::size_t slot, float* scratch) const {
    if (!caches_variance()) read_belief(slot, scratch);
    return variance_of(slot, scratch);
}

float MapImpl::variance_of(std::size_t slot, const float* belief) const {
    if (caches_variance()) return var[slot];
    float m, v;
    crm_belief_stats(belief, levels.data(), options.levels, &m, &v);
    return v;
}

void MapImpl::reserve_caches(std::size_t count) {
    const std::size_t want = mean.size() + count;
    mean.reserve(want);
    if (caches_variance()) var.reserve(want);
    if (tiered()) {
        compact.reserve(want);
        hist.reserve(want);
    }
}

std::uint64_t MapImpl::next_topology() {
    static std::atomic<std::uint64_t> next{1};
    return next.fetch_add(1, std::memory_order_relaxed);
}

void MapImpl::add_prior_voxels(std::size_t count, bool parallel) {
    topology = next_topology();
    // A new voxel is, with the lean tier, a compact record of no evidence: its index entry, its mean, its
    // record and its histogram index (44 bytes); without it, a histogram holding the prior and its cached
    // statistics. Filled in parallel: the first touch of fresh pages (the kernel zeroing them) is most of
    // the cost.
    const bool tier = tiered();
    const std::size_t first_record = tier ? 0 : pool.grow(count);  // exact: the new slots' histograms
    crm_compact* records = tier ? compact.extend(count) : nullptr;
    std::int32_t* index = tier ? hist.extend(count) : nullptr;
    float* means = mean.extend(count);
    float* vars = caches_variance() ? var.extend(count) : nullptr;
    auto fill = [&](std::size_t lo, std::size_t hi) {
        std::fill(means + lo, means + hi, prior_mean);
        if (vars) std::fill(vars + lo, vars + hi, prior_var);
        if (tier) {
            std::fill(records + lo, records + hi, crm_compact{});
            std::fill(index + lo, index + hi, std::int32_t(-1));
        } else {
            for (std::size_t s = lo; s < hi; ++s) std::memcpy(pool.bytes(first_record + s), prior_record.data(), prior_record.size());
        }
    };
    if (parallel && count > 4096)
        tbb::parallel_for(tbb::blocked_range<std::size_t>(0, count, 1024),
                          [&](const tbb::blocked_range<std::size_t>& r) { fill(r.begin(), r.end()); });
    else
        fill(0, count);
}

void MapImpl::truncate_voxels(std::size_t slots, std::size_t records) {
    topology = next_topology();
    if (tiered()) {
        compact.resize(std::min(compact.size(), slots));
        hist.resize(std::min(hist.size(), slots));
    }
    mean.resize(std::min(mean.size(), slots));
    if (caches_variance()) var.resize(std::min(var.size(), slots));
    pool.truncate(records);
}

std::size_t MapImpl::assign_histograms(const std::int32_t* slots, std::size_t count) {
    const std::size_t first = pool.grow(count);
    for (std::size_t n = 0; n < count; ++n) hist[std::size_t(slots[n])] = std::int32_t(first + n);
    return first;
}

}  // namespace detail

using detail::MapImpl;

Map::Map(const MapOptions& options) {
    options.validate();
    impl_ = std::make_unique<MapImpl>(options);
}

Map::~Map() = default;
Map::Map(const Map& other) : impl_((other.impl().sync_host(), std::make_unique<MapImpl>(other.impl()))) {}
Map& Map::operator=(const Map& other) {
    if (this != &other) {
        other.impl().sync_host();
        impl_ = std::make_unique<MapImpl>(other.impl());
    }
    return *this;
}
Map::Map(Map&& other) noexcept = default;
Map& Map::operator=(Map&& other) noexcept = default;

void MapImpl::check_room(std::size_t fresh, const std::string& what) const {
    const std::size_t budget = options.max_voxels;
    if (budget != 0 && size() + fresh > budget)
        budget_exceeded("the map holds " + std::to_string(size()) + " and " + what + " would add " + std::to_string(fresh));
}

void MapImpl::budget_exceeded(const std::string& why) const {
    throw CapacityError("map voxel budget exceeded: max_voxels = " + std::to_string(options.max_voxels) + ", " + why);
}

MapImpl& Map::impl() const {
    if (!impl_) throw ConfigError("Map: this map was moved from; assign a map to it before using it");
    return *impl_;
}

const MapOptions& Map::options() const { return impl().options; }
double Map::voxel_size_m() const { return impl().options.voxel_size_m; }
int Map::levels() const { return impl().options.levels; }
std::size_t Map::num_voxels() const {
    impl().sync_host();
    return impl().size();
}
std::size_t Map::num_compact_voxels() const {
    impl().sync_host();
    return impl().tiered() ? impl().size() - impl().pool.size() : 0;
}

MemoryUsage Map::memory_usage() const {
    const detail::MapImpl& m = impl();
    m.sync_host();
    MemoryUsage u;
    u.index_bytes = m.index->memUsage();
    u.belief_bytes = m.pool.used_bytes();
    u.cache_bytes = m.mean.used_bytes() + m.var.used_bytes();
    u.compact_bytes = m.compact.used_bytes() + m.hist.used_bytes();
    u.other_bytes = sizeof(detail::MapImpl) + (m.prior.capacity() + m.levels.capacity() + m.tier_table.capacity()) * sizeof(float) +
                    m.prior_record.capacity();
    return u;
}

std::size_t Map::memory_bytes() const { return memory_usage().total(); }

const std::vector<float>& Map::prior_belief() const { return impl().prior; }
float Map::prior_mean() const { return impl().prior_mean; }
float Map::prior_std() const { return std::sqrt(impl().prior_var); }
const std::vector<float>& Map::level_values() const { return impl().levels; }
const std::vector<float>& Map::tier_table() const { return impl().tier_table; }

VoxelIndex Map::index_of(const Vec3& p) const {
    const double inv = 1.0 / impl().options.voxel_size_m;
    const double u[3] = {detail::shifted_index_coordinate(p.x, inv), detail::shifted_index_coordinate(p.y, inv),
                         detail::shifted_index_coordinate(p.z, inv)};
    for (double v : u)
        if (!(std::fabs(v) < detail::kMaxIndex)) {
            std::ostringstream msg;
            msg << "point (" << p.x << ", " << p.y << ", " << p.z << ") is not finite or outside the map's index range";
            throw ConfigError(msg.str());
        }
    return {std::int32_t(std::floor(u[0])), std::int32_t(std::floor(u[1])), std::int32_t(std::floor(u[2]))};
}

Vec3 Map::center_of(const VoxelIndex& v) const {
    const double s = impl().options.voxel_size_m;
    return {v.i * s, v.j * s, v.k * s};
}

void Map::index_of(const PointSpan& points, VoxelIndex* out) const {
    for (std::size_t n = 0; n < points.size(); ++n) {
        try {
            out[n] = index_of(points[n]);
        } catch (const ConfigError& e) {
            throw ConfigError("point " + std::to_string(n) + " of " + std::to_string(points.size()) + ": " + e.what());
        }
    }
}

bool Map::contains(const VoxelIndex& v) const {
    impl().sync_host();
    return impl().index->tree().isValueOn(openvdb::Coord(v.i, v.j, v.k));
}

namespace {

// Resolves every point to its slot (−1 for never-seen voxels) before any output is written, so a bad
// point throws with nothing written.
std::vector<std::int32_t> slots_of(const Map& map, const MapImpl& impl, const PointSpan& points) {
    impl.sync_host();
    std::vector<std::int32_t> slots(points.size());
    auto acc = impl.index->getConstUnsafeAccessor();
    std::vector<VoxelIndex> index(points.size());
    map.index_of(points, index.data());
    for (std::size_t n = 0; n < points.size(); ++n) slots[n] = acc.getValue(openvdb::Coord(index[n].i, index[n].j, index[n].k));
    return slots;
}

}  // namespace

void Map::mean(const PointSpan& points, float* out) const {
    const MapImpl& m = impl();
    const auto slots = slots_of(*this, m, points);
    for (std::size_t n = 0; n < slots.size(); ++n) out[n] = slots[n] < 0 ? m.prior_mean : m.mean[std::size_t(slots[n])];
}

void Map::std(const PointSpan& points, float* out) const {
    const MapImpl& m = impl();
    const auto slots = slots_of(*this, m, points);
    std::vector<float> scratch(static_cast<std::size_t>(levels()));
    for (std::size_t n = 0; n < slots.size(); ++n)
        out[n] = std::sqrt(slots[n] < 0 ? m.prior_var : m.variance(std::size_t(slots[n]), scratch.data()));
}

void Map::belief(const PointSpan& points, float* out) const {
    const MapImpl& m = impl();
    const auto slots = slots_of(*this, m, points);
    const std::size_t n_levels = std::size_t(levels());
    for (std::size_t n = 0; n < slots.size(); ++n) {
        if (slots[n] < 0)
            std::memcpy(out + n * n_levels, m.prior.data(), n_levels * sizeof(float));
        else
            m.read_belief(std::size_t(slots[n]), out + n * n_levels);
    }
}

VoxelState Map::classify(const float* belief, float std, const StateThresholds& t) const {
    // A call the prior alone would make (free, for a prior with a small mean) needs evidence: σ narrowed
    // below unknown_std_fraction of the prior's. A call against the prior is evidence by itself, however
    // wide the belief still is (a wall voxel's σ grows above a small-mean prior's as its mean rises).
    // The prior's probability is needed only for a call that σ alone does not allow.
    if (belief == nullptr) throw ConfigError("classify: belief is null (expected " + std::to_string(levels()) + " masses)");
    const double p = detail::probability_above(belief, levels(), t.occupied_level);
    const bool narrowed = std <= t.unknown_std_fraction * prior_std();
    auto p_prior = [&] { return detail::probability_above(impl().prior.data(), levels(), t.occupied_level); };
    if (p >= t.occupied_probability) return (narrowed || p_prior() < t.occupied_probability) ? VoxelState::Occupied : VoxelState::Unknown;
    if (p <= t.free_probability) return (narrowed || p_prior() > t.free_probability) ? VoxelState::Free : VoxelState::Unknown;
    return VoxelState::Unknown;
}

void Map::state(const PointSpan& points, VoxelState* out) const { state(points, out, impl().options.state); }

void Map::state(const PointSpan& points, VoxelState* out, const StateThresholds& t) const {
    t.validate();
    const MapImpl& m = impl();
    const auto slots = slots_of(*this, m, points);
    std::vector<float> belief(static_cast<std::size_t>(levels()));
    for (std::size_t n = 0; n < slots.size(); ++n) {
        if (slots[n] < 0) {
            out[n] = VoxelState::Unknown;  // never observed (crm.md §1)
            continue;
        }
        const auto s = std::size_t(slots[n]);
        m.read_belief(s, belief.data());
        out[n] = classify(belief.data(), std::sqrt(m.variance_of(s, belief.data())), t);
    }
}

void Map::set_belief(const std::vector<VoxelIndex>& voxels, const float* belief) {
    const int n = levels();
    if (belief == nullptr) throw ConfigError("set_belief: belief is null (expected " + std::to_string(n) + " masses)");
    double total = 0.0;
    for (int j = 0; j < n; ++j) {
        if (!(std::isfinite(belief[j]) && belief[j] >= 0.0f))
            throw ConfigError("set_belief: mass " + std::to_string(j) + " is not finite and >= 0");
        total += belief[j];
    }
    if (!(total > 0.0)) throw ConfigError("set_belief: the masses sum to 0");
    for (const VoxelIndex& v : voxels)
        if (!(std::abs(double(v.i)) < detail::kMaxIndex && std::abs(double(v.j)) < detail::kMaxIndex &&
              std::abs(double(v.k)) < detail::kMaxIndex))
            throw ConfigError("set_belief: voxel outside the map's index range");
    MapImpl& m = impl();
    m.sync_host();
    if (m.options.max_voxels != 0) {  // the budget, as integration keeps it
        std::unordered_set<openvdb::Coord, detail::CoordHash> fresh;
        auto acc = m.index->getConstUnsafeAccessor();
        for (const VoxelIndex& v : voxels) {
            const openvdb::Coord c(v.i, v.j, v.k);
            if (!acc.isValueOn(c)) fresh.insert(c);
        }
        m.check_room(fresh.size(), "set_belief's voxels");
    }
    m.release_device();
    std::vector<float> p(static_cast<std::size_t>(n));
    for (int j = 0; j < n; ++j) p[std::size_t(j)] = std::max(float(belief[j] / total), CRM_MASS_FLOOR);
    // The statistics of the belief as stored (for compact storage: encoded, then decoded).
    const std::vector<unsigned char> record = m.pool.encode(p.data());
    m.pool.decode(record.data(), p.data());
    float mean, var;
    crm_belief_stats(p.data(), m.levels.data(), n, &mean, &var);
    auto acc = m.index->getUnsafeAccessor();
    for (const VoxelIndex& v : voxels) {
        const openvdb::Coord c(v.i, v.j, v.k);
        std::int32_t slot;
        if (!acc.probeValue(c, slot)) {
            slot = std::int32_t(m.size());
            m.add_prior_voxels(1, false);
            acc.setValue(c, slot);
        }
        // A belief set from outside has no compact form: the voxel holds a histogram from now on.
        if (m.hist_slot(std::size_t(slot)) < 0) m.assign_histograms(&slot, 1);
        std::memcpy(m.pool.bytes(std::size_t(m.hist_slot(std::size_t(slot)))), record.data(), record.size());
        m.set_stats(std::size_t(slot), mean, var);
    }
}

void Map::for_each_voxel(const std::function<void(const VoxelView&)>& fn) const {
    const MapImpl& m = impl();
    m.sync_host();
    std::vector<float> belief(static_cast<std::size_t>(levels()));
    for (auto it = m.index->tree().cbeginValueOn(); it; ++it) {
        const openvdb::Coord c = it.getCoord();
        const auto s = std::size_t(*it);
        VoxelView v;
        v.index = {c.x(), c.y(), c.z()};
        v.mean = m.mean[s];
        // One materialisation serves the belief and, where no variance is cached, the std.
        m.read_belief(s, belief.data());
        v.std = std::sqrt(m.variance_of(s, belief.data()));
        v.belief = belief.data();
        fn(v);
    }
}

}  // namespace crmap
