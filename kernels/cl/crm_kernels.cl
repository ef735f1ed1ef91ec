/*
 * crm_kernels.cl: the OpenCL entry points of the batched pipeline (architecture.md). They only move
 * data between global and private memory and call the shared math of crm_math.h, which holds every
 * rule; the host backends call the same functions. CRM_N, the map's number of levels, is defined by
 * the host when it builds the program, so beliefs live in private arrays of known size.
 */
#include "crm_math.h"

/* K1: one work-item per ray, factors written in step order; step.slot indexes `step_mean`: the resident
 * map's means, or means the host gathered per step. */
__kernel void crm_k1(__global const crm_ray* rays, const uint n_rays, __global const crm_step* steps,
                     __global const float* step_mean, __global double* scratch, __global crm_factor* factors)
{
    const size_t i = get_global_id(0);
    if (i >= n_rays) return;
    crm_ray_factors(rays[i], steps, step_mean, scratch, factors);
}

/* The map's storage modes, as the host numbers them (BeliefStorage). */
#define CRM_STORAGE_F32 0
#define CRM_STORAGE_F16 1
#define CRM_STORAGE_LOG8 2

/* On a CPU device the work-items of a work-group run one after another on one core, which then waits on
 * memory for every belief it loads from a random place: there (the host defines CRM_PREFETCH_AHEAD when
 * it builds the program for a CPU device) K2 and the promotions fetch the records of the work-item
 * CRM_PREFETCH_AHEAD ahead, as the host's belief pass does. OpenCL's prefetch() does nothing on PoCL;
 * clang's __builtin_prefetch does. A GPU hides the latency with other work-items instead. Prefetching
 * changes no value. */
#if defined(CRM_PREFETCH_AHEAD) && defined(__clang__)
#define CRM_PREFETCHES 1
static void crm_prefetch(__global const void* p, size_t bytes)
{
    __global const uchar* c = (__global const uchar*)p;
    for (size_t off = 0; off < bytes; off += 64) __builtin_prefetch(c + off, 1, 3);
    __builtin_prefetch(c + bytes - 1, 1, 3);
}
#else
#define CRM_PREFETCHES 0
#endif

/* Bytes of one pool record in the map's storage. */
static size_t crm_record_bytes(int storage)
{
    return storage == CRM_STORAGE_F16 ? 2 * CRM_N : storage == CRM_STORAGE_LOG8 ? CRM_N + 1 : 4 * CRM_N;
}

/* K2 of the histogram at record h of a pool page, in place, in the map's storage; the statistics of the belief as
 * stored (var 0: not cached). Returns the factors skipped. */
static int crm_update_record(__global uchar* pool, int storage, size_t h, const float* level,
                             __global const crm_factor* factors, __global const uint* order, int count,
                             __global const float* log8_table, float* mean, float* var)
{
    __global uchar* bytes = pool + h * crm_record_bytes(storage);
    if (storage == CRM_STORAGE_F16)
        return crm_update_voxel_f16((__global ushort*)bytes, level, CRM_N, factors, order, count, mean, 0);
    if (storage == CRM_STORAGE_LOG8)
        return crm_update_voxel_log8(bytes, level, CRM_N, log8_table, factors, order, count, mean, 0);
    __global float* record = (__global float*)bytes;
    float p[CRM_N];
    for (int j = 0; j < CRM_N; ++j) p[j] = record[j];
    const int skipped = crm_update_voxel(p, level, CRM_N, factors, order, count, mean, var);
    for (int j = 0; j < CRM_N; ++j) record[j] = p[j];
    return skipped;
}

/* New voxels of a resident map, slots first .. first + count − 1: the all-zero compact record with the
 * lean tier; the prior's cached statistics. (Their histograms without the tier: crm_init_records.) */
__kernel void crm_init_voxels(const uint first, const uint count, const int tiered, __global float* mean,
                              __global float* var, const int caches_var, __global crm_compact* compact,
                              __global int* hist, const float prior_mean, const float prior_var)
{
    const size_t k = get_global_id(0);
    if (k >= count) return;
    const size_t s = first + k;
    if (tiered) {
        const crm_compact zero = {0.0f}; /* every member 0: no evidence */
        compact[s] = zero;
        hist[s] = -1;
    }
    mean[s] = prior_mean;
    if (caches_var) var[s] = prior_var;
}

/* The prior's record into records record_first .. record_first + count − 1 of `page`: work-item (w, r)
 * writes word w of record r (4-byte words, or bytes where the record size is not a multiple of 4), so
 * that neighbouring work-items write neighbouring words. */
__kernel void crm_init_records(__global uchar* page, const uint record_first, const uint count, const uint record_bytes,
                               __global const uchar* prior_record)
{
    const size_t w = get_global_id(0), r = get_global_id(1);
    if (r >= count) return;
    const size_t record = (size_t)record_first + r;
    if (record_bytes % 4 == 0) {
        if (w < record_bytes / 4)
            ((__global uint*)page)[record * (record_bytes / 4) + w] = ((__global const uint*)prior_record)[w];
    } else if (w < record_bytes) {
        page[record * record_bytes + w] = prior_record[w];
    }
}

/* K2 of a resident map: one work-item per touched voxel v = voxel_index[index_first + i] (slot
 * voxel_slot[v]), updated in place, its factors order[voxel_begin[v] .. voxel_begin[v + 1]) in ray order.
 * The belief pool lives in pages of device memory; one launch updates voxels whose histograms lie in one
 * page (`page`, first record page_first), or the compact voxels. (A CPU device runs crm_k2_mixed
 * instead.) Without the lean tier the voxel's histogram
 * is pool record slot. With it (hist given), a voxel with a histogram (hist[slot] ≥ 0) is updated there,
 * and a compact voxel takes its simple factors into its record (crm_update_compact): taken[v] says how
 * many, promote[v] whether it needs a histogram, which crm_promote then gives it. Skipped factors are
 * counted into *skipped_total. */
__kernel void crm_k2_resident(__global uchar* page, const uint page_first, const int storage, __global float* mean,
                              __global float* var, const int caches_var, __global crm_compact* compact,
                              __global const int* hist, const int tiered, const double tolerance,
                              __global const uint* voxel_index, const uint index_first, const uint n_voxels,
                              __global const int* voxel_slot, __global const uint* voxel_begin,
                              __global const uint* order, __global const crm_factor* factors,
                              __global const float* levels, __global const float* tier_table,
                              __global const float* log8_table, __global uint* taken, __global uchar* promote,
                              __global int* skipped_total)
{
    const size_t i = get_global_id(0);
    if (i >= n_voxels) return;
#if CRM_PREFETCHES
    if (i + CRM_PREFETCH_AHEAD < n_voxels) {
        const uint va = voxel_index[index_first + i + CRM_PREFETCH_AHEAD];
        const size_t sa = (size_t)voxel_slot[va];
        const int ha = tiered ? hist[sa] : (int)sa;
        if (ha >= 0)
            crm_prefetch(page + (size_t)(ha - (int)page_first) * crm_record_bytes(storage), crm_record_bytes(storage));
        else
            crm_prefetch(compact + sa, sizeof(crm_compact));
        crm_prefetch(mean + sa, sizeof(float));
        if (caches_var) crm_prefetch(var + sa, sizeof(float));
    }
#endif
    const uint v = voxel_index[index_first + i];
    float level[CRM_N];
    for (int j = 0; j < CRM_N; ++j) level[j] = levels[j];
    const size_t slot = (size_t)voxel_slot[v];
    const uint begin = voxel_begin[v];
    const int count = (int)(voxel_begin[v + 1] - begin);
    const int h = tiered ? hist[slot] : (int)slot;
    float m = 0.0f, var_value = 0.0f;
    int skipped = 0;
    if (h >= 0) {
        skipped = crm_update_record(page, storage, (size_t)(h - (int)page_first), level, factors, order + begin, count,
                                    log8_table, &m, caches_var ? &var_value : 0);
        mean[slot] = m;
        if (caches_var) var[slot] = var_value;
        if (tiered) promote[v] = 0;
    } else {
        int promoted = 0;
        taken[v] = (uint)crm_update_compact(compact + slot, tier_table, level, CRM_N, factors, order + begin, count,
                                            tolerance, &m, &skipped, &promoted);
        promote[v] = (uchar)promoted;
        if (!promoted) mean[slot] = m;
    }
    if (skipped) atomic_add(skipped_total, skipped);
}

/* Page p (0 .. 7) of a crm_k2_mixed launch. */
static __global uchar* crm_page8(uint p, __global uchar* page0, __global uchar* page1, __global uchar* page2,
                                 __global uchar* page3, __global uchar* page4, __global uchar* page5,
                                 __global uchar* page6, __global uchar* page7)
{
    return p == 0 ? page0 : p == 1 ? page1 : p == 2 ? page2 : p == 3 ? page3
         : p == 4 ? page4 : p == 5 ? page5 : p == 6 ? page6 : page7;
}

/* crm_k2_mixed's compact voxels that took all their factors, n ≤ CRM_COMPACT_BATCH of them: their means
 * (the records at slot waiting[r], touched voxel voxel[r]) and whether each promotes. */
static void crm_k2_settle(const crm_compact* records, const size_t* waiting, const uint* voxel, int n,
                          __global const float* tier_table, const float* level, const double tolerance,
                          __global float* mean, __global uchar* promote)
{
    float m[CRM_COMPACT_BATCH];
    double bound[CRM_COMPACT_BATCH];
    crm_compact_stats16(records, n, tier_table, level, CRM_N, tolerance, m, 0, bound, 0);
    for (int r = 0; r < n; ++r) {
        const int promoted = crm_compact_promotes(bound[r], tolerance);
        promote[voxel[r]] = (uchar)promoted;
        if (!promoted) mean[waiting[r]] = m[r];
    }
}

/* K2 on a CPU device, as the host's belief pass runs it: work-item i takes the touched voxels
 * v = W·i .. W·i + W − 1 (W = CRM_K2_MIXED_VOXELS) in voxel order, whatever their tier, so that no list
 * by page is needed. A
 * voxel with a histogram (hist[slot] ≥ 0, or every voxel without the lean tier) is updated in its pool
 * record when the record lies in one of this launch's pages: pages first_page .. first_page + n_pages − 1
 * of `records` records each, page0 .. page7 (a map with more pages takes one launch per eight). A compact
 * voxel (in the launch with first_page 0) takes its simple factors into its record (crm_compact_absorb);
 * the statistics of those that took them all are computed CRM_COMPACT_BATCH at a time (crm_compact_stats16),
 * as the host's belief pass gathers them: the values crm_k2_resident gives, with the vector units kept
 * busy where one record at a time would leave them waiting. taken[v], promote[v] and *skipped_total as
 * crm_k2_resident. */
__kernel void crm_k2_mixed(__global uchar* page0, __global uchar* page1, __global uchar* page2, __global uchar* page3,
                           __global uchar* page4, __global uchar* page5, __global uchar* page6, __global uchar* page7,
                           const uint first_page, const uint n_pages, const uint records, const int storage,
                           __global float* mean, __global float* var, const int caches_var, __global crm_compact* compact,
                           __global const int* hist, const int tiered, const double tolerance, const uint n_voxels,
                           __global const int* voxel_slot, __global const uint* voxel_begin, __global const uint* order,
                           __global const crm_factor* factors, __global const float* levels,
                           __global const float* tier_table, __global const float* log8_table, __global uint* taken,
                           __global uchar* promote, __global int* skipped_total)
{
    const size_t first = get_global_id(0) * CRM_K2_MIXED_VOXELS;
    if (first >= n_voxels) return;
    const size_t last = first + CRM_K2_MIXED_VOXELS < n_voxels ? first + CRM_K2_MIXED_VOXELS : n_voxels;
    const size_t record_bytes = crm_record_bytes(storage);
    const int with_compact = tiered && first_page == 0;
    float level[CRM_N];
    for (int j = 0; j < CRM_N; ++j) level[j] = levels[j];
    crm_compact records_waiting[CRM_COMPACT_BATCH];
    size_t waiting[CRM_COMPACT_BATCH];
    uint voxel[CRM_COMPACT_BATCH];
    int n_waiting = 0, skipped = 0;
    for (size_t v = first; v < last; ++v) {
#if CRM_PREFETCHES
        /* Two stages, as the host's belief pass: the histogram index and the first factors twice as far
         * ahead, then the record that the (by then cached) index names. */
        if (v + 2 * CRM_PREFETCH_AHEAD < n_voxels) {
            const uint va = v + 2 * CRM_PREFETCH_AHEAD;
            if (tiered) crm_prefetch(hist + voxel_slot[va], sizeof(int));
            const uint fa = voxel_begin[va], fn = voxel_begin[va + 1] - fa;
            for (uint k = 0; k < fn && k < 4; ++k) CRM_PREFETCH_READ(factors + order[fa + k]); /* read only */
        }
        if (v + CRM_PREFETCH_AHEAD < n_voxels) {
            const size_t sa = (size_t)voxel_slot[v + CRM_PREFETCH_AHEAD];
            const int ha = tiered ? hist[sa] : (int)sa;
            if (ha < 0) {
                crm_prefetch(compact + sa, sizeof(crm_compact));
            } else {
                const uint pa = (uint)ha / records - first_page;
                if (pa < n_pages) {
                    __global uchar* pp = crm_page8(pa, page0, page1, page2, page3, page4, page5, page6, page7);
                    crm_prefetch(pp + (size_t)((uint)ha % records) * record_bytes, record_bytes);
                }
            }
            crm_prefetch(mean + sa, sizeof(float));
            if (caches_var) crm_prefetch(var + sa, sizeof(float));
        }
#endif
        const size_t slot = (size_t)voxel_slot[v];
        const uint begin = voxel_begin[v];
        const int count = (int)(voxel_begin[v + 1] - begin);
        const int h = tiered ? hist[slot] : (int)slot;
        if (h >= 0) {
            const uint p = (uint)h / records - first_page;
            if (p >= n_pages) continue; /* another launch's page */
            __global uchar* page = crm_page8(p, page0, page1, page2, page3, page4, page5, page6, page7);
            float m = 0.0f, var_value = 0.0f;
            skipped += crm_update_record(page, storage, (size_t)((uint)h % records), level, factors, order + begin, count,
                                         log8_table, &m, caches_var ? &var_value : 0);
            mean[slot] = m;
            if (caches_var) var[slot] = var_value;
            if (tiered) promote[v] = 0;
            continue;
        }
        if (!with_compact) continue;
        const int t = crm_compact_absorb(compact + slot, factors, order + begin, count, tolerance, tier_table, level, CRM_N, &skipped);
        taken[v] = (uint)t;
        if (t < count) {
            promote[v] = 1;
            continue;
        }
        records_waiting[n_waiting] = compact[slot];
        waiting[n_waiting] = slot;
        voxel[n_waiting] = (uint)v;
        if (++n_waiting == CRM_COMPACT_BATCH) {
            crm_k2_settle(records_waiting, waiting, voxel, n_waiting, tier_table, level, tolerance, mean, promote);
            n_waiting = 0;
        }
    }
    if (n_waiting > 0) crm_k2_settle(records_waiting, waiting, voxel, n_waiting, tier_table, level, tolerance, mean, promote);
    if (skipped) atomic_add(skipped_total, skipped);
}

/* The lean tier's promotions of a resident map's batch: promoted voxel k (touched voxel promoted_voxel[k],
 * ascending) gets pool record first + k, as the host assigned it; its compact belief is materialised there
 * in the map's storage and the factors its record did not take are applied, as promote_voxels does on the
 * host. One launch covers k = k_first .. k_first + n − 1, whose records lie in one page (first record
 * page_first). */
__kernel void crm_promote(__global uchar* page, const uint page_first, const int storage, const uint record_bytes,
                          __global float* mean, __global const crm_compact* compact, __global int* hist,
                          const uint k_first, const uint n, __global const uint* promoted_voxel, const uint first,
                          __global const int* voxel_slot, __global const uint* voxel_begin, __global const uint* order,
                          __global const crm_factor* factors, __global const float* levels,
                          __global const float* tier_table, __global const float* log8_table,
                          __global const uint* taken, __global int* skipped_total)
{
    const size_t i = get_global_id(0);
    if (i >= n) return;
    const size_t k = k_first + i;
#if CRM_PREFETCHES
    if (i + CRM_PREFETCH_AHEAD < n) {
        const size_t sa = (size_t)voxel_slot[promoted_voxel[k + CRM_PREFETCH_AHEAD]];
        crm_prefetch(compact + sa, sizeof(crm_compact));
        crm_prefetch(mean + sa, sizeof(float));
        crm_prefetch(hist + sa, sizeof(int));
    }
#endif
    float level[CRM_N];
    for (int j = 0; j < CRM_N; ++j) level[j] = levels[j];
    const uint v = promoted_voxel[k];
    const size_t slot = (size_t)voxel_slot[v];
    const size_t h = (size_t)first + k;
    hist[slot] = (int)h;
    float p[CRM_N];
    crm_compact_expand(compact[slot], tier_table, level, CRM_N, p);
    __global uchar* record = page + (h - page_first) * record_bytes;
    if (storage == CRM_STORAGE_F16)
        crm_encode_f16(p, CRM_N, (__global ushort*)record);
    else if (storage == CRM_STORAGE_LOG8)
        crm_encode_log8(p, CRM_N, 0u, record);
    else
        for (int j = 0; j < CRM_N; ++j) ((__global float*)record)[j] = p[j];
    const uint begin = voxel_begin[v] + taken[v];
    const int rest = (int)(voxel_begin[v + 1] - begin);
    float m = 0.0f;
    if (rest > 0) {
        const int skipped =
            crm_update_record(page, storage, h - page_first, level, factors, order + begin, rest, log8_table, &m, 0);
        if (skipped) atomic_add(skipped_total, skipped);
    } else {
        /* The statistics of the belief as stored (decoded for float16 and log8). */
        if (storage == CRM_STORAGE_F16)
            crm_decode_f16((__global const ushort*)record, CRM_N, p);
        else if (storage == CRM_STORAGE_LOG8)
            crm_decode_log8(record, CRM_N, log8_table, p);
        crm_belief_stats(p, level, CRM_N, &m, 0);
    }
    mean[slot] = m;
}
