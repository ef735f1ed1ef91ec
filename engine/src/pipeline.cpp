#include "pipeline.h"

#include <tbb/blocked_range.h>
#include <tbb/combinable.h>
#include <tbb/parallel_for.h>

#include <algorithm>
#include <numeric>
#include <sstream>

#include "crmap/errors.h"
#include "crmap/kernels/crm_math.h"
#include "crmap/traversal.h"

namespace crmap {
namespace detail {

namespace {

constexpr std::size_t kRayGrain = 32;
constexpr std::size_t kVoxelGrain = 256;

// Asks the cache for the `bytes` at p ahead of use (a hint: no effect on results). Beliefs are read at
// random slots, 4·N bytes each, so without it every update waits for DRAM.
inline void prefetch(const void* p, std::size_t bytes) {
#if defined(__GNUC__)
    const char* c = static_cast<const char*>(p);
    for (std::size_t off = 0; off < bytes; off += 64) __builtin_prefetch(c + off, 1, 3);
    __builtin_prefetch(c + bytes - 1, 1, 3);
#else
    (void)p;
    (void)bytes;
#endif
}

constexpr std::size_t kPrefetchAhead = 6;

// A leaf of the index grid: the slots of 8^3 voxels, which a ray's steps run through a few at a time.
using IndexLeaf = openvdb::Int32Grid::TreeType::LeafNodeType;

template <class Body>
void for_range(std::size_t n, std::size_t grain, bool parallel, Body&& body) {
    if (!parallel || n <= grain) {
        body(std::size_t(0), n);
        return;
    }
    tbb::parallel_for(tbb::blocked_range<std::size_t>(0, n, grain),
                      [&](const tbb::blocked_range<std::size_t>& r) { body(r.begin(), r.end()); });
}

}  // namespace

void traverse_batch(const MapImpl& map, const RayInput* in, std::size_t count, bool parallel, Batch& b) {
    const double s = map.options.voxel_size_m;
    b.rays.resize(count);
    b.ray_group.resize(count);
    b.ray_weight.resize(count);
    for (std::size_t i = 0; i < count; ++i) {
        b.ray_group[i] = in[i].group;
        b.ray_weight[i] = in[i].weight;
    }
    // The step indices must fit 32 bits: checked on the traversal's bound before any memory is taken.
    std::uint64_t bound = 0;
    std::size_t longest = 0;
    for (std::size_t i = 0; i < count; ++i) {
        bound += max_traversal_steps(in[i].extent_m, s);
        if (in[i].extent_m > in[longest].extent_m) longest = i;
    }
    if (bound > std::uint64_t(UINT32_MAX)) {
        // Long rays come from a sensor's max_range_m or a pose covariance's translation variance (its 4σ
        // along each ray); many rays from max_rays_per_batch.
        const std::uint64_t longest_steps = max_traversal_steps(in[longest].extent_m, s);
        std::ostringstream msg;
        if (longest_steps > std::uint64_t(UINT32_MAX))
            msg << "a ray extends " << in[longest].extent_m << " m, up to " << longest_steps
                << " voxel steps, more than 2^32: shorten the rays (a sensor's max_range_m, a pose covariance)";
        else
            msg << "a batch of " << count << " rays may cross more than 2^32 voxel steps (its longest ray extends "
                << in[longest].extent_m << " m, up to " << longest_steps
                << " steps): lower max_rays_per_batch, or shorten the rays (a sensor's max_range_m, a pose covariance)";
        throw ConfigError(msg.str());
    }
    // One DDA pass: fixed chunks of rays, each into its own buffer, then the buffers laid end to end in
    // ray order. The chunks do not depend on the thread count, so neither does the output.
    const std::size_t chunks = (count + kRayGrain - 1) / kRayGrain;
    if (b.chunk.size() < chunks) b.chunk.resize(chunks);
    for_range(chunks, 1, parallel, [&](std::size_t c0, std::size_t c1) {
        // One read-only accessor per task; unregistered, since the tree does not change while it lives.
        auto acc = map.index->getConstUnsafeAccessor();
        // Per step of the ray at hand: its index leaf and where its value lies there (null: no leaf).
        std::vector<const IndexLeaf*> leaf_of;
        std::vector<const std::int32_t*> value_at;
        for (std::size_t c = c0; c < c1; ++c) {
            Batch::Chunk& chunk = b.chunk[c];
            const std::size_t r0 = c * kRayGrain, r1 = std::min(count, r0 + kRayGrain);
            // The buffers grow as the steps need them and are kept for the next batch: sized by the
            // traversal's bound (three times a ray's length in voxels) they would hold 2-3 times the steps
            // rays really cross, all of it resident.
            std::size_t room = chunk.keys.size();
            openvdb::Coord* key_out = chunk.keys.data();
            crm_step* step_out = chunk.steps.data();
            std::size_t n = 0;
            chunk.fresh.clear();
            for (std::size_t i = r0; i < r1; ++i) {
                const std::size_t before = n;
                traverse_voxels(in[i].origin_world, in[i].direction_world, in[i].extent_m, s,
                                [&](const VoxelIndex& v, double r_m) {
                                    if (n == room) {
                                        room = std::max<std::size_t>(2 * room, 4096);
                                        chunk.keys.resize(room);
                                        chunk.steps.resize(room);
                                        key_out = chunk.keys.data();
                                        step_out = chunk.steps.data();
                                    }
                                    key_out[n] = openvdb::Coord(v.i, v.j, v.k);
                                    step_out[n] = crm_step{-1, float(r_m)};
                                    ++n;
                                });
                // The ray's slots, once its voxels are known. Each read of an index leaf's value is a
                // miss (a leaf's 512 slots span 32 cache lines, the grid is many times the caches), and
                // so is each leaf's header; read one after another they leave the core waiting on DRAM in
                // turn. Here each pass over the ray's steps issues loads that do not depend on each other:
                // the leaves it enters (fetched), then where each step's value lies (fetched), then the
                // values.
                const std::size_t len = n - before;
                if (leaf_of.size() < len) {
                    leaf_of.resize(len);
                    value_at.resize(len);
                }
                const IndexLeaf* leaf = nullptr;
                openvdb::Coord leaf_origin = openvdb::Coord::max();
                for (std::size_t j = 0; j < len; ++j) {
                    const openvdb::Coord origin = key_out[before + j] & ~(IndexLeaf::DIM - 1);
                    if (origin != leaf_origin) {
                        leaf_origin = origin;
                        leaf = acc.probeConstLeaf(origin);
                        if (leaf) CRM_PREFETCH_READ(leaf);
                    }
                    leaf_of[j] = leaf;
                }
                for (std::size_t j = 0; j < len; ++j) {
                    value_at[j] = nullptr;
                    if (!leaf_of[j]) continue;
                    value_at[j] = leaf_of[j]->buffer().data() + IndexLeaf::coordToOffset(key_out[before + j]);
                    CRM_PREFETCH_READ(value_at[j]);
                }
                for (std::size_t j = 0; j < len; ++j) {
                    const std::int32_t slot = value_at[j] ? *value_at[j] : acc.getValue(key_out[before + j]);
                    step_out[before + j].slot = slot;
                    if (slot < 0) chunk.fresh.push_back(crm_u32(before + j));  // not in the map yet (other rays may reach it too)
                }
                crm_ray ray = in[i].model;
                ray.step_begin = crm_u32(before);  // within the chunk until the chunks are laid out
                ray.step_count = crm_u32(n - before);
                b.rays[i] = ray;
            }
            chunk.size = n;
        }
    });
    std::uint64_t total = 0, total_fresh = 0;
    b.chunk_begin.resize(chunks);
    b.fresh_begin.resize(chunks);
    for (std::size_t c = 0; c < chunks; ++c) {
        b.chunk_begin[c] = total;
        b.fresh_begin[c] = total_fresh;
        total += b.chunk[c].size;
        total_fresh += b.chunk[c].fresh.size();
    }
    b.keys.resize(std::size_t(total));
    b.steps.resize(std::size_t(total));
    b.fresh.resize(std::size_t(total_fresh));
    for_range(chunks, 1, parallel, [&](std::size_t c0, std::size_t c1) {
        for (std::size_t c = c0; c < c1; ++c) {
            const Batch::Chunk& chunk = b.chunk[c];
            const auto at = std::size_t(b.chunk_begin[c]);
            std::copy_n(chunk.keys.begin(), chunk.size, b.keys.begin() + std::ptrdiff_t(at));
            std::copy_n(chunk.steps.begin(), chunk.size, b.steps.begin() + std::ptrdiff_t(at));
            crm_u32* fresh = b.fresh.data() + b.fresh_begin[c];
            for (std::size_t k = 0; k < chunk.fresh.size(); ++k) fresh[k] = chunk.fresh[k] + crm_u32(at);
            for (std::size_t i = c * kRayGrain; i < std::min(count, (c + 1) * kRayGrain); ++i) b.rays[i].step_begin += crm_u32(at);
        }
    });
}

void allocate_new_voxels(MapImpl& map, Batch& b, BatchCounts& counts, bool parallel) {
    // Slots are handed out serially in first-touch (ray) order: the voxels a ray creates are
    // consecutive along it and mostly share a leaf, so they land next to each other in the pool; a
    // later step of the same new voxel finds it through the accessor. The pass visits only the steps
    // the traversal listed as new (most steps of a map being revisited are not) and writes only the index
    // grid; the new records are filled with the prior afterwards, in parallel.
    const std::size_t first = map.size();
    b.topology_before = map.topology;
    b.size_before = first;
    std::size_t next = first;
    {
        // A ray's new voxels come in runs within one index leaf: the leaf is found (or made) once per run
        // and its values are read and set directly.
        auto acc = map.index->getUnsafeAccessor();
        IndexLeaf* leaf = nullptr;
        openvdb::Coord leaf_origin = openvdb::Coord::max();
        for (const crm_u32 n : b.fresh) {
            crm_step& step = b.steps[n];
            const openvdb::Coord& key = b.keys[n];
            const openvdb::Coord origin = key & ~(IndexLeaf::DIM - 1);
            if (origin != leaf_origin) {
                leaf_origin = origin;
                leaf = acc.touchLeaf(origin);
            }
            const openvdb::Index offset = IndexLeaf::coordToOffset(key);
            if (leaf->isValueOn(offset)) {  // made by an earlier step of this batch
                step.slot = leaf->getValue(offset);
                continue;
            }
            if (next >= std::size_t(INT32_MAX)) throw ConfigError("map is full: more than 2^31 - 1 voxels");
            step.slot = std::int32_t(next++);
            leaf->setValueOn(offset, step.slot);
        }
    }
    if (next == first) return;
    counts.voxels_created += next - first;
    map.add_prior_voxels(next - first, parallel);
}

namespace {

// Digits of 8 bits: three passes over a map of up to 16 M voxels scattered faster than two of 12 bits,
// whose 4,096 output streams per chunk overrun the caches (grouping 15 % faster on the HKU keyframes);
// sort_by_slot now takes the top digit over the whole array and the others range by range.
constexpr int kRadixBits = 8;

constexpr std::size_t kRadixDigits = std::size_t(1) << kRadixBits;

// A stable LSD radix pass over the keys [lo, hi) of `in` by the digit at `shift`, into the same places of
// `out`, one thread. When `digit_start` is not null it receives where each digit's keys begin in `out`,
// and the end as its last entry (kRadixDigits + 1 entries).
void radix_pass_range(const std::uint64_t* in, std::uint64_t* out, std::size_t lo, std::size_t hi, int shift,
                      std::size_t* digit_start = nullptr) {
    std::uint32_t at[kRadixDigits] = {};
    for (std::size_t k = lo; k < hi; ++k) ++at[(in[k] >> shift) & (kRadixDigits - 1)];
    std::uint32_t sum = std::uint32_t(lo);
    for (std::size_t d = 0; d < kRadixDigits; ++d) {
        if (digit_start) digit_start[d] = sum;
        const std::uint32_t v = at[d];
        at[d] = sum;
        sum += v;
    }
    if (digit_start) digit_start[kRadixDigits] = sum;
    for (std::size_t k = lo; k < hi; ++k) out[at[(in[k] >> shift) & (kRadixDigits - 1)]++] = in[k];
}

// The same pass over all of `in`, parallel over chunks when there are enough keys: each chunk counts its
// digits, chunk c's share of digit d starts after every earlier digit and after digit d of chunks before
// c, so the scatter keeps the input order within a digit.
void radix_pass(const std::vector<std::uint64_t>& in, std::vector<std::uint64_t>& out, int shift, bool parallel,
                std::size_t* digit_start = nullptr) {
    const std::size_t n = in.size();
    const std::size_t chunks = parallel ? std::min<std::size_t>(64, n / 65536) : 1;
    if (chunks <= 1) {
        radix_pass_range(in.data(), out.data(), 0, n, shift, digit_start);
        return;
    }
    std::vector<std::uint32_t> count(chunks * kRadixDigits, 0u);
    auto chunk_range = [&](std::size_t c) { return std::make_pair(n * c / chunks, n * (c + 1) / chunks); };
    tbb::parallel_for(std::size_t(0), chunks, [&](std::size_t c) {
        std::uint32_t* h = &count[c * kRadixDigits];
        const auto [lo, hi] = chunk_range(c);
        for (std::size_t k = lo; k < hi; ++k) ++h[(in[k] >> shift) & (kRadixDigits - 1)];
    });
    std::uint32_t sum = 0;
    for (std::size_t d = 0; d < kRadixDigits; ++d) {
        if (digit_start) digit_start[d] = sum;
        for (std::size_t c = 0; c < chunks; ++c) {
            const std::uint32_t v = count[c * kRadixDigits + d];
            count[c * kRadixDigits + d] = sum;
            sum += v;
        }
    }
    if (digit_start) digit_start[kRadixDigits] = sum;
    tbb::parallel_for(std::size_t(0), chunks, [&](std::size_t c) {
        std::uint32_t* h = &count[c * kRadixDigits];
        const auto [lo, hi] = chunk_range(c);
        for (std::size_t k = lo; k < hi; ++k) out[h[(in[k] >> shift) & (kRadixDigits - 1)]++] = in[k];
    });
}

// Stable sort of `keys` by their high 32 bits (a slot ≤ max_slot), with `tmp` as scratch of the same
// size; the result is in `keys`. Up to two digits, LSD passes over the whole array. Beyond, one pass by
// the top digit first (MSD), which leaves 256 ranges of keys, each a fraction of the whole that a core's
// caches hold, and each range is sorted by the lower digits with LSD passes of its own (bits they share
// with the top digit are the same throughout a range): the whole array goes through memory once, not
// once a digit. Stable either way, so the result is the same order.
void sort_by_slot(std::vector<std::uint64_t>& keys, std::vector<std::uint64_t>& tmp, std::int32_t max_slot,
                  bool parallel) {
    int bits = 0;
    while (bits < 32 && (std::uint64_t(std::uint32_t(max_slot)) >> bits) != 0) ++bits;
    if (bits <= 2 * kRadixBits) {
        for (int shift = 32; shift < 32 + bits; shift += kRadixBits) {
            radix_pass(keys, tmp, shift, parallel);
            keys.swap(tmp);
        }
        return;
    }
    const int top_shift = 32 + bits - kRadixBits;
    std::size_t start[kRadixDigits + 1];
    radix_pass(keys, tmp, top_shift, parallel, start);  // now in tmp, ordered by the top digit
    const int low_bits = bits - kRadixBits, low_passes = (low_bits + kRadixBits - 1) / kRadixBits;
    auto sort_range = [&](std::size_t d) {
        std::uint64_t* src = tmp.data();
        std::uint64_t* dst = keys.data();
        for (int pass = 0; pass < low_passes; ++pass) {
            radix_pass_range(src, dst, start[d], start[d + 1], 32 + pass * kRadixBits);
            std::swap(src, dst);
        }
    };
    if (parallel)
        tbb::parallel_for(std::size_t(0), kRadixDigits, sort_range);
    else
        for (std::size_t d = 0; d < kRadixDigits; ++d) sort_range(d);
    if (low_passes % 2 == 0) keys.swap(tmp);  // every range ended where the top digit's pass put it
}

}  // namespace

void bucket_by_voxel(Batch& b, bool parallel) {
    const std::size_t n = b.steps.size();
    b.scratch.resize(2 * n);
    b.factors.resize(n);
    b.order.resize(n);
    if (b.rays.size() == 1) {
        // One ray crosses each voxel once (crm.md §2): ray order is already a grouping by voxel.
        b.voxel_slot.resize(n);
        b.voxel_begin.resize(n + 1);
        for (std::size_t k = 0; k < n; ++k) {
            b.order[k] = crm_u32(k);
            b.voxel_slot[k] = b.steps[k].slot;
            b.voxel_begin[k] = crm_u32(k);
        }
        b.voxel_begin[n] = crm_u32(n);
        return;
    }
    // Stable sort of (slot, step index) pairs packed in 64 bits by slot (sort_by_slot). Stability keeps
    // each voxel's steps in ray order. The passes around the sort (the keys, then the order and each
    // voxel's range) run over fixed chunks of steps.
    const std::size_t chunks = parallel ? std::max<std::size_t>(1, std::min<std::size_t>(64, n / 65536)) : 1;
    auto chunk_range = [&](std::size_t c) { return std::make_pair(n * c / chunks, n * (c + 1) / chunks); };
    std::vector<std::int32_t> chunk_max(chunks, 0);
    std::vector<std::size_t> chunk_voxels(chunks + 1, 0);
    b.sort_keys.resize(n);
    b.sort_tmp.resize(n);
    for_range(chunks, 1, parallel, [&](std::size_t c0, std::size_t c1) {
        for (std::size_t c = c0; c < c1; ++c) {
            const auto [lo, hi] = chunk_range(c);
            std::int32_t most = 0;
            for (std::size_t k = lo; k < hi; ++k) {
                const std::int32_t slot = b.steps[k].slot;
                most = std::max(most, slot);
                b.sort_keys[k] = (std::uint64_t(std::uint32_t(slot)) << 32) | k;
            }
            chunk_max[c] = most;
        }
    });
    sort_by_slot(b.sort_keys, b.sort_tmp, *std::max_element(chunk_max.begin(), chunk_max.end()), parallel);
    // A voxel starts where the slot changes: counted per chunk, then written at the chunk's offset.
    auto starts_voxel = [&](std::size_t k) { return k == 0 || (b.sort_keys[k] >> 32) != (b.sort_keys[k - 1] >> 32); };
    for_range(chunks, 1, parallel, [&](std::size_t c0, std::size_t c1) {
        for (std::size_t c = c0; c < c1; ++c) {
            const auto [lo, hi] = chunk_range(c);
            std::size_t voxels = 0;
            for (std::size_t k = lo; k < hi; ++k) {
                b.order[k] = crm_u32(b.sort_keys[k]);
                voxels += starts_voxel(k) ? 1 : 0;
            }
            chunk_voxels[c + 1] = voxels;
        }
    });
    std::partial_sum(chunk_voxels.begin(), chunk_voxels.end(), chunk_voxels.begin());
    const std::size_t n_vox = chunk_voxels[chunks];
    b.voxel_slot.resize(n_vox);
    b.voxel_begin.resize(n_vox + 1);
    for_range(chunks, 1, parallel, [&](std::size_t c0, std::size_t c1) {
        for (std::size_t c = c0; c < c1; ++c) {
            const auto [lo, hi] = chunk_range(c);
            std::size_t at = chunk_voxels[c];
            for (std::size_t k = lo; k < hi; ++k)
                if (starts_voxel(k)) {
                    b.voxel_slot[at] = std::int32_t(b.sort_keys[k] >> 32);
                    b.voxel_begin[at] = crm_u32(k);
                    ++at;
                }
        }
    });
    b.voxel_begin[n_vox] = crm_u32(n);
}

bool has_groups(const Batch& b) {
    for (std::uint32_t g : b.ray_group)
        if (g != 0) return true;
    return false;
}

void ray_pass_host(const MapImpl& map, Batch& b, bool parallel, SampleCombination combination) {
    b.none_steps = 0;
    if (!has_groups(b)) {
        for_range(b.rays.size(), kRayGrain, parallel, [&](std::size_t begin, std::size_t end) {
            for (std::size_t i = begin; i < end; ++i)
                crm_ray_factors(b.rays[i], b.steps.data(), map.mean.data(), b.scratch.data(), b.factors.data());
        });
        return;
    }
    // Pose-sample groups. Work units: independent rays, and whole groups.
    std::vector<std::size_t> unit_begin;
    for (std::size_t r = 0; r < b.rays.size(); ++r)
        if (r == 0 || b.ray_group[r] == 0 || b.ray_group[r] != b.ray_group[r - 1]) unit_begin.push_back(r);
    const std::size_t units = unit_begin.size();
    unit_begin.push_back(b.rays.size());
    const bool marginal = combination == SampleCombination::Marginal;
    b.slope.resize(b.steps.size());
    b.step_unit.resize(b.steps.size());
    b.unit_evidence.resize(units);
    const crm_factor skip{0.0f, CRM_SKIP_B}, none{0.0f, CRM_NONE_B};
    auto valid = [](double evidence) { return evidence > 0.0 && evidence < 1e300; };
    // Pass 1, per unit: an independent ray's factors (crm_ray_factors); a group's samples' slopes A_jl
    // and evidence η_j (crm_ray_slopes), then either each sample's tempered factor per step, or the
    // weighted slopes ω_j A_jl and the group's total evidence E = Σ_j ω_j η_j for pass 2.
    for_range(units, kRayGrain, parallel, [&](std::size_t begin, std::size_t end) {
        for (std::size_t u = begin; u < end; ++u) {
            const std::size_t r0 = unit_begin[u], r1 = unit_begin[u + 1];
            if (b.ray_group[r0] == 0) {
                const crm_ray& ray = b.rays[r0];
                crm_ray_factors(ray, b.steps.data(), map.mean.data(), b.scratch.data(), b.factors.data());
                std::fill_n(b.step_unit.begin() + ray.step_begin, ray.step_count, kNoUnit);
                continue;
            }
            double evidence = 0.0;
            for (std::size_t r = r0; r < r1; ++r) {
                const crm_ray& ray = b.rays[r];
                const double w = b.ray_weight[r];
                const double eta = crm_ray_slopes(ray, b.steps.data(), map.mean.data(), b.scratch.data(), b.slope.data());
                evidence += w * eta;
                for (crm_u32 k = ray.step_begin; k < ray.step_begin + ray.step_count; ++k) {
                    b.step_unit[k] = crm_u32(u);
                    if (marginal)
                        b.slope[k] *= w;
                    else
                        b.factors[k] = valid(eta) ? crm_tempered_factor(b.slope[k], eta, w, double(map.mean[std::size_t(b.steps[k].slot)]))
                                                  : skip;
                }
            }
            b.unit_evidence[u] = evidence;
        }
    });
    if (!marginal) return;
    // Pass 2, per voxel: its steps are in step order (bucket_by_voxel sorts stably), and a group's steps
    // are contiguous, so a group's steps on one voxel form one run. The run's weighted slopes sum to
    // A_l; the voxel's marginal factor E + A_l (x − m̂) goes on the run's first step, CRM_NONE_B on the
    // others.
    tbb::combinable<std::size_t> none_total([] { return std::size_t(0); });
    for_range(b.voxel_slot.size(), kVoxelGrain, parallel, [&](std::size_t begin, std::size_t end) {
        std::size_t none_count = 0;
        for (std::size_t v = begin; v < end; ++v) {
            const double m = double(map.mean[std::size_t(b.voxel_slot[v])]);
            for (crm_u32 i = b.voxel_begin[v]; i < b.voxel_begin[v + 1];) {
                const crm_u32 first = b.order[i], u = b.step_unit[first];
                if (u == kNoUnit) {
                    ++i;
                    continue;
                }
                double slope = b.slope[first];
                crm_u32 j = i + 1;
                for (; j < b.voxel_begin[v + 1] && b.step_unit[b.order[j]] == u; ++j) {
                    slope += b.slope[b.order[j]];
                    b.factors[b.order[j]] = none;
                    ++none_count;
                }
                b.factors[first] = valid(b.unit_evidence[u]) ? crm_marginal_factor(slope, b.unit_evidence[u], m) : skip;
                i = j;
            }
        }
        none_total.local() += none_count;
    });
    b.none_steps = none_total.combine(std::plus<std::size_t>());
}

void FrameEvidence::clear() {
    for (std::int32_t s : slot) entry_of_slot[std::size_t(s)] = -1;
    slot.clear();
    key.clear();
    sum_a.clear();
    sum_b.clear();
    count.clear();
}

std::size_t gather_frame_evidence(const MapImpl& map, const Batch& b, FrameEvidence& f, bool parallel) {
    if (f.entry_of_slot.size() < map.size()) f.entry_of_slot.resize(map.size(), -1);
    const std::size_t n_vox = b.num_voxels();
    // Entries for the voxels new to this frame, serially; then each voxel's factors, in parallel over
    // voxels (a voxel is one entry, and its factors are summed in ray order whatever the partitioning).
    for (std::size_t v = 0; v < n_vox; ++v) {
        const auto slot = std::size_t(b.voxel_slot[v]);
        if (f.entry_of_slot[slot] >= 0) continue;
        if (f.slot.size() >= std::size_t(INT32_MAX)) throw ConfigError("a frame reaches more than 2^31 - 1 voxels");
        f.entry_of_slot[slot] = std::int32_t(f.slot.size());
        f.slot.push_back(std::int32_t(slot));
        f.key.push_back(b.keys[b.order[b.voxel_begin[v]]]);
        f.sum_a.push_back(0.0);
        f.sum_b.push_back(0.0);
        f.count.push_back(0);
    }
    const bool groups = has_groups(b);
    tbb::combinable<std::size_t> skipped_total([] { return std::size_t(0); });
    for_range(n_vox, kVoxelGrain, parallel, [&](std::size_t begin, std::size_t end) {
        std::size_t skipped = 0;
        for (std::size_t v = begin; v < end; ++v) {
            const auto slot = std::size_t(b.voxel_slot[v]);
            const auto e = std::size_t(f.entry_of_slot[slot]);
            const double m = double(map.mean[slot]);
            double sum_a = f.sum_a[e], sum_b = f.sum_b[e];
            crm_u32 count = f.count[e], last_unit = kNoUnit;
            for (crm_u32 i = b.voxel_begin[v]; i < b.voxel_begin[v + 1]; ++i) {
                const crm_u32 k = b.order[i];
                double a_hat = 0.0, b_hat = 0.0;
                if (!crm_normalised_terms(b.factors[k], m, &a_hat, &b_hat)) {
                    skipped += b.factors[k].b == CRM_SKIP_B;
                    continue;
                }
                const crm_u32 unit = groups ? b.step_unit[k] : kNoUnit;
                if (unit != kNoUnit && unit == last_unit) {
                    // Another sample of the same measurement (tempered samples): 1 + Σ_j (f̂_j − 1).
                    sum_a += a_hat;
                    sum_b += b_hat - 1.0;
                } else {
                    sum_a += a_hat;
                    sum_b += b_hat;
                    ++count;
                }
                last_unit = unit;
            }
            f.sum_a[e] = sum_a;
            f.sum_b[e] = sum_b;
            f.count[e] = count;
        }
        skipped_total.local() += skipped;
    });
    return skipped_total.combine(std::plus<std::size_t>());
}

void frame_evidence_batch(const FrameEvidence& f, std::uint32_t rays, Batch& b, bool parallel) {
    std::size_t total = 0;
    for (crm_u32 c : f.count) total += std::min<std::size_t>(c, rays);
    if (total > std::size_t(UINT32_MAX)) throw ConfigError("a frame's evidence holds more than 2^32 voxel updates");
    b.rays.clear();
    b.ray_group.clear();
    b.none_steps = 0;
    b.keys.resize(total);
    b.steps.resize(total);
    std::size_t k = 0;
    for (std::size_t e = 0; e < f.size(); ++e)
        for (std::size_t r = 0; r < std::min<std::size_t>(f.count[e], rays); ++r, ++k) {
            b.keys[k] = f.key[e];
            b.steps[k] = crm_step{f.slot[e], 0.0f};
        }
    bucket_by_voxel(b, parallel);
    k = 0;
    for (std::size_t e = 0; e < f.size(); ++e) {
        const std::size_t reps = std::min<std::size_t>(f.count[e], rays);
        if (reps == 0) continue;
        const crm_factor mean = crm_frame_factor(f.sum_a[e], f.sum_b[e], double(f.count[e]));
        for (std::size_t r = 0; r < reps; ++r) b.factors[k++] = mean;
    }
}

namespace {

// K2 of one voxel's histogram (pool slot h) in the map's storage; `var` may be null (not cached).
int update_histogram(MapImpl& map, std::size_t h, const crm_factor* factors, const crm_u32* order, int count, float* mean,
                     float* var) {
    const int n = map.options.levels;
    const float* level = map.levels.data();
    switch (map.pool.storage()) {
    case BeliefStorage::Float16: return crm_update_voxel_f16(map.pool.f16(h), level, n, factors, order, count, mean, var);
    case BeliefStorage::Log8:
        return crm_update_voxel_log8(map.pool.bytes(h), level, n, log8_table(), factors, order, count, mean, var);
    default: return crm_update_voxel(map.pool.f32(h), level, n, factors, order, count, mean, var);
    }
}

}  // namespace

void belief_pass_host(MapImpl& map, Batch& b, bool parallel, BatchCounts& counts) {
    const int n_levels = map.options.levels;
    const bool tiered = map.tiered();
    const double tolerance = map.options.compact_tolerance;
    const std::size_t n_vox = b.voxel_slot.size();
    if (tiered) {
        b.tier_taken.resize(n_vox);
        b.tier_promote.assign(n_vox, 0);
    }
    tbb::combinable<std::size_t> skipped_total([] { return std::size_t(0); });
    for_range(n_vox, kVoxelGrain, parallel, [&](std::size_t begin, std::size_t end) {
        std::size_t skipped = 0;
        const std::size_t record_bytes = map.pool.record_bytes();
        // Compact voxels that took all their factors wait here, up to CRM_COMPACT_BATCH, for the means and
        // bounds of their beliefs (the values crm_update_compact gives one at a time).
        CompactBatch<std::size_t> waiting;  // tag: the touched voxel
        auto settle = [&](const crm_compact* records, const std::size_t* voxel, int n) {
            float means[CRM_COMPACT_BATCH];
            double bounds[CRM_COMPACT_BATCH];
            map.compact_stats(records, n, means, nullptr, bounds, nullptr);
            for (int r = 0; r < n; ++r) {
                map.mean[std::size_t(b.voxel_slot[voxel[r]])] = means[r];
                b.tier_promote[voxel[r]] = (unsigned char)crm_compact_promotes(bounds[r], tolerance);
            }
        };
        // Two stages ahead: the voxel's per-slot words (mean, variance, histogram index) and its first
        // factors 2·kPrefetchAhead voxels ahead, then, kPrefetchAhead ahead, the record that its (by then
        // cached) histogram index names. A record prefetched in the same step as the index it depends
        // on waits for that index's miss, and the loop with it.
        auto index_ahead = [&](std::size_t v) {
            const auto slot = std::size_t(b.voxel_slot[v]);
            prefetch(&map.mean[slot], sizeof(float));
            if (map.caches_variance()) prefetch(&map.var[slot], sizeof(float));
            if (tiered) prefetch(&map.hist[slot], sizeof(std::int32_t));
            const crm_u32* order = b.order.data() + b.voxel_begin[v];
            const crm_u32 count = std::min<crm_u32>(b.voxel_begin[v + 1] - b.voxel_begin[v], 4);
            for (crm_u32 k = 0; k < count; ++k) CRM_PREFETCH_READ(&b.factors[order[k]]);  // read only
        };
        auto record_ahead = [&](std::size_t v) {
            const auto slot = std::size_t(b.voxel_slot[v]);
            const std::int32_t h = map.hist_slot(slot);
            if (h >= 0)
                prefetch(map.pool.bytes(std::size_t(h)), record_bytes);
            else
                prefetch(&map.compact[slot], sizeof(crm_compact));
        };
        constexpr std::size_t kIndexAhead = 2 * kPrefetchAhead;
        for (std::size_t v = begin; v < std::min(end, begin + kIndexAhead); ++v) index_ahead(v);
        for (std::size_t v = begin; v < std::min(end, begin + kPrefetchAhead); ++v) record_ahead(v);
        for (std::size_t v = begin; v < end; ++v) {
            if (v + kIndexAhead < end) index_ahead(v + kIndexAhead);
            if (v + kPrefetchAhead < end) record_ahead(v + kPrefetchAhead);
            const auto slot = std::size_t(b.voxel_slot[v]);
            const crm_u32* order = b.order.data() + b.voxel_begin[v];
            const int count = int(b.voxel_begin[v + 1] - b.voxel_begin[v]);
            float* mean = &map.mean[slot];
            float* var = map.caches_variance() ? &map.var[slot] : nullptr;  // compact modes cache no variance
            const std::int32_t h = map.hist_slot(slot);
            if (h >= 0) {
                skipped += std::size_t(update_histogram(map, std::size_t(h), b.factors.data(), order, count, mean, var));
                continue;
            }
            // A compact voxel: its simple factors are sums into its record and up to CRM_COMPACT_LINES
            // others its lines; the first factor beyond that, or a bound beyond the tolerance, promotes it
            // below (crm_update_compact, with the statistics CRM_COMPACT_BATCH voxels at a time).
            int n_skipped = 0;
            const int taken = crm_compact_absorb(&map.compact[slot], b.factors.data(), order, count, tolerance, map.tier_table.data(),
                                                 map.levels.data(), n_levels, &n_skipped);
            b.tier_taken[v] = crm_u32(taken);
            skipped += std::size_t(n_skipped);
            if (taken < count) {
                b.tier_promote[v] = 1;
                continue;
            }
            waiting.push(map.compact[slot], v, settle);
        }
        waiting.flush(settle);
        skipped_total.local() += skipped;
    });
    std::size_t skipped = skipped_total.combine(std::plus<std::size_t>());
    if (tiered) skipped += promote_voxels(map, b, parallel);
    counts.updates_skipped += skipped;
    counts.voxel_updates += b.steps.size() - skipped - b.none_steps;
}

std::size_t promote_voxels(MapImpl& map, Batch& b, bool parallel) {
    // Histogram slots in ascending voxel order, so every backend lays the pool out alike; then each
    // promoted voxel's compact belief is materialised into its histogram and the factors it did not
    // take are applied there, in order.
    b.promoted.clear();
    for (std::size_t v = 0; v < b.voxel_slot.size(); ++v)
        if (b.tier_promote[v]) b.promoted.push_back(crm_u32(v));
    if (b.promoted.empty()) return 0;
    std::vector<std::int32_t> slots(b.promoted.size());
    for (std::size_t k = 0; k < slots.size(); ++k) slots[k] = b.voxel_slot[b.promoted[k]];
    map.assign_histograms(slots.data(), slots.size());
    tbb::combinable<std::size_t> skipped_total([] { return std::size_t(0); });
    // Fetched ahead in three stages: the promoted voxel's words of the batch (its slot, where its factors
    // begin, how many its record took: a few promoted voxels among many touched ones, so these too lie
    // apart), then its record, its mean and where the factors it did not take are listed, then those
    // factors (the voxels lie at random slots, their factors at random steps: each would wait on DRAM in
    // turn).
    auto voxel_ahead = [&](std::size_t k) {
        const std::size_t v = b.promoted[k];
        CRM_PREFETCH_READ(&b.voxel_slot[v]);
        CRM_PREFETCH_READ(&b.voxel_begin[v]);
        CRM_PREFETCH_READ(&b.tier_taken[v]);
    };
    auto listed_ahead = [&](std::size_t k) {
        const std::size_t v = b.promoted[k];
        const auto slot = std::size_t(b.voxel_slot[v]);
        prefetch(&map.compact[slot], sizeof(crm_compact));
        prefetch(&map.mean[slot], sizeof(float));
        CRM_PREFETCH_READ(b.order.data() + b.voxel_begin[v] + b.tier_taken[v]);
    };
    auto factors_ahead = [&](std::size_t k) {
        const std::size_t v = b.promoted[k];
        const crm_u32* order = b.order.data() + b.voxel_begin[v] + b.tier_taken[v];
        const crm_u32 count = std::min<crm_u32>(b.voxel_begin[v + 1] - b.voxel_begin[v] - b.tier_taken[v], 4);
        for (crm_u32 i = 0; i < count; ++i) CRM_PREFETCH_READ(&b.factors[order[i]]);
    };
    constexpr std::size_t kListedAhead = 2 * kPrefetchAhead, kVoxelAhead = 3 * kPrefetchAhead;
    for_range(b.promoted.size(), 64, parallel, [&](std::size_t begin, std::size_t end) {
        std::size_t skipped = 0;
        float p[CRM_MAX_LEVELS];
        for (std::size_t k = begin; k < std::min(end, begin + kVoxelAhead); ++k) voxel_ahead(k);
        for (std::size_t k = begin; k < std::min(end, begin + kListedAhead); ++k) listed_ahead(k);
        for (std::size_t k = begin; k < std::min(end, begin + kPrefetchAhead); ++k) factors_ahead(k);
        for (std::size_t k = begin; k < end; ++k) {
            if (k + kVoxelAhead < end) voxel_ahead(k + kVoxelAhead);
            if (k + kListedAhead < end) listed_ahead(k + kListedAhead);
            if (k + kPrefetchAhead < end) factors_ahead(k + kPrefetchAhead);
            const std::size_t v = b.promoted[k];
            const auto slot = std::size_t(b.voxel_slot[v]);
            const auto h = std::size_t(map.hist[slot]);
            map.expand(map.compact[slot], p);
            map.pool.write(h, p);
            const int taken = int(b.tier_taken[v]);
            const int count = int(b.voxel_begin[v + 1] - b.voxel_begin[v]);
            float* mean = &map.mean[slot];
            if (taken < count) {
                skipped += std::size_t(update_histogram(map, h, b.factors.data(), b.order.data() + b.voxel_begin[v] + taken,
                                                        count - taken, mean, nullptr));
            } else {
                map.pool.read(h, p);  // the statistics of the belief as stored (encoded for compact storage)
                crm_belief_stats(p, map.levels.data(), map.options.levels, mean, nullptr);
            }
        }
        skipped_total.local() += skipped;
    });
    return skipped_total.combine(std::plus<std::size_t>());
}

}  // namespace detail
}  // namespace crmap
