/*
 * crm_pipeline.cl: the opencl backend's device pipeline (architecture.md), for a map that lives in device
 * memory: a batch of rays is traversed, grouped by voxel and resolved to slots on the device, new voxels
 * are made there, and K1, K2 and the promotions of crm_kernels.cl follow. The host sends rays and reads
 * counters back.
 *
 * The device index. The map's voxels live in blocks of 8³ (OpenVDB's leaves of the host's index grid):
 * block b holds the slots of its 512 voxels at block_slots[512 b + offset] (−1: not stored), offset
 * (x & 7) << 6 | (y & 7) << 3 | (z & 7) as in an OpenVDB leaf. An open-addressing hash with linear
 * probing finds a block's number from its coordinates (voxel coordinates >> 3): table_id[p] (−1: empty)
 * and table_key[p]. The host keeps the table at most half full, so every probe ends.
 *
 * Batch keys. A voxel of the batch is named by a 64-bit key relative to the batch's base corner (a
 * multiple of 8 on each axis, from the host's bound on where the batch's rays go) with `bits` bits per
 * axis: the block's relative coordinates above, the offset within the block below. Sorting the steps by
 * key groups them by voxel (a stable sort keeps each voxel's steps in ray order, as K2 needs) and the
 * voxels by block.
 *
 * Every result is deterministic: the one placement that races, of blocks into the hash's entries, changes
 * where a block is found, never what. The scans and radix passes give each work-item a run of CRM_CHUNK
 * elements: simple and the same on every device, not the fastest sort a GPU could run (its loads are not
 * coalesced).
 */

/* Elements per work-item in the scans and radix passes (the host defines it when it builds the program). */
#ifndef CRM_CHUNK
#define CRM_CHUNK 256
#endif
/* Radix sort digits: 8 bits a pass. */
#define CRM_RADIX_DIGITS 256

/* ---- Exclusive prefix sums of uint arrays, in three launches -------------------------------------- */

/* Sum of each chunk of `in` into partial[g]. */
__kernel void crm_scan_sums(__global const uint* in, const uint n, __global uint* partial)
{
    const size_t g = get_global_id(0), lo = g * CRM_CHUNK;
    if (lo >= n) return;
    const size_t hi = min((size_t)n, lo + CRM_CHUNK);
    uint sum = 0;
    for (size_t k = lo; k < hi; ++k) sum += in[k];
    partial[g] = sum;
}

/* One work-item: the exclusive prefix of the m ≤ CRM_CHUNK chunk sums, in place; the total into
 * counters[at]. (The host scans more chunk sums than that in the same three launches, one level up.) */
__kernel void crm_scan_partials(__global uint* partial, const uint m, __global uint* counters, const uint at)
{
    if (get_global_id(0) != 0) return;
    uint sum = 0;
    for (uint g = 0; g < m; ++g) {
        const uint v = partial[g];
        partial[g] = sum;
        sum += v;
    }
    counters[at] = sum;
}

/* out[k] = Σ in[j < k]. */
__kernel void crm_scan_apply(__global const uint* in, const uint n, __global const uint* partial, __global uint* out)
{
    const size_t g = get_global_id(0), lo = g * CRM_CHUNK;
    if (lo >= n) return;
    const size_t hi = min((size_t)n, lo + CRM_CHUNK);
    uint sum = partial[g];
    for (size_t k = lo; k < hi; ++k) {
        const uint v = in[k];
        out[k] = sum;
        sum += v;
    }
}

/* ---- Traversal --------------------------------------------------------------------------------- */

/* The traversal of ray r at voxel edge s. */
static void crm_ray_dda(const crm_ray_in r, __global const double* origins, const double s, crm_dda* t)
{
    __global const double* o = origins + 3 * (size_t)r.origin;
    crm_dda_begin(t, o[0], o[1], o[2], r.direction[0], r.direction[1], r.direction[2], r.extent_m, s);
}

/* The steps of ray i, counted by running its traversal. */
__kernel void crm_count_steps(__global const crm_ray_in* rays, const uint n, __global const double* origins,
                              const double s, __global uint* count)
{
    const size_t i = get_global_id(0);
    if (i >= n) return;
    crm_dda t;
    crm_ray_dda(rays[i], origins, s, &t);
    int ijk[3];
    double r_m;
    uint c = 0;
    while (crm_dda_next(&t, ijk, &r_m)) ++c;
    count[i] = c;
}

static ulong crm_pack_key(const int* ijk, const int bx, const int by, const int bz, const uint bits)
{
    const uint x = (uint)(ijk[0] - bx), y = (uint)(ijk[1] - by), z = (uint)(ijk[2] - bz), bb = bits - 3;
    const ulong block = ((ulong)(x >> 3) << (2 * bb)) | ((ulong)(y >> 3) << bb) | (ulong)(z >> 3);
    return (block << 9) | (ulong)(((x & 7) << 6) | ((y & 7) << 3) | (z & 7));
}

/* The voxel of a key: ijk, its block's coordinates and its offset in the block. */
static void crm_unpack_key(const ulong key, const int bx, const int by, const int bz, const uint bits, int* ijk,
                           int* block, uint* offset)
{
    const uint bb = bits - 3;
    const ulong bmask = ((ulong)1 << bb) - 1;
    const ulong blk = key >> 9;
    const uint rx = (uint)((blk >> (2 * bb)) & bmask), ry = (uint)((blk >> bb) & bmask), rz = (uint)(blk & bmask);
    const uint off = (uint)(key & 511);
    /* The base is a multiple of 8, so base / 8 is exact and a block's coordinates are base / 8 + r. */
    block[0] = bx / 8 + (int)rx;
    block[1] = by / 8 + (int)ry;
    block[2] = bz / 8 + (int)rz;
    ijk[0] = block[0] * 8 + (int)(off >> 6);
    ijk[1] = block[1] * 8 + (int)((off >> 3) & 7);
    ijk[2] = block[2] * 8 + (int)(off & 7);
    *offset = off;
}

/* Ray i's traversal again, into its steps from begin[i]: each step's key, its index (the sort's value),
 * r_l and no slot yet; and its crm_ray (model `model`, measurement z, step range). */
__kernel void crm_traverse(__global const crm_ray_in* rays, const uint n, __global const double* origins,
                           __global const crm_ray* models, const double s, __global const uint* begin, const int bx,
                           const int by, const int bz, const uint bits, __global crm_ray* out, __global crm_step* steps,
                           __global ulong* keys, __global uint* vals)
{
    const size_t i = get_global_id(0);
    if (i >= n) return;
    const crm_ray_in r = rays[i];
    crm_dda t;
    crm_ray_dda(r, origins, s, &t);
    int ijk[3];
    double r_m;
    const uint first = begin[i];
    uint k = first;
    while (crm_dda_next(&t, ijk, &r_m)) {
        keys[k] = crm_pack_key(ijk, bx, by, bz, bits);
        vals[k] = k;
        crm_step step;
        step.slot = -1;
        step.r_m = (float)r_m;
        steps[k] = step;
        ++k;
    }
    crm_ray ray = models[r.model];
    ray.z = r.z;
    ray.step_begin = first;
    ray.step_count = k - first;
    out[i] = ray;
}

/* ---- A stable LSD radix sort of (key, value) pairs, 8 bits a pass -------------------------------- */

/* Chunk g's count of each digit at `shift`: counts[digit · chunks + g]. */
__kernel void crm_radix_count(__global const ulong* keys, const uint n, const uint shift, const uint chunks,
                              __global uint* counts)
{
    const size_t g = get_global_id(0);
    if (g >= chunks) return;
    for (uint d = 0; d < CRM_RADIX_DIGITS; ++d) counts[(size_t)d * chunks + g] = 0;
    const size_t lo = g * CRM_CHUNK, hi = min((size_t)n, lo + CRM_CHUNK);
    for (size_t k = lo; k < hi; ++k) ++counts[(size_t)((keys[k] >> shift) & (CRM_RADIX_DIGITS - 1)) * chunks + g];
}

/* Chunk g's pairs to their places: `place`, the exclusive prefix of the counts in digit-major order,
 * says where chunk g's first pair of each digit goes, after every smaller digit and after that digit's
 * pairs in earlier chunks; a chunk keeps its order, so the pass is stable. */
__kernel void crm_radix_scatter(__global const ulong* keys, __global const uint* vals, const uint n, const uint shift,
                                const uint chunks, __global uint* place, __global ulong* keys_out,
                                __global uint* vals_out)
{
    const size_t g = get_global_id(0);
    if (g >= chunks) return;
    const size_t lo = g * CRM_CHUNK, hi = min((size_t)n, lo + CRM_CHUNK);
    for (size_t k = lo; k < hi; ++k) {
        const ulong key = keys[k];
        const uint at = place[(size_t)((key >> shift) & (CRM_RADIX_DIGITS - 1)) * chunks + g]++;
        keys_out[at] = key;
        vals_out[at] = vals[k];
    }
}

/* ---- Voxels of the batch ------------------------------------------------------------------------- */

/* head[k] = 1 where sorted step k is its voxel's first. */
__kernel void crm_voxel_heads(__global const ulong* keys, const uint n, __global uint* head)
{
    const size_t k = get_global_id(0);
    if (k >= n) return;
    head[k] = (k == 0 || keys[k] != keys[k - 1]) ? 1u : 0u;
}

/* Touched voxel v (v = rank[k] of its head k, ascending by key): its key and the start of its steps in the
 * sorted order; voxel_begin[voxels] = n, with voxels = counters[at]. */
__kernel void crm_voxel_ranges(__global const ulong* keys, const uint n, __global const uint* head,
                               __global const uint* rank, __global const uint* counters, const uint at,
                               __global uint* voxel_begin, __global ulong* voxel_key)
{
    const size_t k = get_global_id(0);
    if (k >= n) return;
    if (k == 0) voxel_begin[counters[at]] = n;
    if (!head[k]) return;
    voxel_begin[rank[k]] = (uint)k;
    voxel_key[rank[k]] = keys[k];
}

static uint crm_block_hash(const int* b)
{
    uint h = (uint)b[0] * 0x9E3779B1u ^ (uint)b[1] * 0x85EBCA77u ^ (uint)b[2] * 0xC2B2AE3Du;
    h ^= h >> 15;
    h *= 0x2C1B3C6Du;
    h ^= h >> 12;
    return h;
}

/* The number of block b, −1 if the index has none. */
static int crm_find_block(__global const int4* table_key, __global const int* table_id, const uint mask, const int* b)
{
    for (uint p = crm_block_hash(b) & mask;; p = (p + 1) & mask) {
        const int id = table_id[p];
        if (id < 0) return -1;
        const int4 key = table_key[p];
        if (key.x == b[0] && key.y == b[1] && key.z == b[2]) return id;
    }
}

/* Enters block `id` (coordinates b, not in the table yet) into the table. Work-items that insert at
 * once insert distinct blocks, and nothing reads the table meanwhile: claiming an empty entry is all
 * the synchronisation needed. */
static void crm_insert_block(__global int4* table_key, __global int* table_id, const uint mask, const int* b,
                             const int id)
{
    uint p = crm_block_hash(b) & mask;
    while (atomic_cmpxchg(&table_id[p], -1, id) != -1) p = (p + 1) & mask;
    table_key[p] = (int4)(b[0], b[1], b[2], 0);
}

/* Blocks first .. first + count − 1 (block_keys) into the table: the index uploaded or grown (into an
 * empty table), or the blocks of voxels the host made. */
__kernel void crm_rehash(__global const int4* block_keys, const uint first, const uint count, __global int4* table_key,
                         __global int* table_id, const uint mask)
{
    const size_t k = get_global_id(0);
    if (k >= count) return;
    const int4 key = block_keys[first + k];
    const int b[3] = {key.x, key.y, key.z};
    crm_insert_block(table_key, table_id, mask, b, (int)(first + k));
}

/* floor(x / 8), and x's place in its block. */
static int crm_block_of(const int x) { return x >= 0 ? x / 8 : -((7 - x) / 8); }

/* Voxels the host made (voxels[v] = (i, j, k, slot)), their blocks already in the index: their slots into
 * the blocks. */
__kernel void crm_adopt_voxels(__global const int4* voxels, const uint n, __global const int4* table_key,
                               __global const int* table_id, const uint mask, __global int* block_slots)
{
    const size_t v = get_global_id(0);
    if (v >= n) return;
    const int4 x = voxels[v];
    const int b[3] = {crm_block_of(x.x), crm_block_of(x.y), crm_block_of(x.z)};
    const uint offset = (uint)(((x.x - 8 * b[0]) << 6) | ((x.y - 8 * b[1]) << 3) | (x.z - 8 * b[2]));
    const int id = crm_find_block(table_key, table_id, mask, b); /* inserted before this launch */
    if (id >= 0) block_slots[(size_t)id * 512 + offset] = x.w;
}

/* Touched voxel v's slot from the index (−1: a new voxel), whether it is new, and whether it is the first
 * touched voxel of a block the index does not hold yet (voxels of one block are consecutive). */
__kernel void crm_lookup_voxels(__global const ulong* voxel_key, const uint voxels, const int bx, const int by,
                                const int bz, const uint bits, __global const int4* table_key,
                                __global const int* table_id, const uint mask, __global const int* block_slots,
                                __global int* voxel_slot, __global uint* is_new, __global uint* is_new_block)
{
    const size_t v = get_global_id(0);
    if (v >= voxels) return;
    int ijk[3], b[3];
    uint offset;
    const ulong key = voxel_key[v];
    crm_unpack_key(key, bx, by, bz, bits, ijk, b, &offset);
    const int id = crm_find_block(table_key, table_id, mask, b);
    const int slot = id >= 0 ? block_slots[(size_t)id * 512 + offset] : -1;
    voxel_slot[v] = slot;
    is_new[v] = slot < 0 ? 1u : 0u;
    is_new_block[v] = (id < 0 && (v == 0 || (voxel_key[v - 1] >> 9) != (key >> 9))) ? 1u : 0u;
}

/* The new blocks: block first_block + rank[v] for each first voxel v of one, entered into the table with
 * its coordinates in block_keys (its slots were set to −1 by the host). */
__kernel void crm_insert_blocks(__global const ulong* voxel_key, const uint voxels, const int bx, const int by,
                                const int bz, const uint bits, __global const uint* is_new_block,
                                __global const uint* rank, const uint first_block, __global int4* table_key,
                                __global int* table_id, const uint mask, __global int4* block_keys)
{
    const size_t v = get_global_id(0);
    if (v >= voxels || !is_new_block[v]) return;
    int ijk[3], b[3];
    uint offset;
    crm_unpack_key(voxel_key[v], bx, by, bz, bits, ijk, b, &offset);
    const int id = (int)(first_block + rank[v]);
    block_keys[id] = (int4)(b[0], b[1], b[2], 0);
    crm_insert_block(table_key, table_id, mask, b, id);
}

/* The new voxels: slot first_slot + rank[v] for each new touched voxel v (ascending by key), into its
 * block's slots, the batch's voxel_slot and the log of voxels the host has not seen yet
 * (key_log[slot − log_first]). */
__kernel void crm_assign_voxels(__global const ulong* voxel_key, const uint voxels, const int bx, const int by,
                                const int bz, const uint bits, __global const uint* is_new, __global const uint* rank,
                                const uint first_slot, __global const int4* table_key, __global const int* table_id,
                                const uint mask, __global int* block_slots, __global int* voxel_slot,
                                __global int4* key_log, const uint log_first)
{
    const size_t v = get_global_id(0);
    if (v >= voxels || !is_new[v]) return;
    int ijk[3], b[3];
    uint offset;
    crm_unpack_key(voxel_key[v], bx, by, bz, bits, ijk, b, &offset);
    const int id = crm_find_block(table_key, table_id, mask, b); /* inserted before this launch */
    const int slot = (int)(first_slot + rank[v]);
    if (id >= 0) block_slots[(size_t)id * 512 + offset] = slot;
    voxel_slot[v] = slot;
    key_log[(uint)slot - log_first] = (int4)(ijk[0], ijk[1], ijk[2], 0);
}

/* Every step's slot: sorted step k belongs to touched voxel rank[k] + head[k] − 1, and is step vals[k]. */
__kernel void crm_step_slots(__global const uint* vals, const uint n, __global const uint* head,
                             __global const uint* rank, __global const int* voxel_slot, __global crm_step* steps)
{
    const size_t k = get_global_id(0);
    if (k >= n) return;
    steps[vals[k]].slot = voxel_slot[rank[k] + head[k] - 1];
}

/* ---- The belief pass's bookkeeping --------------------------------------------------------------- */

/* The pages (of 4,096) of slots and pool records a batch updates, for the host's next read-back; run
 * before K2, so the histogram index is the one before the batch (promotions are marked by the host). */
__kernel void crm_mark_dirty(__global const int* voxel_slot, const uint voxels, __global const int* hist,
                             const int tiered, __global uint* dirty_slots, __global uint* dirty_pool)
{
    const size_t v = get_global_id(0);
    if (v >= voxels) return;
    const int slot = voxel_slot[v];
    dirty_slots[(uint)slot >> 12] = 1u;
    const int h = tiered ? hist[slot] : slot;
    if (h >= 0) dirty_pool[(uint)h >> 12] = 1u;
}

/* The device pool page of touched voxel v's histogram (pages when it is compact). */
static uint crm_page_of(__global const int* voxel_slot, __global const int* hist, const int tiered, const uint records,
                        const uint pages, const size_t v)
{
    const int slot = voxel_slot[v];
    const int h = tiered ? hist[slot] : slot;
    return h < 0 ? pages : (uint)h / records;
}

/* The belief pass's order, as the host's K2 visits the voxels: touched voxel v's sort key (its page,
 * then its slot; slot_bits bits for the slot) and value v. */
__kernel void crm_voxel_order(__global const int* voxel_slot, const uint voxels, __global const int* hist,
                              const int tiered, const uint records, const uint pages, const uint slot_bits,
                              __global ulong* keys, __global uint* vals)
{
    const size_t v = get_global_id(0);
    if (v >= voxels) return;
    keys[v] = ((ulong)crm_page_of(voxel_slot, hist, tiered, records, pages, v) << slot_bits) | (ulong)(uint)voxel_slot[v];
    vals[v] = (uint)v;
}

/* Where each page's voxels start in the belief pass's order (sorted keys, page above slot_bits):
 * start[p] for p = 0 .. pages + 1, start[pages + 1] = n (page `pages`: the compact voxels). */
__kernel void crm_page_starts(__global const ulong* keys, const uint n, const uint slot_bits, const uint pages,
                              __global uint* start)
{
    const size_t k = get_global_id(0);
    if (k >= n) return;
    const uint p = (uint)(keys[k] >> slot_bits);
    const uint before = k == 0 ? 0 : (uint)(keys[k - 1] >> slot_bits) + 1;
    for (uint q = before; q <= p; ++q) start[q] = (uint)k;
    if (k == n - 1)
        for (uint q = p + 1; q <= pages + 1; ++q) start[q] = n;
}

/* K2's promotion flags as uint, for the scan. */
__kernel void crm_widen_flags(__global const uchar* flags, const uint n, __global uint* out)
{
    const size_t v = get_global_id(0);
    if (v >= n) return;
    out[v] = flags[v] ? 1u : 0u;
}

/* The promoted touched voxels, ascending: promoted[rank[v]] = v. */
__kernel void crm_list_flagged(__global const uint* flag, const uint n, __global const uint* rank, __global uint* out)
{
    const size_t v = get_global_id(0);
    if (v >= n || !flag[v]) return;
    out[rank[v]] = (uint)v;
}
