/*
 * crm_kernels.cl: the OpenCL entry points of the batched pipeline (architecture.md). They only move
 * data between global and private memory and call the shared math of crm_math.h, which holds every
 * rule; the host backends call the same functions. CRM_N, the map's number of levels, is defined by
 * the host when it builds the program, so beliefs live in private arrays of known size.
 */
#include "crm_math.h"

/* K1: one work-item per ray, factors written in step order. Means are gathered per step by the host
 * (step.slot indexes them). */
__kernel void crm_k1(__global const crm_ray* rays, const uint n_rays, __global const crm_step* steps,
                     __global const float* step_mean, __global double* scratch, __global crm_factor* factors)
{
    const size_t i = get_global_id(0);
    if (i >= n_rays) return;
    crm_ray_factors(rays[i], steps, step_mean, scratch, factors);
}

/* K2: one work-item per touched voxel: load its belief once, apply its factors (order[begin..end),
 * ray order) one by one with renormalisation, refresh mean and variance, write once. */
__kernel void crm_k2(__global float* beliefs, const uint n_voxels, __global const uint* voxel_begin,
                     __global const uint* order, __global const crm_factor* factors, __global const float* levels,
                     __global float* mean_out, __global float* var_out, __global int* skipped_out)
{
    const size_t v = get_global_id(0);
    if (v >= n_voxels) return;
    float p[CRM_N];
    float level[CRM_N];
    __global float* record = beliefs + v * CRM_N;
    for (int j = 0; j < CRM_N; ++j) {
        p[j] = record[j];
        level[j] = levels[j];
    }
    const uint begin = voxel_begin[v];
    const uint end = voxel_begin[v + 1];
    float mean, var;
    skipped_out[v] = crm_update_voxel(p, level, CRM_N, factors, order + begin, (int)(end - begin), &mean, &var);
    for (int j = 0; j < CRM_N; ++j) record[j] = p[j];
    mean_out[v] = mean;
    var_out[v] = var;
}

/* K2 for a map with float16 storage: the record holds N binary16 codes; the shared
 * crm_update_voxel_f16 decodes, updates in float32 and encodes, with integer conversions so every
 * backend stores the same bits. */
__kernel void crm_k2_f16(__global ushort* beliefs, const uint n_voxels, __global const uint* voxel_begin,
                         __global const uint* order, __global const crm_factor* factors, __global const float* levels,
                         __global float* mean_out, __global float* var_out, __global int* skipped_out)
{
    const size_t v = get_global_id(0);
    if (v >= n_voxels) return;
    float level[CRM_N];
    for (int j = 0; j < CRM_N; ++j) level[j] = levels[j];
    const uint begin = voxel_begin[v];
    const uint end = voxel_begin[v + 1];
    float mean; /* compact maps cache no variance: var_out is not written */
    skipped_out[v] = crm_update_voxel_f16(beliefs + v * CRM_N, level, CRM_N, factors, order + begin, (int)(end - begin),
                                          &mean, 0);
    mean_out[v] = mean;
}

/* K2 for a map with 8-bit log storage: records of 1 + N bytes; the host passes the decode
 * table (crm_log8_table) so every device reads the same values. */
__kernel void crm_k2_log8(__global uchar* beliefs, const uint n_voxels, __global const uint* voxel_begin,
                          __global const uint* order, __global const crm_factor* factors, __global const float* levels,
                          __global float* mean_out, __global float* var_out, __global int* skipped_out,
                          __global const float* log8_table)
{
    const size_t v = get_global_id(0);
    if (v >= n_voxels) return;
    float level[CRM_N];
    for (int j = 0; j < CRM_N; ++j) level[j] = levels[j];
    const uint begin = voxel_begin[v];
    const uint end = voxel_begin[v + 1];
    float mean;
    skipped_out[v] = crm_update_voxel_log8(beliefs + v * (CRM_N + 1), level, CRM_N, log8_table, factors, order + begin,
                                           (int)(end - begin), &mean, 0);
    mean_out[v] = mean;
}
