/*
 * crm_types.h: the plain data that crosses between the host and the kernels of crm_math.h (rays,
 * steps, factors), with one layout for C++ and OpenCL C. Public: the engine's API forms crm_ray values.
 */
#ifndef CRMAP_KERNELS_CRM_TYPES_H
#define CRMAP_KERNELS_CRM_TYPES_H

#if defined(__OPENCL_VERSION__)
typedef uint crm_u32;
typedef int crm_i32;
typedef ushort crm_u16;
typedef long crm_i64;
#else
#include <cstdint>
typedef std::uint32_t crm_u32;
typedef std::int32_t crm_i32;
typedef std::uint16_t crm_u16;
typedef std::int64_t crm_i64;
#endif

/* Largest number of occupancy levels a map may have (crm.md §1: N is a map parameter). Bounded so a
 * kernel can keep one belief in a private array. */
#define CRM_MAX_LEVELS 256

/* (ours) No mass is ever stored below this value. A level at exactly zero could never regain mass
 * (every update is multiplicative), so evidence against it would become irreversible; and a floor
 * above FLT_MIN keeps subnormal numbers out of the beliefs, so devices that flush them agree with
 * those that do not. The floor adds at most N·1e-30 to a belief whose sum is 1. */
#define CRM_MASS_FLOOR 1e-30f

/* How a map stores its beliefs. FLOAT32: N float32 masses. FLOAT16: N IEEE binary16 masses
 * relative to the belief's largest (crm_encode_f16). LOG8: one scale byte and N 8-bit codes of
 * ln(largest / mass) (crm_encode_log8). */
#define CRM_STORAGE_FLOAT32 0
#define CRM_STORAGE_FLOAT16 1
#define CRM_STORAGE_LOG8 2

/* The 8-bit log mode's code steps: scale s codes ln(largest / mass) in steps of CRM_LOG8_STEP0 · 2^s
 * nats, so code 255 spans 4 (s = 0) to 64 (s = 4) nats below the largest mass. */
#define CRM_LOG8_SCALES 5
#define CRM_LOG8_STEP0 0.015625 /* 1/64 nat */
/* Entries of the 8-bit log mode's decode table (256 per scale), and its number of dither offsets. */
#define CRM_LOG8_TABLE (CRM_LOG8_SCALES * 256)
#define CRM_LOG8_DITHERS 16

/* Kinds of ray measurement (crm.md §2 step 2). */
#define CRM_RAY_RANGE 0     /* a return at range z (LiDAR and other range sensors, crm.md §3) */
#define CRM_RAY_NO_RETURN 1 /* nothing came back within range: only c = ∞ explains it */
#define CRM_RAY_DISPARITY 2 /* a stereo or depth-camera return measured as disparity (crm.md §3) */

/* One ray's measurement and forward model, evaluated on the host by the sensors layer (crm.md §3).
 * p(z | c = l) = gauss_scale · exp(−(z − μ_l)² · inv_two_var) + spurious, p(z | c = ∞) = spurious,
 * where gauss_scale = (1 − ε)/(σ √(2π)), inv_two_var = 1/(2 σ²) and spurious = ε / z_max, all in the
 * measurement's own space:
 *   CRM_RAY_RANGE      z is the range (m), μ_l = r_l, σ = σ_eff (m);
 *   CRM_RAY_DISPARITY  z is the disparity (px), μ_l = focal_baseline / r_l, σ in px: the camera sees
 *                      fb / depth, and depth = r · cos θ along a ray at θ from the optical axis, so the
 *                      host passes focal_baseline = f·b / cos θ (px·m).
 * The layout is shared with OpenCL buffers: doubles first, no implicit padding. */
typedef struct crm_ray {
    double z;           /* the measurement: range (m) or disparity (px) */
    double inv_two_var; /* 1 / (2 σ²), in the measurement's units */
    double gauss_scale; /* (1 − ε) / (σ √(2π)) */
    double spurious;    /* ε / z_max (or ε / d_max for disparity) */
    double focal_baseline; /* f·b / cos θ (px·m) for CRM_RAY_DISPARITY; 0 otherwise */
    crm_u32 step_begin; /* index of this ray's first voxel in the step array */
    crm_u32 step_count; /* number of voxels the ray crosses */
    crm_i32 kind;       /* CRM_RAY_RANGE or CRM_RAY_NO_RETURN */
    crm_i32 reserved;   /* zero; keeps the struct a multiple of 8 bytes */
} crm_ray;
#if !defined(__OPENCL_VERSION__)
static_assert(sizeof(crm_ray) == 56, "crm_ray must have the same layout on the host and in OpenCL");
#endif

/* One ray as the opencl backend's device pipeline receives it (48 bytes): its direction, extent and
 * measurement, the sensor origin it starts from (an index into the batch's origins: the rays of one scan
 * share one) and its forward model (an index into the batch's distinct crm_ray models, whose z and step
 * fields the pipeline fills in). */
typedef struct crm_ray_in {
    double direction[3]; /* unit vector, world frame */
    double extent_m;     /* traverse [0, extent_m] along the ray */
    double z;            /* the measurement (crm_ray.z) */
    crm_u32 origin;      /* index of the origin (3 doubles, world frame, m) */
    crm_u32 model;       /* index of the forward model */
} crm_ray_in;
#if !defined(__OPENCL_VERSION__)
static_assert(sizeof(crm_ray_in) == 48, "crm_ray_in must have the same layout on the host and in OpenCL");
#endif

/* One voxel crossed by a ray: where its belief lives and the distance from the sensor to the
 * projection of the voxel's centre on the ray (crm.md §2: r_l). */
typedef struct crm_step {
    crm_i32 slot; /* the voxel's slot in the belief pool and in the mean cache */
    float r_m;    /* r_l (m) */
} crm_step;

/* One multiplicative update f(m) = max(0, a·m + b) of a belief (crm.md §2 step 5), scaled so that
 * max(f(0), f(1)) = 1. The scale is irrelevant: beliefs are renormalised after every factor. A factor
 * with b = CRM_SKIP_B (impossible for a real factor, whose b ≥ 0) marks an update to skip: its ray's
 * evidence vanished (crm.md §4). */
#define CRM_SKIP_B (-1.0f)
/* b = CRM_NONE_B marks a step that carries no update of its own (its voxel's update within a
 * pose-marginalised measurement is carried by another step). */
#define CRM_NONE_B (-2.0f)
typedef struct crm_factor {
    float a;
    float b;
} crm_factor;

/* A compact belief (the lean tier, crm_compact_expand): the evidence of a voxel that has so far received
 * only pass-throughs and near-identity factors (as sums while their series stays within its bound) and at
 * most CRM_COMPACT_LINES other factors (held exactly). Its belief is
 *   prior(m) · (1 − m)^passes · exp(tilt1·m − tilt2·m²/2 + odds1·t − odds2·t²/2) · ∏ line_i(m),
 * t = m / (1 − m), at every level below m = 1 (crm_compact_expand says what it holds at m = 1). Each
 * line_i is one factor held exactly, scaled to a largest value of 1 on [0, 1] (crm_line_value):
 *   line[i] = w > 0:  w + (1 − w)·m   (evidence of a stop: f ∝ 1 + x·m, x > 0, w = 1 / (1 + x));
 *   line[i] = −δ < 0: 1 − (1 − δ)·m  (a ray that partly passed: f ∝ (1 − m) + δ·m);
 *   line[i] = 0:      empty (slots fill in order).
 * All zero: the prior. */
#define CRM_COMPACT_LINES 4
typedef struct crm_compact {
    float passes; /* k: pass-throughs, f ∝ (1 − m) + δ·m with 0 ≤ δ ≤ tolerance */
    float tilt1;  /* Σ x over near-identity factors f ∝ 1 + x·m, |x| ≤ tolerance */
    float tilt2;  /* Σ x² */
    float odds1;  /* Σ δ over the pass-throughs */
    float odds2;  /* Σ δ² */
    float odds3;  /* Σ δ³ (the series bound, crm_compact_series_bound) */
    float line[CRM_COMPACT_LINES]; /* the factors held exactly, as above */
} crm_compact;
#if !defined(__OPENCL_VERSION__)
static_assert(sizeof(crm_compact) == 24 + 4 * CRM_COMPACT_LINES, "crm_compact must have the same layout on the host and in OpenCL");
#endif

#endif /* CRMAP_KERNELS_CRM_TYPES_H */
