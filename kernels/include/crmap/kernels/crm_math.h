/*
 * crm_math.h: the one place where crmap's confidence-rich mapping math lives.
 *
 * This header is compiled twice from the same text: as C++ for the host backends (`sequential`, `cpu`)
 * and as OpenCL C by the OpenCL driver (PoCL on CPUs, a GPU driver elsewhere). Every rule of
 * docs/model.md §2 and §4 (crm.md's numbering) that touches a belief or a ray is written here once:
 *
 *   K1  crm_ray_factors()   one ray: cause prior, forward model, cause posterior, one linear factor
 *                           f(m) ∝ a·m + b per voxel crossed (crm.md §2 steps 1–5, §3).
 *   K2  crm_apply_factor()  one voxel: multiply the belief by one factor and renormalise.
 *       crm_belief_stats()  one voxel: the cached mean and variance (crm.md §1).
 *
 * Determinism (crm.md §4): floating-point contraction is off on both sides (the build passes
 * -ffp-contract=off, the OpenCL side has the pragma below), every fused multiply-add is written as
 * one (and the belief loops use none), the only transcendental function (exp) is implemented here
 * from +, ×, fma and an exact power of two, and divisions that matter are done in double, whose
 * division is correctly rounded on every OpenCL device that has fp64. The ray pass runs in double (cl_khr_fp64 is required); beliefs are
 * float32. With that, the host compilers and PoCL produce bit-identical beliefs.
 *
 * Nothing here allocates, prints or branches on the platform beyond the few macros below.
 */
#ifndef CRMAP_KERNELS_CRM_MATH_H
#define CRMAP_KERNELS_CRM_MATH_H

#if defined(__OPENCL_VERSION__)
#pragma OPENCL EXTENSION cl_khr_fp64 : enable
#pragma OPENCL FP_CONTRACT OFF
#define CRM_GLOBAL __global
#define CRM_FN static inline
#define CRM_M(f) f
/* Eight float lanes: OpenCL's float8 here, a GCC/Clang vector on the host (below). Only lane-wise
 * +, ×, comparison and selection are used, each correctly rounded on both sides. */
typedef float8 crm_f8;
#define CRM_F8_LOAD(ptr) vload8(0, (ptr))
#define CRM_F8_STORE(v, ptr) vstore8((v), 0, (ptr))
#define CRM_F8_SPLAT(x) ((float8)(x))
#define CRM_F8_SUM(v) ((((v).s0 + (v).s1) + ((v).s2 + (v).s3)) + (((v).s4 + (v).s5) + ((v).s6 + (v).s7)))
#define CRM_FLOAT_BITS(x) as_uint(x)
#define CRM_BITS_FLOAT(u) as_float(u)
/* Eight int32 lanes, with bit casts and conversions (float to int truncates toward zero). */
typedef uint8 crm_u8v;
typedef int8 crm_i8v;
#define CRM_F8_AS_U8(v) as_uint8(v)
#define CRM_U8_AS_F8(u) as_float8(u)
#define CRM_U8_AS_I8(u) as_int8(u)
#define CRM_I8_AS_U8(i) as_uint8(i)
#define CRM_I8_TO_F8(i) convert_float8(i)
#define CRM_F8_TO_I8(v) convert_int8(v)
#define CRM_I8_STORE(v, ptr) vstore8((v), 0, (ptr))
/* Eight lanes of 0..255 as eight bytes. */
#define CRM_I8_STORE_BYTES(v, ptr) vstore8(convert_uchar8(v), 0, (ptr))
#define CRM_U8_IOTA ((uint8)(0u, 1u, 2u, 3u, 4u, 5u, 6u, 7u))
/* Sixteen float lanes and their int32 lanes (crm_compact_stats16: one record per lane). */
typedef float16 crm_fx16;
typedef uint16 crm_ux16;
typedef int16 crm_ix16;
#define CRM_FX16_LOAD(ptr) vload16(0, (ptr))
#define CRM_FX16_STORE(v, ptr) vstore16((v), 0, (ptr))
#define CRM_FX16_SPLAT(x) ((float16)(x))
#define CRM_FX16_AS_U(v) as_uint16(v)
#define CRM_UX16_AS_F(u) as_float16(u)
#define CRM_UX16_AS_I(u) as_int16(u)
#define CRM_IX16_AS_U(i) as_uint16(i)
#define CRM_IX16_TO_F(i) convert_float16(i)
#define CRM_FX16_TO_I(v) convert_int16(v)
/* A belief in private memory: the map's N levels (the host defines CRM_N when it builds the program). */
#define CRM_BELIEF_CAPACITY CRM_N
#else
#include <cmath>
#include <cstdint>
#include <cstring>
#define CRM_GLOBAL
#define CRM_FN static inline
#define CRM_M(f) std::f
/* Vector arguments and returns of these static inline functions never cross an ABI boundary. */
#if defined(__GNUC__) && !defined(__clang__)
#pragma GCC diagnostic push
#pragma GCC diagnostic ignored "-Wpsabi"
/* The compact K2s fill their private belief through vector stores (F16C, table reads) that GCC's
 * flow analysis does not follow under -fsanitize=address: a false "may be used uninitialized". */
#pragma GCC diagnostic ignored "-Wmaybe-uninitialized"
#elif defined(__clang__)
#pragma clang diagnostic push
#pragma clang diagnostic ignored "-Wpsabi"
#endif
typedef float crm_f8 __attribute__((vector_size(32)));
static inline crm_f8 crm_f8_load(const float* p) { crm_f8 v; std::memcpy(&v, p, sizeof v); return v; }
static inline void crm_f8_store(crm_f8 v, float* p) { std::memcpy(p, &v, sizeof v); }
#define CRM_F8_LOAD(ptr) crm_f8_load(ptr)
#define CRM_F8_STORE(v, ptr) crm_f8_store((v), (ptr))
#define CRM_F8_SPLAT(x) (crm_f8{} + (x))
#define CRM_F8_SUM(v) ((((v)[0] + (v)[1]) + ((v)[2] + (v)[3])) + (((v)[4] + (v)[5]) + ((v)[6] + (v)[7])))
typedef std::uint32_t crm_u8v __attribute__((vector_size(32)));
typedef std::int32_t crm_i8v __attribute__((vector_size(32)));
#define CRM_F8_AS_U8(v) ((crm_u8v)(v))
#define CRM_U8_AS_F8(u) ((crm_f8)(u))
#define CRM_U8_AS_I8(u) ((crm_i8v)(u))
#define CRM_I8_AS_U8(i) ((crm_u8v)(i))
#define CRM_I8_TO_F8(i) __builtin_convertvector((i), crm_f8)
#define CRM_F8_TO_I8(v) __builtin_convertvector((v), crm_i8v)
#define CRM_I8_STORE(v, ptr)                                                                            \
    do {                                                                                                \
        const crm_i8v crm_i8_store_ = (v);                                                              \
        std::memcpy((ptr), &crm_i8_store_, sizeof crm_i8_store_);                                       \
    } while (0)
typedef std::uint8_t crm_b8 __attribute__((vector_size(8)));
#define CRM_I8_STORE_BYTES(v, ptr)                                                                      \
    do {                                                                                                \
        const crm_b8 crm_b8_store_ = __builtin_convertvector((v), crm_b8);                              \
        std::memcpy((ptr), &crm_b8_store_, sizeof crm_b8_store_);                                       \
    } while (0)
#define CRM_U8_IOTA (crm_u8v{0u, 1u, 2u, 3u, 4u, 5u, 6u, 7u})
typedef float crm_fx16 __attribute__((vector_size(64)));
typedef std::uint32_t crm_ux16 __attribute__((vector_size(64)));
typedef std::int32_t crm_ix16 __attribute__((vector_size(64)));
static inline crm_fx16 crm_fx16_load(const float* p) { crm_fx16 v; std::memcpy(&v, p, sizeof v); return v; }
static inline void crm_fx16_store(crm_fx16 v, float* p) { std::memcpy(p, &v, sizeof v); }
#define CRM_FX16_LOAD(ptr) crm_fx16_load(ptr)
#define CRM_FX16_STORE(v, ptr) crm_fx16_store((v), (ptr))
#define CRM_FX16_SPLAT(x) (crm_fx16{} + (x))
#define CRM_FX16_AS_U(v) ((crm_ux16)(v))
#define CRM_UX16_AS_F(u) ((crm_fx16)(u))
#define CRM_UX16_AS_I(u) ((crm_ix16)(u))
#define CRM_IX16_AS_U(i) ((crm_ux16)(i))
#define CRM_IX16_TO_F(i) __builtin_convertvector((i), crm_fx16)
#define CRM_FX16_TO_I(v) __builtin_convertvector((v), crm_ix16)
static inline std::uint32_t crm_float_bits(float x) { std::uint32_t u; std::memcpy(&u, &x, sizeof u); return u; }
static inline float crm_bits_float(std::uint32_t u) { float x; std::memcpy(&x, &u, sizeof x); return x; }
#define CRM_FLOAT_BITS(x) crm_float_bits(x)
#define CRM_BITS_FLOAT(u) crm_bits_float(u)
#define CRM_BELIEF_CAPACITY CRM_MAX_LEVELS
#endif

/* A hint that the memory at p will be read soon: __builtin_prefetch on the host, and in OpenCL on a CPU
 * device (where the host defines CRM_PREFETCH_AHEAD and the compiler is clang, PoCL's); nothing on a GPU,
 * which hides the latency with other work-items. Changes no value. */
#if !defined(__OPENCL_VERSION__) || (defined(CRM_PREFETCH_AHEAD) && defined(__clang__))
#define CRM_PREFETCH_READ(p) __builtin_prefetch((p), 0, 3)
#else
#define CRM_PREFETCH_READ(p) ((void)0)
#endif

#include "crm_types.h"

/* The lane-wise reciprocal, exponential, −ln and line products at eight lanes (crm_recip8, crm_exp8,
 * crm_neg_ln8, crm_times_lines8) and sixteen (crm_recip16, …), from one text (crm_lanes.h); the
 * conversions to and from double are OpenCL's only. */
#define CRM_LANES 8
#define CRM_LV crm_f8
#define CRM_LV_I crm_i8v
#define CRM_LV_U crm_u8v
#define CRM_LV_SPLAT(x) CRM_F8_SPLAT(x)
#define CRM_LV_TO_I(v) CRM_F8_TO_I8(v)
#define CRM_LV_I_TO_F(i) CRM_I8_TO_F8(i)
#define CRM_LV_U_AS_F(u) CRM_U8_AS_F8(u)
#define CRM_LV_F_AS_U(v) CRM_F8_AS_U8(v)
#define CRM_LV_U_AS_I(u) CRM_U8_AS_I8(u)
#define CRM_LV_I_AS_U(i) CRM_I8_AS_U8(i)
#define CRM_LV_TO_DOUBLE(v) convert_double8(v)
#define CRM_LV_FROM_DOUBLE(v) convert_float8(v)
#include "crm_lanes.h"
#define CRM_LANES 16
#define CRM_LV crm_fx16
#define CRM_LV_I crm_ix16
#define CRM_LV_U crm_ux16
#define CRM_LV_SPLAT(x) CRM_FX16_SPLAT(x)
#define CRM_LV_TO_I(v) CRM_FX16_TO_I(v)
#define CRM_LV_I_TO_F(i) CRM_IX16_TO_F(i)
#define CRM_LV_U_AS_F(u) CRM_UX16_AS_F(u)
#define CRM_LV_F_AS_U(v) CRM_FX16_AS_U(v)
#define CRM_LV_U_AS_I(u) CRM_UX16_AS_I(u)
#define CRM_LV_I_AS_U(i) CRM_IX16_AS_U(i)
#define CRM_LV_TO_DOUBLE(v) convert_double16(v)
#define CRM_LV_FROM_DOUBLE(v) convert_float16(v)
#include "crm_lanes.h"

/* ---------------------------------------------------------------------------------------------- */
/* Levels and exp                                                                                  */

/* 1/s rounded once to float. OpenCL's float division is not correctly rounded, so there it divides in
 * double; on the host the float division is correctly rounded, and a quotient rounded to double and then
 * to float equals it (53 ≥ 2·24 + 2 bits: double rounding is innocuous for division), so both give the
 * same bits and the host skips the conversions and the slower double division. */
CRM_FN float crm_recip(float s)
{
#if defined(__OPENCL_VERSION__)
    return (float)(1.0 / (double)s);
#else
    return 1.0f / s;
#endif
}

/* Occupancy level m_j = j/(N − 1) of a belief with n levels (crm.md §1), rounded once to float. */
CRM_FN float crm_level(int j, int n) { return (float)((double)j / (double)(n - 1)); }

/* exp(x) for x ≤ 0 from +, ×, fma and ldexp only, so that the host and every OpenCL driver agree
 * bit for bit (their own exp come from different libraries). Range reduction x = k·ln2 + r with a
 * two-part ln2 (fdlibm's split), then the Taylor series of e^r to degree 13 for |r| ≤ ln2/2: the
 * truncation error r^14/14! < 4e-18 is below half an ulp. Returns 0 below −708, where e^x would be
 * subnormal; callers only need relative precision against terms that are far larger. */
CRM_FN double crm_exp_nonpositive(double x)
{
    if (x < -708.0) return 0.0;
    const double k = CRM_M(floor)(x * 0x1.71547652b82fep+0 + 0.5); /* round(x / ln2) */
    double r = CRM_M(fma)(-k, 0x1.62e42fee00000p-1, x);             /* x − k·ln2_hi (exact) */
    r = CRM_M(fma)(-k, 0x1.a39ef35793c76p-33, r);                  /*   − k·ln2_lo */
    double p = 0x1.6124613a86d09p-33;                               /* 1/13! */
    p = CRM_M(fma)(p, r, 0x1.1eed8eff8d898p-29);                    /* 1/12! */
    p = CRM_M(fma)(p, r, 0x1.ae64567f544e4p-26);                    /* 1/11! */
    p = CRM_M(fma)(p, r, 0x1.27e4fb7789f5cp-22);                    /* 1/10! */
    p = CRM_M(fma)(p, r, 0x1.71de3a556c734p-19);                    /* 1/9! */
    p = CRM_M(fma)(p, r, 0x1.a01a01a01a01ap-16);                    /* 1/8! */
    p = CRM_M(fma)(p, r, 0x1.a01a01a01a01ap-13);                    /* 1/7! */
    p = CRM_M(fma)(p, r, 0x1.6c16c16c16c17p-10);                    /* 1/6! */
    p = CRM_M(fma)(p, r, 0x1.1111111111111p-7);                     /* 1/5! */
    p = CRM_M(fma)(p, r, 0x1.5555555555555p-5);                     /* 1/4! */
    p = CRM_M(fma)(p, r, 0x1.5555555555555p-3);                     /* 1/3! */
    p = CRM_M(fma)(p, r, 0.5);                                      /* 1/2! */
    p = CRM_M(fma)(p, r, 1.0);
    p = CRM_M(fma)(p, r, 1.0);
    return CRM_M(ldexp)(p, (int)k); /* exact: the result is a normal number */
}

/* ---------------------------------------------------------------------------------------------- */
/* K1: the ray pass (crm.md §2 steps 1–4 and the factor of step 5)                                */

/* p(z | c = l) for a voxel whose centre projects at r_l on the ray (crm.md §3): in range for LiDARs,
 * in disparity for stereo and depth cameras, whose expected disparity of a voxel at r_l is fb / r_l
 * (voxels at or behind the camera, r_l ≤ 0, expect an infinite disparity: only the spurious term).
 * The Gaussian term is skipped where it is below e^-700 of its peak: the spurious term dominates it
 * by hundreds of orders of magnitude there. */
CRM_FN double crm_cause_likelihood(crm_ray ray, double r_l)
{
    double expected = r_l;
    if (ray.kind == CRM_RAY_DISPARITY) {
        if (!(r_l > 0.0)) return ray.spurious;
        expected = ray.focal_baseline / r_l;
    }
    const double d = ray.z - expected;
    const double e = d * d * ray.inv_two_var;
    const double g = (e < 700.0) ? ray.gauss_scale * crm_exp_nonpositive(-e) : 0.0;
    return g + ray.spurious;
}

/* Turns the cause posterior of one voxel into its factor (crm.md §2 steps 4–5):
 *   a = (1 − m̂) P_on − m̂ P_aft,   b = m̂ (1 − m̂) P_bef + m̂ P_aft,
 * scaled by crm_scale_factor. With the mass floor m̂ is never 0 or 1, so a and b do not vanish
 * together; if they do anyway the identity factor is returned. */
/* The factor f(m) ∝ a·m + b, scaled by 1 / max(f(0), f(1)) = 1 / max(b, a + b); the identity when
 * both vanish. */
CRM_FN crm_factor crm_scale_factor(double a, double b)
{
    const double f1 = a + b;
    const double scale = (b > f1) ? b : f1;
    crm_factor f;
    if (scale > 0.0) {
        f.a = (float)(a / scale);
        f.b = (float)(b / scale);
    } else {
        f.a = 0.0f;
        f.b = 1.0f;
    }
    return f;
}

CRM_FN crm_factor crm_make_factor(double m, double p_on, double p_bef, double p_aft)
{
    return crm_scale_factor((1.0 - m) * p_on - m * p_aft, m * (1.0 - m) * p_bef + m * p_aft);
}

/* How many steps ahead K1 fetches the means it reads by slot (crm_ray_factors). Most of a ray's steps
 * lie far from its return, where a step's arithmetic is short, so eight steps ahead left each read
 * waiting; 32 took 15-20 % off the ray pass on the host and on PoCL, 64 no more (docs/performance.md). */
#define CRM_K1_AHEAD 32

/* K1 for one ray: computes the factor of every voxel the ray crosses from the current means.
 *
 *   steps   the step array; this ray's steps are steps[ray.step_begin .. + ray.step_count)
 *   mean    means indexed by step.slot (the mean cache, or means gathered per step)
 *   scratch 2 doubles per step, same indexing as steps (the forward pass's weights and prefixes)
 *   out     the factors, same indexing as steps
 *
 * Forward pass: w_l = p(z|l) · m̂_l · ∏_{j<l}(1 − m̂_j) (crm.md §2 step 1–3, unnormalised) and the
 * exclusive prefix Σ_{j<l} w_j; w_∞ = p(z|∞) · ∏_j (1 − m̂_j); η = Σ w + w_∞. Backward pass: the
 * suffix P_aft = (Σ_{j>l} w_j + w_∞)/η is accumulated from the far end, never as "total minus
 * prefix" (crm.md §4). Products run in double: the reach product through K unknown voxels is 2^-K,
 * which double holds for K < 1074 and which only matters while it is within ~2^-60 of the leading
 * weights anyway.
 *
 * Returns 1 when factors were written; 0 when η is not a positive finite number, in which case every
 * factor of the ray is written as the skip marker (crm.md §4: skip the update and count it). */
CRM_FN int crm_ray_factors(crm_ray ray, const CRM_GLOBAL crm_step* steps, const CRM_GLOBAL float* mean,
                           CRM_GLOBAL double* scratch, CRM_GLOBAL crm_factor* out)
{
    const crm_u32 begin = ray.step_begin;
    const crm_u32 count = ray.step_count;
    crm_u32 l;
    crm_factor f;
    if (ray.kind == CRM_RAY_NO_RETURN) {
        /* Every voxel cause has likelihood 0 and c = ∞ has 1: P_on = P_bef = 0, P_aft = 1, and the
         * factor is (1 − m) exactly, whatever the means (crm.md §2). */
        f.a = -1.0f;
        f.b = 1.0f;
        for (l = 0; l < count; ++l) out[begin + l] = f;
        return 1;
    }
    double reach = 1.0;
    double prefix = 0.0;
    for (l = 0; l < count; ++l) {
        /* The means are read by slot, out of order: fetched CRM_K1_AHEAD steps ahead. */
        if (l + CRM_K1_AHEAD < count) CRM_PREFETCH_READ(mean + steps[begin + l + CRM_K1_AHEAD].slot);
        const crm_step s = steps[begin + l];
        const double m = (double)mean[s.slot];
        const double w = crm_cause_likelihood(ray, (double)s.r_m) * m * reach;
        scratch[2 * (begin + l)] = w;
        scratch[2 * (begin + l) + 1] = prefix;
        prefix += w;
        reach *= 1.0 - m;
    }
    const double w_inf = ray.spurious * reach;
    const double eta = prefix + w_inf;
    if (!(eta > 0.0) || !(eta < 1.0e300)) {
        f.a = 0.0f;
        f.b = CRM_SKIP_B;
        for (l = 0; l < count; ++l) out[begin + l] = f;
        return 0;
    }
    const double inv_eta = 1.0 / eta;
    double suffix = w_inf;
    for (l = count; l-- > 0;) {
        const crm_step s = steps[begin + l];
        const double w = scratch[2 * (begin + l)];
        const double p_bef = scratch[2 * (begin + l) + 1] * inv_eta;
        f = crm_make_factor((double)mean[s.slot], w * inv_eta, p_bef, suffix * inv_eta);
        out[begin + l] = f;
        suffix += w;
    }
    return 1;
}

/* Pose marginalisation (crm.md §2 under an uncertain pose). For one sample ray j the
 * likelihood of its measurement as a function of voxel l's occupancy x, every other voxel at its
 * mean, is linear: p(z | x, pose j) = η_j + A_jl (x − m̂_l), where η_j = p(z | pose j) is the ray's
 * evidence and
 *   A_jl = p(z | c = l) ∏_{i<l}(1 − m̂_i) − (Σ_{i>l} w_i + w_∞) / (1 − m̂_l)
 * (the weights w of crm_ray_factors, unnormalised). Over sample poses with weights ω_j the marginal
 * p(z | x_l) = Σ_j ω_j p(z | x_l, pose j) = E + A_l (x − m̂_l) with E = Σ_j ω_j η_j and
 * A_l = Σ_{j ∋ l} ω_j A_jl: still one linear factor per voxel (a voxel off sample j's ray contributes
 * η_j to E and nothing to A). This writes A_jl for every step of the ray into `slope` and returns η_j
 * (a no-return: p(z | c = l) = 0, p(z | c = ∞) = 1). */
CRM_FN double crm_ray_slopes(crm_ray ray, const CRM_GLOBAL crm_step* steps, const CRM_GLOBAL float* mean,
                             CRM_GLOBAL double* scratch, CRM_GLOBAL double* slope)
{
    const crm_u32 begin = ray.step_begin;
    const crm_u32 count = ray.step_count;
    const int no_return = ray.kind == CRM_RAY_NO_RETURN;
    crm_u32 l;
    double reach = 1.0;
    double prefix = 0.0;
    for (l = 0; l < count; ++l) {
        const crm_step s = steps[begin + l];
        const double m = (double)mean[s.slot];
        const double lik = no_return ? 0.0 : crm_cause_likelihood(ray, (double)s.r_m);
        scratch[2 * (begin + l)] = lik * reach; /* p(z | c = l) ∏_{i<l}(1 − m̂_i) */
        scratch[2 * (begin + l) + 1] = lik * m * reach;
        prefix += lik * m * reach;
        reach *= 1.0 - m;
    }
    const double w_inf = (no_return ? 1.0 : ray.spurious) * reach;
    double suffix = w_inf;
    for (l = count; l-- > 0;) {
        const crm_step s = steps[begin + l];
        const double m = (double)mean[s.slot];
        slope[begin + l] = scratch[2 * (begin + l)] - suffix / (1.0 - m);
        suffix += scratch[2 * (begin + l) + 1];
    }
    return prefix + w_inf;
}

/* The marginal factor of a voxel with mean m̂ from its summed slope A and the total evidence E:
 * f(x) ∝ E + A (x − m̂) = A x + (E − A m̂). */
CRM_FN crm_factor crm_marginal_factor(double slope, double evidence, double m)
{
    return crm_scale_factor(slope, evidence - slope * m);
}

/* The cheap alternative to the marginal: each sample's normalised factor g = p(z | x,
 * pose j) / η_j raised to its weight ω, to first order so that it stays linear in x:
 * g^ω ≈ 1 + ω (g − 1) = 1 + ω A (x − m̂) / η. */
CRM_FN crm_factor crm_tempered_factor(double slope, double eta, double weight, double m)
{
    const double a = weight * slope / eta;
    return crm_scale_factor(a, 1.0 - a * m);
}

/* ---------------------------------------------------------------------------------------------- */
/* Frame evidence (crm.md §2, "Correlated rays")                                                   */

/* The rays of one frame share their errors (one pose, one stereo matcher), so n of them reaching one
 * voxel are not n independent measurements of it. Frame evidence models them as one: "one of these
 * rays measured the voxel, which one is unknown", whose likelihood is the mean of the rays'
 * likelihoods, each divided by its own evidence. Divided by its evidence under the voxel's belief
 * before the frame, a ray's factor is f̂(x) = (a x + b) / (a m̂ + b) (expectation 1, since the factor is
 * linear and E[x] = m̂), and the frame's factor is the mean of the f̂: linear again, and never stronger
 * than the strongest of its rays. So the posterior after the frame is the mean of the posteriors that
 * each ray alone would have given (the property the tests check).
 *
 * The terms â, b̂ of f̂ for a factor f on a voxel with mean m. Returns 0 (and leaves â, b̂ alone) for a
 * marker (b < 0) or a factor with no positive expectation, which carries no evidence. */
CRM_FN int crm_normalised_terms(crm_factor f, double m, double* a_hat, double* b_hat)
{
    if (f.b < 0.0f) return 0;
    const double e = (double)f.a * m + (double)f.b;
    if (!(e > 0.0)) return 0;
    *a_hat = (double)f.a / e;
    *b_hat = (double)f.b / e;
    return 1;
}

/* The frame's factor on a voxel from Σâ and Σb̂ over its n measurements (n ≥ 1): their mean, scaled. */
CRM_FN crm_factor crm_frame_factor(double sum_a_hat, double sum_b_hat, double n)
{
    return crm_scale_factor(sum_a_hat / n, sum_b_hat / n);
}

/* ---------------------------------------------------------------------------------------------- */
/* K2: the belief update (crm.md §2 step 5, §4)                                                    */

/* Loops over the n levels run on 8-lane vectors over whole blocks of 8 levels, then one level at a
 * time over the remaining n mod 8; a sum is 8 lane sums combined in a fixed tree, plus the running
 * sum of the remainder. That vectorises inside one work-item (architecture.md, PoCL notes) and fixes
 * the order of every operation, hence the result, on every backend. The loops use no fma: products
 * and sums are each rounded once on both sides. */

/* The factor's value at level m, clamped at 0 (a·m + b ≥ 0 on [0, 1] in exact arithmetic; rounding
 * may leave −1 ulp where it vanishes). */
CRM_FN float crm_factor_at(crm_factor f, float m)
{
    const float v = f.a * m + f.b;
    return v > 0.0f ? v : 0.0f;
}

CRM_FN crm_f8 crm_factor_at8(crm_f8 a, crm_f8 b, crm_f8 m)
{
    const crm_f8 zero = CRM_F8_SPLAT(0.0f);
    const crm_f8 v = a * m + b;
    return v > zero ? v : zero;
}

/* Up to CRM_GROUP factors are multiplied into a belief between renormalisations (crm.md §4:
 * "renormalise after every few factors"). Each factor is at most 1 and at least ~1/N where the belief
 * has mass, so a product of four cannot underflow the float32 range before it is renormalised. */
#define CRM_GROUP 4

/* The product of g[0 .. count) at level m, factor by factor in order (count ≤ CRM_GROUP; written out
 * so that compilers hoist the tests out of the level loops). */
CRM_FN float crm_group_at(const crm_factor* g, int count, float m)
{
    float v = crm_factor_at(g[0], m);
    if (count > 1) v = v * crm_factor_at(g[1], m);
    if (count > 2) v = v * crm_factor_at(g[2], m);
    if (count > 3) v = v * crm_factor_at(g[3], m);
    return v;
}

CRM_FN crm_f8 crm_group_at8(const crm_factor* g, int count, crm_f8 m)
{
    crm_f8 v = crm_factor_at8(CRM_F8_SPLAT(g[0].a), CRM_F8_SPLAT(g[0].b), m);
    if (count > 1) v = v * crm_factor_at8(CRM_F8_SPLAT(g[1].a), CRM_F8_SPLAT(g[1].b), m);
    if (count > 2) v = v * crm_factor_at8(CRM_F8_SPLAT(g[2].a), CRM_F8_SPLAT(g[2].b), m);
    if (count > 3) v = v * crm_factor_at8(CRM_F8_SPLAT(g[3].a), CRM_F8_SPLAT(g[3].b), m);
    return v;
}

/* Multiplies the belief p (n masses, levels m_j in `level`) by the product F(m_j) of the `count`
 * factors g (1 ≤ count ≤ CRM_GROUP) and renormalises:
 *   p_j ← max(p_j · (F(m_j) · 1/Σ_k p_k F(m_k)), CRM_MASS_FLOOR).
 * When mean_out is not 0 it also receives Σ m_j p_j of the result, summed exactly as
 * crm_belief_stats sums it (one pass over the belief saved). Returns 1 when applied; 0 when the sum
 * is not positive and finite, leaving p unchanged (crm.md §4: skip and count). The reciprocal is
 * rounded once (crm_recip). */
CRM_FN int crm_apply_group(float* p, const float* level, int n, const crm_factor* g, int count, float* mean_out)
{
    crm_f8 acc = CRM_F8_SPLAT(0.0f);
    float tail = 0.0f;
    int j = 0;
    for (; j + 8 <= n; j += 8) acc = acc + CRM_F8_LOAD(p + j) * crm_group_at8(g, count, CRM_F8_LOAD(level + j));
    for (; j < n; ++j) tail = tail + p[j] * crm_group_at(g, count, level[j]);
    const float s = CRM_F8_SUM(acc) + tail;
    if (!(s > 0.0f) || !(s < 3.0e38f)) return 0;
    const float inv = crm_recip(s);
    const crm_f8 inv8 = CRM_F8_SPLAT(inv), floor8 = CRM_F8_SPLAT(CRM_MASS_FLOOR);
    acc = CRM_F8_SPLAT(0.0f);
    tail = 0.0f;
    for (j = 0; j + 8 <= n; j += 8) {
        const crm_f8 l = CRM_F8_LOAD(level + j);
        crm_f8 v = CRM_F8_LOAD(p + j) * (crm_group_at8(g, count, l) * inv8);
        v = v > floor8 ? v : floor8;
        CRM_F8_STORE(v, p + j);
        acc = acc + v * l;
    }
    for (; j < n; ++j) {
        float v = p[j] * (crm_group_at(g, count, level[j]) * inv);
        v = v > CRM_MASS_FLOOR ? v : CRM_MASS_FLOOR;
        p[j] = v;
        tail = tail + v * level[j];
    }
    if (mean_out) *mean_out = CRM_F8_SUM(acc) + tail;
    return 1;
}

/* One factor: crm_apply_group with a group of one. */
CRM_FN int crm_apply_factor(float* p, const float* level, int n, crm_factor f)
{
    return crm_apply_group(p, level, n, &f, 1, 0);
}

/* Σ p_j (m_j − mean)² in the fixed lane order. */
CRM_FN float crm_belief_var(const float* p, const float* level, int n, float mean)
{
    const crm_f8 mean8 = CRM_F8_SPLAT(mean);
    crm_f8 acc = CRM_F8_SPLAT(0.0f);
    float tail = 0.0f;
    int j = 0;
    for (; j + 8 <= n; j += 8) {
        const crm_f8 d = CRM_F8_LOAD(level + j) - mean8;
        acc = acc + CRM_F8_LOAD(p + j) * (d * d);
    }
    for (; j < n; ++j) {
        const float d = level[j] - mean;
        tail = tail + p[j] * (d * d);
    }
    return CRM_F8_SUM(acc) + tail;
}

/* Mean m̂ = Σ m_j p_j and variance σ² = Σ p_j (m_j − m̂)² of a normalised belief (crm.md §1); var_out
 * may be 0 (the mean only). The variance is taken about the mean (two passes) rather than as
 * E[m²] − m̂², which cancels badly once a voxel is confident. */
CRM_FN void crm_belief_stats(const float* p, const float* level, int n, float* mean_out, float* var_out)
{
    crm_f8 acc = CRM_F8_SPLAT(0.0f);
    float tail = 0.0f;
    int j = 0;
    for (; j + 8 <= n; j += 8) acc = acc + CRM_F8_LOAD(p + j) * CRM_F8_LOAD(level + j);
    for (; j < n; ++j) tail = tail + p[j] * level[j];
    const float mean = CRM_F8_SUM(acc) + tail;
    *mean_out = mean;
    if (var_out) *var_out = crm_belief_var(p, level, n, mean);
}

/* K2 for one voxel: applies the factors factors[order[k]], k = 0 .. count − 1, in that order,
 * CRM_GROUP at a time between renormalisations, skipping skip markers (crm.md §4); then writes the
 * mean and variance of the result (crm.md §1), the mean taken on the way through the last group, so
 * the cached statistics are exactly crm_belief_stats of the belief. A group whose sum vanishes is
 * retried one factor at a time, and only the factors that still vanish are skipped. Returns the
 * number of factors skipped. Batched CRM (crm.md §2) calls this once per voxel with all of a batch's
 * factors for it, in ray order; sequential CRM with one factor. mean_out 0: no statistics (the compact
 * modes take those of the belief as stored); var_out 0: the mean only. */
CRM_FN int crm_update_voxel(float* p, const float* level, int n, const CRM_GLOBAL crm_factor* factors,
                            const CRM_GLOBAL crm_u32* order, int count, float* mean_out, float* var_out)
{
    int skipped = 0;
    int have_mean = 0;
    float mean = 0.0f;
    int k = 0;
    int remaining = 0; /* factors that are not skip markers, not yet taken into a group */
    for (k = 0; k < count; ++k) remaining += factors[order[k]].b < 0.0f ? 0 : 1;
    /* Markers: CRM_SKIP_B (a vanished update, counted) and CRM_NONE_B (no update, not counted). */
    k = 0;
    while (k < count) {
        crm_factor g[CRM_GROUP];
        int size = 0;
        for (; k < count && size < CRM_GROUP; ++k) {
            const crm_factor f = factors[order[k]];
            if (f.b == CRM_SKIP_B)
                ++skipped;
            else if (f.b >= 0.0f)
                g[size++] = f;
        }
        if (size == 0) continue;
        remaining -= size;
        const int rest = remaining; /* 0: this is the last group that can apply */
        float* want_mean = rest == 0 ? &mean : 0;
        if (crm_apply_group(p, level, n, g, size, want_mean)) {
            have_mean = rest == 0;
            continue;
        }
        for (int i = 0; i < size; ++i) {
            if (crm_apply_group(p, level, n, &g[i], 1, want_mean))
                have_mean = rest == 0;
            else
                ++skipped;
        }
    }
    if (!mean_out) return skipped; /* the caller takes the statistics of its own copy */
    if (have_mean) {
        *mean_out = mean;
        if (var_out) *var_out = crm_belief_var(p, level, n, mean);
    } else {
        crm_belief_stats(p, level, n, mean_out, var_out);
    }
    return skipped;
}

/* ---------------------------------------------------------------------------------------------- */
/* Compact beliefs: shared passes                                                                 */

/* Scales masses to sum 1: the sum in the fixed lane order of crm_apply_group, the reciprocal in
 * double. */
CRM_FN void crm_normalise(float* p, int n)
{
    crm_f8 acc = CRM_F8_SPLAT(0.0f);
    float tail = 0.0f;
    int j = 0;
    for (; j + 8 <= n; j += 8) acc = acc + CRM_F8_LOAD(p + j);
    for (; j < n; ++j) tail = tail + p[j];
    const float inv = crm_recip(CRM_F8_SUM(acc) + tail);
    const crm_f8 inv8 = CRM_F8_SPLAT(inv);
    for (j = 0; j + 8 <= n; j += 8) CRM_F8_STORE(CRM_F8_LOAD(p + j) * inv8, p + j);
    for (; j < n; ++j) p[j] = p[j] * inv;
}

/* The largest and the smallest mass, eight lanes at a time. */
CRM_FN void crm_extremes(const float* p, int n, float* top_out, float* low_out)
{
    float top = p[0], low = p[0];
    int j = 0;
    if (n >= 8) {
        crm_f8 t = CRM_F8_LOAD(p), l = t;
        for (j = 8; j + 8 <= n; j += 8) {
            const crm_f8 v = CRM_F8_LOAD(p + j);
            t = v > t ? v : t;
            l = v < l ? v : l;
        }
        float tt[8], ll[8];
        CRM_F8_STORE(t, tt);
        CRM_F8_STORE(l, ll);
        for (int k = 0; k < 8; ++k) {
            top = tt[k] > top ? tt[k] : top;
            low = ll[k] < low ? ll[k] : low;
        }
    }
    for (; j < n; ++j) {
        top = p[j] > top ? p[j] : top;
        low = p[j] < low ? p[j] : low;
    }
    *top_out = top;
    *low_out = low;
}

/* ---------------------------------------------------------------------------------------------- */
/* Compact beliefs: float16 storage                                                               */

/* IEEE binary16 from binary32, rounded to nearest, ties to even (as OpenCL's vstore_half in its
 * default mode), written with integer operations so that every backend stores the same bits. */
CRM_FN crm_u16 crm_f32_to_f16(float x)
{
    const crm_u32 u = CRM_FLOAT_BITS(x);
    const crm_u32 sign = (u >> 16) & 0x8000u;
    const crm_u32 mag = u & 0x7fffffffu;
    if (mag >= 0x7f800000u) return (crm_u16)(sign | 0x7c00u | (mag > 0x7f800000u ? 0x200u : 0u)); /* inf, NaN */
    const int e = (int)(mag >> 23) - 127 + 15;
    crm_u32 m = mag & 0x7fffffu;
    if (e >= 31) return (crm_u16)(sign | 0x7c00u); /* overflow: inf */
    if (e <= 0) {                                  /* a subnormal half, or zero */
        if (e < -10) return (crm_u16)sign;
        m |= 0x800000u;
        const int shift = 14 - e;
        crm_u32 h = m >> shift;
        const crm_u32 rem = m & ((1u << shift) - 1u), halfway = 1u << (shift - 1);
        if (rem > halfway || (rem == halfway && (h & 1u))) ++h;
        return (crm_u16)(sign | h);
    }
    crm_u32 h = sign | ((crm_u32)e << 10) | (m >> 13);
    const crm_u32 rem = m & 0x1fffu;
    if (rem > 0x1000u || (rem == 0x1000u && (h & 1u))) ++h; /* a carry into the exponent is exact */
    return (crm_u16)h;
}

/* binary32 from binary16, exactly. */
CRM_FN float crm_f16_to_f32(crm_u16 h)
{
    const crm_u32 sign = ((crm_u32)h & 0x8000u) << 16;
    const crm_u32 e = ((crm_u32)h >> 10) & 0x1fu;
    const crm_u32 m = (crm_u32)h & 0x3ffu;
    if (e == 0u) {
        const float v = (float)m * 5.9604644775390625e-8f; /* m · 2^-24, exact */
        return sign ? -v : v;
    }
    if (e == 31u) return CRM_BITS_FLOAT(sign | 0x7f800000u | (m << 13));
    return CRM_BITS_FLOAT(sign | ((e - 15u + 127u) << 23) | (m << 13));
}

/* Converts n floats to binary16 codes and back, 8 at a time with the x86 F16C instructions where the
 * host compiler has them (exact IEEE round-to-nearest-even both ways, the same bits as the integer
 * functions above), one at a time otherwise and in OpenCL. */
#if !defined(__OPENCL_VERSION__) && defined(__F16C__)
#include <immintrin.h>
#define CRM_HAVE_F16C 1
#endif

/* Stores a belief as N binary16 masses relative to its largest, so the largest reads 1 and the rest
 * keep 11 significant bits down to 2^-24 of it. A mass that would round to 0 is stored as 2^-24
 * (the smallest half): the compact modes' floor, so that no level is ever locked at zero (crm.md §4).
 * The scale is dropped: decoding renormalises. */
CRM_FN void crm_encode_f16(const float* p, int n, CRM_GLOBAL crm_u16* out)
{
    float top, low;
    crm_extremes(p, n, &top, &low);
    const float inv = crm_recip(top);
    int j = 0;
#if defined(CRM_HAVE_F16C)
    const __m256 inv8 = _mm256_set1_ps(inv);
    const __m128i one = _mm_set1_epi16(1);
    for (; j + 8 <= n; j += 8) {
        const __m128i h = _mm256_cvtps_ph(_mm256_mul_ps(_mm256_loadu_ps(p + j), inv8), _MM_FROUND_TO_NEAREST_INT);
        _mm_storeu_si128((__m128i*)(out + j), _mm_max_epu16(h, one)); /* codes of masses ≥ 0 order as the masses */
    }
#endif
    for (; j < n; ++j) {
        const crm_u16 h = crm_f32_to_f16(p[j] * inv);
        out[j] = h == 0 ? (crm_u16)1 : h;
    }
}

/* The stored codes as float32 masses relative to the largest (exact; not normalised). */
CRM_FN void crm_expand_f16(const CRM_GLOBAL crm_u16* in, int n, float* p)
{
    int j = 0;
#if defined(CRM_HAVE_F16C)
    for (; j + 8 <= n; j += 8) _mm256_storeu_ps(p + j, _mm256_cvtph_ps(_mm_loadu_si128((const __m128i*)(in + j))));
#endif
    for (; j < n; ++j) p[j] = crm_f16_to_f32(in[j]);
}

/* Reads a stored float16 belief into float32 masses that sum to 1 (crm_normalise). */
CRM_FN void crm_decode_f16(const CRM_GLOBAL crm_u16* in, int n, float* p)
{
    crm_expand_f16(in, n, p);
    crm_normalise(p, n);
}

/* K2 for one voxel stored in float16: expand, crm_update_voxel in float32, encode; the mean and
 * variance (var_out may be 0: compact maps cache no variance) are those of the belief as stored
 * (decoded again), so the caches agree with every later read. Returns the number of factors skipped. */
CRM_FN int crm_update_voxel_f16(CRM_GLOBAL crm_u16* record, const float* level, int n, const CRM_GLOBAL crm_factor* factors,
                                const CRM_GLOBAL crm_u32* order, int count, float* mean_out, float* var_out)
{
    float p[CRM_BELIEF_CAPACITY];
    /* Unnormalised is enough: every group of factors renormalises (crm_apply_group), and encoding
     * is relative to the largest mass. */
    crm_expand_f16(record, n, p);
    const int skipped = crm_update_voxel(p, level, n, factors, order, count, 0, 0);
    crm_encode_f16(p, n, record);
    crm_decode_f16(record, n, p);
    crm_belief_stats(p, level, n, mean_out, var_out);
    return skipped;
}

/* ---------------------------------------------------------------------------------------------- */
/* Compact beliefs: 8-bit log storage                                                             */
/*
 * A record is one scale byte s and N codes c_j: mass_j ∝ e^(−c_j·Δ_s), Δ_s = CRM_LOG8_STEP0 · 2^s, the
 * largest mass coded 0. The scale is the smallest that reaches the belief's smallest mass, so broad
 * beliefs (where the mean moves most) get the finest step, 1/64 nat, and confident ones a step of up
 * to 1/4 nat reaching e^-63.75 ≈ 2e-28 of their peak: the floor, which stands in for float32's 1e-30
 * (no level is ever locked at zero, crm.md §4).
 *
 * Rounding is dithered: c_j = ⌊g(x_j)/Δ_s + d_j⌋, x_j = mass_j / largest, g(x) = −ln x to 1.1e-5 nat
 * (crm_neg_ln8, built from +, × and bit operations only, so every device computes the same codes),
 * and d_j ∈ (0, 1) drawn from a hash of the update and the level, so E[c_j·Δ_s] = −ln x_j. Nearest
 * rounding would lose every update that moves a mass by less than half a step, which repeated small
 * evidence does all the time; dithered rounding keeps it in expectation. A value already on a code (a
 * decoded belief) keeps its code whatever the dither (d ∈ [1/32, 31/32], g's error < 1/1000 step).
 * Decoding is a table read (crm_log8_table) and a renormalisation.
 */

/* The decode table value[s·256 + c] = e^(−c·Δ_s) (CRM_LOG8_TABLE floats), correctly rounded from
 * crm_exp_nonpositive so every host builds the same; OpenCL kernels receive it from the host. */
CRM_FN void crm_log8_table(float* value)
{
    for (int s = 0; s < CRM_LOG8_SCALES; ++s) {
        const double step = CRM_LOG8_STEP0 * (double)(1 << s);
        for (int c = 0; c < 256; ++c) value[s * 256 + c] = (float)crm_exp_nonpositive(-step * (double)c);
    }
}

/* A 32-bit integer mix (every input bit reaches every output bit), eight lanes at once. */
CRM_FN crm_u8v crm_hash8(crm_u8v x)
{
    x = x ^ (x >> 16);
    x = x * 0x7feb352du;
    x = x ^ (x >> 15);
    x = x * 0x846ca68bu;
    return x ^ (x >> 16);
}

/* The codes of eight mass ratios 1e-30 ≤ x ≤ 1 at one scale with dither indices k (0..15):
 * ⌊g(x)/Δ + (k + ½)/16⌋, at most 255 (the floor code). */
CRM_FN crm_i8v crm_log8_codes8(crm_f8 x, crm_u8v k, float inv_step)
{
    const crm_f8 d = (CRM_I8_TO_F8(CRM_U8_AS_I8(k)) + 0.5f) * (1.0f / (float)CRM_LOG8_DITHERS);
    const crm_f8 u = crm_neg_ln8(x) * inv_step + d;
    const crm_f8 top = CRM_F8_SPLAT(255.0f), zero = CRM_F8_SPLAT(0.0f);
    return CRM_F8_TO_I8(u < zero ? zero : (u > top ? top : u));
}

/* The log8 record of a belief whose largest mass is `top`, at scale s, dithered by `seed`. */
CRM_FN void crm_encode_log8_top(const float* p, int n, int s, float top, crm_u32 seed, CRM_GLOBAL unsigned char* record)
{
    const float inv = crm_recip(top);
    const float inv_step = (float)(1.0 / (CRM_LOG8_STEP0 * (double)(1 << s)));
    record[0] = (unsigned char)s;
    const crm_f8 inv8 = CRM_F8_SPLAT(inv);
    for (int j = 0; j < n; j += 8) {
        const crm_u8v k = crm_hash8((CRM_U8_IOTA + (crm_u32)j) * 0x9e3779b9u + seed) >> 28;
        if (j + 8 <= n) {
            CRM_I8_STORE_BYTES(crm_log8_codes8(CRM_F8_LOAD(p + j) * inv8, k, inv_step), record + 1 + j);
        } else { /* the last levels, padded with ratios of 1 */
            float x[8];
            int c[8];
            for (int l = 0; l < 8; ++l) x[l] = j + l < n ? p[j + l] * inv : 1.0f;
            CRM_I8_STORE(crm_log8_codes8(CRM_F8_LOAD(x), k, inv_step), c);
            for (int l = 0; j + l < n; ++l) record[1 + j + l] = (unsigned char)c[l];
        }
    }
}

/* Stores a belief (masses > 0, any scale) as a log8 record of n + 1 bytes at scale s, dithered by
 * `seed`. */
CRM_FN void crm_encode_log8_at(const float* p, int n, int s, crm_u32 seed, CRM_GLOBAL unsigned char* record)
{
    float top, low;
    crm_extremes(p, n, &top, &low);
    crm_encode_log8_top(p, n, s, top, seed, record);
}

/* The scale for a belief with largest mass `top` and smallest `low`: the smallest whose codes reach
 * low/top. */
CRM_FN int crm_log8_scale_of(float top, float low)
{
    float r[8];
    CRM_F8_STORE(crm_neg_ln8(CRM_F8_SPLAT(low * crm_recip(top))), r);
    int s = 0;
    while (s + 1 < CRM_LOG8_SCALES && r[0] > 254.0f * (float)(CRM_LOG8_STEP0 * (double)(1 << s))) ++s;
    return s;
}

/* The scale a belief is stored at: the smallest whose codes reach its smallest mass. */
CRM_FN int crm_log8_scale(const float* p, int n)
{
    float top, low;
    crm_extremes(p, n, &top, &low);
    return crm_log8_scale_of(top, low);
}

/* Stores a belief (masses > 0, any scale) as a log8 record of n + 1 bytes, dithered by `seed`. */
CRM_FN void crm_encode_log8(const float* p, int n, crm_u32 seed, CRM_GLOBAL unsigned char* record)
{
    float top, low;
    crm_extremes(p, n, &top, &low);
    crm_encode_log8_top(p, n, crm_log8_scale_of(top, low), top, seed, record);
}

/* The stored masses relative to the largest, e^(−c_j·Δ_s) (not normalised). An invalid scale byte (a
 * corrupted record) reads as the coarsest scale. */
CRM_FN void crm_expand_log8(const CRM_GLOBAL unsigned char* record, int n, const CRM_GLOBAL float* table, float* p)
{
    const int s = record[0] < CRM_LOG8_SCALES ? (int)record[0] : CRM_LOG8_SCALES - 1;
    const CRM_GLOBAL float* value = table + s * 256;
    for (int j = 0; j < n; ++j) p[j] = value[record[1 + j]];
}

/* Reads a log8 record into float32 masses that sum to 1 (crm_normalise). */
CRM_FN void crm_decode_log8(const CRM_GLOBAL unsigned char* record, int n, const CRM_GLOBAL float* table, float* p)
{
    crm_expand_log8(record, n, table, p);
    crm_normalise(p, n);
}

/* K2 for one voxel stored in log8 (as crm_update_voxel_f16): expand, update in float32, encode with a
 * dither seeded by the updated belief, and the statistics of the belief as stored. Returns the number of factors skipped. */
CRM_FN int crm_update_voxel_log8(CRM_GLOBAL unsigned char* record, const float* level, int n,
                                 const CRM_GLOBAL float* table, const CRM_GLOBAL crm_factor* factors,
                                 const CRM_GLOBAL crm_u32* order, int count, float* mean_out, float* var_out)
{
    float p[CRM_BELIEF_CAPACITY];
    crm_expand_log8(record, n, table, p);
    const int skipped = crm_update_voxel(p, level, n, factors, order, count, 0, 0);
    /* The seed: bits of the updated belief itself, which every backend computes identically and which
     * change with every update that changes anything. */
    const crm_u32 seed = CRM_FLOAT_BITS(p[0]) ^ (CRM_FLOAT_BITS(p[n / 2]) * 0x9e3779b9u) ^
                         (CRM_FLOAT_BITS(p[n - 1]) * 0x85ebca6bu) ^ (crm_u32)count;
    crm_encode_log8(p, n, seed, record);
    crm_decode_log8(record, n, table, p);
    crm_belief_stats(p, level, n, mean_out, var_out);
    return skipped;
}

/* ---------------------------------------------------------------------------------------------- */
/* The lean tier: compact beliefs                                                                  */
/*
 * Most factors a voxel receives are simple (crm.md, "Compact evidence"): pass-throughs
 * f ∝ (1 − m) + δ·m with small δ ≥ 0 (δ = 0 exactly for a no-return) and near-identities f ∝ 1 + x·m with
 * small |x|. With t = m / (1 − m), the odds of level m,
 *   ln[(1 − m) + δ·m] = ln(1 − m) + ln(1 + δ·t),        ln(1 + x·m),
 * and ln(1 + y) = y − y²/2 + R(y) with 0 ≤ R(y) ≤ y³/3 for y ≥ 0 and |R(y)| ≤ |y|³/(3(1 − |y|)) for
 * |y| < 1. A product of simple factors is therefore, up to the R terms,
 *   prior(m) · (1 − m)^k · exp(Σx·m − Σx²·m²/2 + Σδ·t − Σδ²·t²/2):
 * five sums (crm_compact), not N masses. At tolerance τ a factor is simple when |x| ≤ τ (near-identity)
 * or 0 ≤ δ ≤ τ (pass-through); crm_factor_kind decides. Pure pass-throughs are held exactly.
 *
 * Lines. Up to CRM_COMPACT_LINES other factors (those that are not simple, and simple ones the series'
 * bound below has no room for) are held exactly, each as one float (a line
 * f ∝ A + B·m scaled to a largest value of 1 on [0, 1], crm_types.h): the partial passes of rays that may
 * have stopped before the voxel, f ∝ (1 − m) + δ·m with τ < δ < 1, which are most of a LiDAR map's other
 * factors, and the evidence of a stop, f ∝ 1 + x·m with x > τ, while its smallest value 1/(1 + x) is at
 * least CRM_LINE_MIN. The materialisation multiplies e^(L_j − top) by ∏ line_i(m_j) ∈ [2^-80, 1] before it
 * normalises: the lines' float rounding and the masses that then fall below the smallest normal float
 * (read as 0 on every device, a share below 2e-14 of the largest) stay under CRM_LINE_ERROR per level,
 * relative.
 *
 * The floor. Exact CRM floors every mass at CRM_MASS_FLOOR after every update, so a level that passes have
 * pushed down to the floor climbs back from there when returns arrive; the product the record holds has
 * no floor until it is materialised, so the same level would climb from far below it. A record therefore
 * takes the evidence of a stop only while no level below m = 1 of its belief is under CRM_FLOOR_MARGIN
 * (the levels a stop raises; m = 1 stays as close to its neighbour as in exact CRM); otherwise the voxel
 * is promoted and the floor takes over, as in exact CRM. Pass-throughs only lower those levels, so
 * between stops the floor cannot bind in a way the record misses.
 *
 * Error bound. The compact log-mass at level j < N − 1 differs from the exact one by ΔL_j = −Σ R (plus the
 * lines' CRM_LINE_ERROR), so, with |x|³ ≤ τx² and t_j ≤ T = t_{N−2} (the largest odds below m = 1),
 *   |ΔL_j| ≤ S = (τ/3)·tilt2/(1 − τ) + odds3·T³/3,      odds3 = Σδ³ over the pass-throughs.
 * S bounds the log-mass error at every level below m = 1, however improbable that level is now, so it
 * holds whatever evidence the voxel receives later: beliefs whose log-masses differ by at most S differ
 * in total variation by at most e^(2S) − 1, before and after any further factors. (A bound weighted by
 * the present belief would not: a level the passes made improbable, where the series is worst since
 * t_j is largest, becomes the mode once returns arrive.) crm_compact_absorb keeps S ≤ τ/2: a simple
 * factor that would take it past goes to a line instead, or promotes the voxel. At m = 1, t is
 * infinite: the exact mass there is prior·∏δ_i·∏(1 + x_i); the compact form holds its upper bound
 * prior·(Σδ/k)^k·e^{Σx} (the arithmetic mean bounds the geometric), and 0 when Σδ = 0 (every pass
 * exact), so its error there is at most the compact mass p_top itself. crm_compact_belief reports
 *   bound = 2·S + p_top + 2·CRM_LINE_ERROR
 * (p_top only if odds1 > 0, the last term only if the record holds a line), and the engine keeps a voxel
 * compact while bound ≤ τ; otherwise it materialises the histogram (promotes the voxel) and goes on
 * there.
 */

/* What the lean tier makes of a factor (crm_factor_kind). */
#define CRM_FACTOR_IDENTITY 0 /* f ∝ 1 + x·m with |x| ≤ τ */
#define CRM_FACTOR_PASS 1     /* f ∝ (1 − m) + δ·m with 0 ≤ δ ≤ τ */
#define CRM_FACTOR_FULL 2     /* anything else: needs a histogram */
#define CRM_FACTOR_MARKER 3   /* a skip or none marker (b < 0) */
#define CRM_FACTOR_LINE 4     /* not simple, but a line of a compact record can hold it exactly */

/* The smallest value on [0, 1] of a factor a line holds: CRM_COMPACT_LINES of them multiply to at least
 * 2^-80, a normal float. */
#define CRM_LINE_MIN 9.5367431640625e-07 /* 2^-20 */
/* The smallest mass below m = 1 a record's belief may hold when it takes the evidence of a stop: 100 times
 * the floor (the floor, in the lean tier's comment above). */
#define CRM_FLOOR_MARGIN 1.0e-28f
/* The relative error of a mass from the lines (above): 2·CRM_COMPACT_LINES roundings of 2^-24 and the
 * masses read as 0, with room to spare. */
#define CRM_LINE_ERROR 1.0e-6

/* The crm_compact.line value of a factor f ∝ 1 + x·m of b > 0: −δ (δ = 1 + x) when x < 0 and δ > 0, w =
 * 1 / (1 + x) when x > 0 and w ≥ CRM_LINE_MIN; 0 when no line holds it (δ ≤ 0, w < CRM_LINE_MIN, x = 0). In
 * double, which every fp64 device divides correctly rounded. */
CRM_FN double crm_line_value(crm_factor f)
{
    const double sum = (double)f.a + (double)f.b; /* exact in double */
    if (f.a < 0.0f) return sum > 0.0 ? -(f.b == 1.0f ? sum : sum / (double)f.b) : 0.0;
    if (f.a > 0.0f) {
        const double w = (double)f.b / sum;
        return w >= CRM_LINE_MIN ? w : 0.0;
    }
    return 0.0;
}

/* Classifies a factor at tolerance τ; for the simple kinds, *value receives x or δ, for a line its
 * crm_compact.line value (crm_line_value); all computed in double, which every fp64 device divides
 * correctly rounded. */
CRM_FN int crm_factor_kind(crm_factor f, double tolerance, double* value)
{
    if (f.b < 0.0f) return CRM_FACTOR_MARKER;
    if (!(f.b > 0.0f)) return CRM_FACTOR_FULL; /* f ∝ m: all the evidence of a certain hit */
    /* The ray pass scales a factor with a ≤ 0 to b = 1 exactly (crm_scale_factor): no division then. */
    const double x = f.b == 1.0f ? (double)f.a : (double)f.a / (double)f.b;
    if (x >= -tolerance && x <= tolerance) {
        *value = x;
        return CRM_FACTOR_IDENTITY;
    }
    const double sum = (double)f.a + (double)f.b; /* exact in double */
    const double delta = f.b == 1.0f ? sum : sum / (double)f.b;
    if (delta >= 0.0 && delta <= tolerance) {
        *value = delta;
        return CRM_FACTOR_PASS;
    }
    /* A partial pass (τ < δ < 1) or the evidence of a stop, f ∝ w + (1 − w)·m, w = b / (a + b). */
    const double line = crm_line_value(f);
    if (line != 0.0) {
        *value = line;
        return CRM_FACTOR_LINE;
    }
    return CRM_FACTOR_FULL;
}

/* The lean tier's series bound S (above) of a record at tolerance τ; t3_top is T³ (crm_tier_t3_top). */
CRM_FN double crm_compact_series_bound(crm_compact c, double tolerance, double t3_top)
{
    return (tolerance / 3.0) * ((double)c.tilt2 / (1.0 - tolerance)) + (double)c.odds3 * t3_top / 3.0;
}

/* A record's lines as factors A + B·m (crm_types.h), the empty slots left out; returns how many. */
CRM_FN int crm_compact_lines(crm_compact c, float* a, float* b)
{
    int lines = 0;
    for (int j = 0; j < CRM_COMPACT_LINES; ++j) {
        const float w = c.line[j];
        if (w == 0.0f) continue;
        a[lines] = w > 0.0f ? w : 1.0f;
        b[lines] = w > 0.0f ? 1.0f - w : -1.0f - w;
        ++lines;
    }
    return lines;
}

/* The log-mass of one level of a compact record before the m = 1 correction, written once for a float and
 * for eight lanes: ln prior + k·ln(1 − m) + (tilt1·m − tilt2/2·m²) + (odds1·t − odds2/2·t²), in this order. */
#define CRM_COMPACT_LOG_MASS(ln_prior, k, ln1m, tilt1, m, half_tilt2, m2, odds1, t, half_odds2, t2)              \
    ((ln_prior) + (k) * (ln1m) + ((tilt1) * (m) - (half_tilt2) * (m2)) + ((odds1) * (t) - (half_odds2) * (t2)))

/* The m = 1 level of a compact record: 1 when its mass is taken as exactly 0 (every pass exact, or their
 * mean δ = odds1/k below 1e-30); else 0, with *ratio that mean δ, whose −ln, times k, the level's log-mass
 * loses (1 when there are no passes). */
CRM_FN int crm_compact_top_zero(crm_compact c, float* ratio)
{
    *ratio = 1.0f;
    if (!(c.passes > 0.0f)) return 0;
    const float r = (float)((double)c.odds1 / (double)c.passes);
    if (!(r >= 1.0e-30f)) return 1;
    *ratio = r;
    return 0;
}

/* crm_compact_belief's bound (above) of a record, given the normalised mass at m = 1 and its lines. */
CRM_FN double crm_compact_bound(crm_compact c, double tolerance, double t3_top, int top_zero, float top_mass, int lines)
{
    double bound = 2.0 * crm_compact_series_bound(c, tolerance, t3_top);
    if (c.passes > 0.0f && !top_zero) bound += (double)top_mass;
    if (lines > 0) bound += 2.0 * CRM_LINE_ERROR;
    return bound;
}

/* The map's tier table: CRM_TIER_ROWS rows of n floats. The first three the host computes in double and
 * rounds once (ln prior_j, ln(1 − m_j) and t_j = m_j / (1 − m_j), the last two 0 at m = 1, handled apart,
 * see above); crm_tier_table_powers derives the rest, the powers of m_j and t_j that every
 * materialisation and the series bound use, rounded as the expressions m·m, t·t and t·t·t are. */
#define CRM_TIER_LN_PRIOR 0
#define CRM_TIER_LN_1M 1
#define CRM_TIER_ODDS 2
#define CRM_TIER_M2 3
#define CRM_TIER_ODDS2 4
#define CRM_TIER_ODDS3 5
#define CRM_TIER_ROWS 6

CRM_FN void crm_tier_table_powers(float* table, const float* level, int n)
{
    for (int j = 0; j < n; ++j) {
        const float m = level[j], t = table[CRM_TIER_ODDS * n + j];
        table[CRM_TIER_M2 * n + j] = m * m;
        table[CRM_TIER_ODDS2 * n + j] = t * t;
        table[CRM_TIER_ODDS3 * n + j] = t * t * t;
    }
}

/* T³, the tier table's t³ at level N − 2, the largest below m = 1 (the series bound's argument). */
CRM_FN double crm_tier_t3_top(const CRM_GLOBAL float* table, int n) { return n >= 2 ? (double)table[CRM_TIER_ODDS3 * n + n - 2] : 0.0; }

/* Materialises a compact record: the n masses of its belief, normalised as crm_normalise does and floored
 * at CRM_MASS_FLOOR as every update is. `table` is the map's tier table (above). In the same passes, when
 * mean_out is not 0, the mean Σ m_j p_j summed exactly as crm_belief_stats sums it, and, when bound_out is
 * not 0, the bound above at tolerance τ. Three passes over the levels: the log-masses and their largest
 * value; e^(L_j − top), times the lines, and its sum; the normalisation with the mean. */
CRM_FN void crm_compact_belief(crm_compact c, const CRM_GLOBAL float* table, const float* level, int n, double tolerance,
                               float* p, float* mean_out, double* bound_out)
{
    const CRM_GLOBAL float* ln1m = table + CRM_TIER_LN_1M * n;
    const CRM_GLOBAL float* odds = table + CRM_TIER_ODDS * n;
    const CRM_GLOBAL float* m2 = table + CRM_TIER_M2 * n;
    const CRM_GLOBAL float* t2 = table + CRM_TIER_ODDS2 * n;
    const float half_tilt2 = c.tilt2 * 0.5f, half_odds2 = c.odds2 * 0.5f;
    const crm_f8 k8 = CRM_F8_SPLAT(c.passes), tilt1 = CRM_F8_SPLAT(c.tilt1), tilt2 = CRM_F8_SPLAT(half_tilt2);
    const crm_f8 odds1 = CRM_F8_SPLAT(c.odds1), odds2 = CRM_F8_SPLAT(half_odds2);
    const int last = n - 1;
    int j;
    float a[CRM_COMPACT_LINES], b[CRM_COMPACT_LINES];
    crm_f8 line_a[CRM_COMPACT_LINES], line_b[CRM_COMPACT_LINES];
    const int lines = crm_compact_lines(c, a, b);
    for (j = 0; j < lines; ++j) {
        line_a[j] = CRM_F8_SPLAT(a[j]);
        line_b[j] = CRM_F8_SPLAT(b[j]);
    }
    /* m = 1: the pass-throughs' ∏δ_i by its bound (odds1/k)^k, or exactly 0 when every pass was exact
     * (taken first: it does not depend on the levels' passes). */
    float ratio = 1.0f, neg_ln_ratio = 0.0f;
    const int top_zero = crm_compact_top_zero(c, &ratio);
    if (c.passes > 0.0f && !top_zero) {
        float r[8];
        CRM_F8_STORE(crm_neg_ln8(CRM_F8_SPLAT(ratio)), r);
        neg_ln_ratio = r[0];
    }
    /* Log-masses and their largest value, eight levels at a time, then one at a time (the same operations
     * in the same order); the m = 1 level last, since its pass-through term differs. */
    crm_f8 top8 = CRM_F8_SPLAT(-3.0e38f);
    float top = -3.0e38f;
    for (j = 0; j + 8 <= last; j += 8) {
        const crm_f8 v = CRM_COMPACT_LOG_MASS(CRM_F8_LOAD(table + j), k8, CRM_F8_LOAD(ln1m + j), tilt1, CRM_F8_LOAD(level + j), tilt2,
                                              CRM_F8_LOAD(m2 + j), odds1, CRM_F8_LOAD(odds + j), odds2, CRM_F8_LOAD(t2 + j));
        CRM_F8_STORE(v, p + j);
        top8 = v > top8 ? v : top8;
    }
    for (; j < n; ++j) {
        p[j] = CRM_COMPACT_LOG_MASS(table[j], c.passes, ln1m[j], c.tilt1, level[j], half_tilt2, m2[j], c.odds1, odds[j], half_odds2, t2[j]);
        if (j < last) top = p[j] > top ? p[j] : top;
    }
    if (!top_zero) { /* else the level is left out of the largest value, and set to 0 below */
        p[last] = p[last] - c.passes * neg_ln_ratio;
        top = p[last] > top ? p[last] : top;
    }
    {
        /* The largest lane, in a tree (the maximum does not depend on the order). */
        float tt[8];
        CRM_F8_STORE(top8, tt);
        const float ta = tt[0] > tt[1] ? tt[0] : tt[1], tb = tt[2] > tt[3] ? tt[2] : tt[3];
        const float td = tt[4] > tt[5] ? tt[4] : tt[5], te = tt[6] > tt[7] ? tt[6] : tt[7];
        const float tab = ta > tb ? ta : tb, tde = td > te ? td : te;
        const float lanes = tab > tde ? tab : tde;
        top = lanes > top ? lanes : top;
    }
    /* e^(L_j − top), times the lines, and their sum in crm_normalise's order; the m = 1 level exactly 0
     * when top_zero. */
    const crm_f8 top_v = CRM_F8_SPLAT(top);
    crm_f8 acc = CRM_F8_SPLAT(0.0f);
    float tail = 0.0f;
    for (j = 0; j + 8 <= n; j += 8) {
        crm_f8 e = crm_exp8(CRM_F8_LOAD(p + j) - top_v);
        if (lines > 0) e = crm_times_lines8(e, CRM_F8_LOAD(level + j), line_a, line_b, lines);
        CRM_F8_STORE(e, p + j);
        if (top_zero && j + 8 == n) {
            p[last] = 0.0f;
            e = CRM_F8_LOAD(p + j);
        }
        acc = acc + e;
    }
    if (j < n) {
        float x[8];
        int l;
        for (l = 0; l < 8; ++l) x[l] = j + l < n ? p[j + l] - top : -100.0f;
        crm_f8 e = crm_exp8(CRM_F8_LOAD(x));
        if (lines > 0) {
            float m[8];
            for (l = 0; l < 8; ++l) m[l] = j + l < n ? level[j + l] : 0.0f;
            e = crm_times_lines8(e, CRM_F8_LOAD(m), line_a, line_b, lines);
        }
        CRM_F8_STORE(e, x);
        if (top_zero) x[last - j] = 0.0f;
        for (l = 0; j + l < n; ++l) {
            p[j + l] = x[l];
            tail = tail + x[l];
        }
    }
    /* Normalise, floor, and the mean in crm_belief_stats' order. */
    const float inv = crm_recip(CRM_F8_SUM(acc) + tail);
    const crm_f8 inv8 = CRM_F8_SPLAT(inv), floor8 = CRM_F8_SPLAT(CRM_MASS_FLOOR);
    crm_f8 mean8 = CRM_F8_SPLAT(0.0f);
    float mean_tail = 0.0f;
    for (j = 0; j + 8 <= n; j += 8) {
        crm_f8 v = CRM_F8_LOAD(p + j) * inv8;
        v = v > floor8 ? v : floor8;
        CRM_F8_STORE(v, p + j);
        mean8 = mean8 + v * CRM_F8_LOAD(level + j);
    }
    for (; j < n; ++j) {
        float v = p[j] * inv;
        v = v > CRM_MASS_FLOOR ? v : CRM_MASS_FLOOR;
        p[j] = v;
        mean_tail = mean_tail + v * level[j];
    }
    if (mean_out) *mean_out = CRM_F8_SUM(mean8) + mean_tail;
    if (bound_out) *bound_out = crm_compact_bound(c, tolerance, crm_tier_t3_top(table, n), top_zero, p[last], lines);
}

/* The sum of eight accumulators a[0..7] in CRM_F8_SUM's tree. */
#define CRM_SUM8_TREE(a) ((((a)[0] + (a)[1]) + ((a)[2] + (a)[3])) + (((a)[4] + (a)[5]) + ((a)[6] + (a)[7])))

/* Records per crm_compact_stats16 call. */
#define CRM_COMPACT_BATCH 16

/* Touched voxels per work-item of a CPU device's K2 (crm_k2_mixed): several CRM_COMPACT_BATCH, so that
 * the compact voxels among them, which it gathers for crm_compact_stats16, mostly fill its lanes. */
#define CRM_K2_MIXED_VOXELS (4 * CRM_COMPACT_BATCH)

/* crm_compact_belief's mean and bound for `count` ≤ CRM_COMPACT_BATCH records at once, one record per
 * lane, bit for bit what crm_compact_belief gives each of them: the same operations on each level, the
 * sums in the same order (lane l of its eight-level partial sums is accumulator l here, then the same
 * tree and the same tail). One record's three passes each wait on the last (the largest log-mass, then
 * the sum), so a core that takes one record at a time leaves its vector units mostly idle; sixteen at a
 * time fill them (a 512-bit unit in one instruction, narrower units with two or four independent
 * streams). The host's belief pass and a CPU device's (crm_k2_mixed) use it; a GPU runs one record per
 * work-item. When var_out is not 0 it also receives each belief's variance, as crm_belief_stats gives it;
 * when total_out is not 0, the sum of each belief's masses (1 up to rounding, unless a record's sums are
 * so large that its log-masses overflow: a loader's check); bound_out may be 0. 1 ≤ count ≤
 * CRM_COMPACT_BATCH. */
CRM_FN void crm_compact_stats16(const crm_compact* c, int count, const CRM_GLOBAL float* table, const float* level, int n,
                               double tolerance, float* mean_out, float* var_out, double* bound_out, float* total_out)
{
    const CRM_GLOBAL float* ln1m = table + CRM_TIER_LN_1M * n;
    const CRM_GLOBAL float* odds = table + CRM_TIER_ODDS * n;
    const CRM_GLOBAL float* m2 = table + CRM_TIER_M2 * n;
    const CRM_GLOBAL float* t2 = table + CRM_TIER_ODDS2 * n;
    const int last = n - 1, blocks = n - n % 8;
    const crm_fx16 zero = CRM_FX16_SPLAT(0.0f);
    float k[CRM_COMPACT_BATCH], tilt1[CRM_COMPACT_BATCH], tilt2[CRM_COMPACT_BATCH], odds1[CRM_COMPACT_BATCH], odds2[CRM_COMPACT_BATCH];
    float ratio[CRM_COMPACT_BATCH], top_zero[CRM_COMPACT_BATCH], has_lines[CRM_COMPACT_BATCH];
    float a[CRM_COMPACT_BATCH][CRM_COMPACT_LINES], b[CRM_COMPACT_BATCH][CRM_COMPACT_LINES];
    float la[CRM_COMPACT_LINES][CRM_COMPACT_BATCH], lb[CRM_COMPACT_LINES][CRM_COMPACT_BATCH];
    int lines[CRM_COMPACT_BATCH], most_lines = 0, r, i, j;
    /* The records across the lanes (lanes past `count` repeat the first); a lane's missing lines read
     * 1 + 0·m, which leaves its product as it is, and lanes without lines skip the product. */
    for (r = 0; r < CRM_COMPACT_BATCH; ++r) {
        const crm_compact x = c[r < count ? r : 0];
        k[r] = x.passes;
        tilt1[r] = x.tilt1;
        tilt2[r] = x.tilt2 * 0.5f;
        odds1[r] = x.odds1;
        odds2[r] = x.odds2 * 0.5f;
        lines[r] = crm_compact_lines(x, a[r], b[r]);
        most_lines = lines[r] > most_lines ? lines[r] : most_lines;
        for (i = 0; i < CRM_COMPACT_LINES; ++i) {
            la[i][r] = i < lines[r] ? a[r][i] : 1.0f;
            lb[i][r] = i < lines[r] ? b[r][i] : 0.0f;
        }
        has_lines[r] = lines[r] > 0 ? 1.0f : 0.0f;
        top_zero[r] = crm_compact_top_zero(x, &ratio[r]) ? 1.0f : 0.0f;
    }
    crm_fx16 line_a[CRM_COMPACT_LINES], line_b[CRM_COMPACT_LINES];
    for (i = 0; i < most_lines; ++i) {
        line_a[i] = CRM_FX16_LOAD(la[i]);
        line_b[i] = CRM_FX16_LOAD(lb[i]);
    }
    const crm_fx16 kv = CRM_FX16_LOAD(k), tilt1_v = CRM_FX16_LOAD(tilt1), tilt2_v = CRM_FX16_LOAD(tilt2);
    const crm_fx16 odds1_v = CRM_FX16_LOAD(odds1), odds2_v = CRM_FX16_LOAD(odds2);
    const crm_fx16 zero_top = CRM_FX16_LOAD(top_zero), with_lines = CRM_FX16_LOAD(has_lines);
    /* −ln of the mean δ where the m = 1 level has one and there are passes, else 0 (crm_compact_belief). */
    crm_fx16 neg_ln = crm_neg_ln16(CRM_FX16_LOAD(ratio));
    neg_ln = ((kv > zero) & (zero_top == zero)) ? neg_ln : zero;
    /* Log-masses and their largest value (below m = 1, then m = 1 unless its mass is 0). */
    crm_fx16 p[CRM_BELIEF_CAPACITY];
    crm_fx16 top = CRM_FX16_SPLAT(-3.0e38f);
    for (j = 0; j < n; ++j) {
        p[j] = CRM_COMPACT_LOG_MASS(CRM_FX16_SPLAT(table[j]), kv, CRM_FX16_SPLAT(ln1m[j]), tilt1_v, CRM_FX16_SPLAT(level[j]), tilt2_v,
                                    CRM_FX16_SPLAT(m2[j]), odds1_v, CRM_FX16_SPLAT(odds[j]), odds2_v, CRM_FX16_SPLAT(t2[j]));
        if (j < last) top = p[j] > top ? p[j] : top;
    }
    {
        const crm_fx16 v = p[last] - kv * neg_ln;
        p[last] = zero_top == zero ? v : p[last];
        top = ((zero_top == zero) & (v > top)) ? v : top;
    }
    /* e^(L_j − top), times the lines, the m = 1 level 0 where it has no mass; the sum: accumulator l takes
     * the levels 8·i + l of the whole blocks, then the tree, then the levels past them in order. */
    crm_fx16 acc[8], tail = zero;
    for (i = 0; i < 8; ++i) acc[i] = zero;
    for (j = 0; j < n; ++j) {
        crm_fx16 e = crm_exp16(p[j] - top);
        if (most_lines > 0) {
            const crm_fx16 v = crm_times_lines16(e, CRM_FX16_SPLAT(level[j]), line_a, line_b, most_lines);
            e = with_lines > zero ? v : e;
        }
        if (j == last) e = zero_top > zero ? zero : e;
        p[j] = e;
        if (j < blocks)
            acc[j % 8] = acc[j % 8] + e;
        else
            tail = tail + e;
    }
    const crm_fx16 inv = crm_recip16(CRM_SUM8_TREE(acc) + tail);
    /* Normalise, floor, and the mean, summed as above. */
    const crm_fx16 floor8 = CRM_FX16_SPLAT(CRM_MASS_FLOOR);
    for (i = 0; i < 8; ++i) acc[i] = zero;
    tail = zero;
    for (j = 0; j < n; ++j) {
        crm_fx16 v = p[j] * inv;
        v = v > floor8 ? v : floor8;
        p[j] = v;
        if (j < blocks)
            acc[j % 8] = acc[j % 8] + v * CRM_FX16_SPLAT(level[j]);
        else
            tail = tail + v * CRM_FX16_SPLAT(level[j]);
    }
    float mean[CRM_COMPACT_BATCH], top_mass[CRM_COMPACT_BATCH], var[CRM_COMPACT_BATCH];
    const crm_fx16 mean_v = CRM_SUM8_TREE(acc) + tail;
    CRM_FX16_STORE(mean_v, mean);
    CRM_FX16_STORE(p[last], top_mass);
    if (var_out) { /* crm_belief_var's sum, about the mean */
        for (i = 0; i < 8; ++i) acc[i] = zero;
        tail = zero;
        for (j = 0; j < n; ++j) {
            const crm_fx16 d = CRM_FX16_SPLAT(level[j]) - mean_v;
            if (j < blocks)
                acc[j % 8] = acc[j % 8] + p[j] * (d * d);
            else
                tail = tail + p[j] * (d * d);
        }
        CRM_FX16_STORE(CRM_SUM8_TREE(acc) + tail, var);
    }
    float total[CRM_COMPACT_BATCH];
    if (total_out) {
        crm_fx16 sum = zero;
        for (j = 0; j < n; ++j) sum = sum + p[j];
        CRM_FX16_STORE(sum, total);
    }
    const double t3_top = crm_tier_t3_top(table, n);
    for (r = 0; r < count; ++r) {
        mean_out[r] = mean[r];
        if (var_out) var_out[r] = var[r];
        if (total_out) total_out[r] = total[r];
        if (bound_out) bound_out[r] = crm_compact_bound(c[r], tolerance, t3_top, top_zero[r] != 0.0f, top_mass[r], lines[r]);
    }
}

/* The belief of a compact record (crm_compact_belief without the statistics). */
CRM_FN void crm_compact_expand(crm_compact c, const CRM_GLOBAL float* table, const float* level, int n, float* p)
{
    crm_compact_belief(c, table, level, n, 0.0, p, 0, 0);
}

/* Adds factors[order[k]], k = 0, 1, …, in order to a compact record at tolerance τ until the first it
 * cannot take, and returns how many it took (count when it took them all). A simple factor goes into the
 * sums while the series bound S stays ≤ τ/2, else into a free line like any factor a line holds; a
 * factor with neither needs a histogram. The evidence of a stop is taken only while no level below
 * m = 1 of the record's belief is under CRM_FLOOR_MARGIN (the floor, above). `table` and `level` as
 * crm_compact_belief takes them. Skip markers are counted in *skipped; none markers are passed over. */
CRM_FN int crm_compact_absorb(CRM_GLOBAL crm_compact* record, const CRM_GLOBAL crm_factor* factors, const CRM_GLOBAL crm_u32* order,
                              int count, double tolerance, const CRM_GLOBAL float* table, const float* level, int n, int* skipped)
{
    const double t3_top = crm_tier_t3_top(table, n);
    crm_compact c = *record;
    int k = 0;
    for (; k < count; ++k) {
        const crm_factor f = factors[order[k]];
        double value = 0.0;
        const int kind = crm_factor_kind(f, tolerance, &value);
        if (kind == CRM_FACTOR_FULL) break;
        if (kind == CRM_FACTOR_MARKER) {
            if (f.b == CRM_SKIP_B) *skipped = *skipped + 1;
            continue;
        }
        if (kind != CRM_FACTOR_LINE) {
            const float v = (float)value;
            crm_compact d = c;
            if (kind == CRM_FACTOR_IDENTITY) {
                d.tilt1 = d.tilt1 + v;
                d.tilt2 = d.tilt2 + v * v;
            } else {
                d.passes = d.passes + 1.0f;
                d.odds1 = d.odds1 + v;
                d.odds2 = d.odds2 + v * v;
                d.odds3 = d.odds3 + v * v * v;
            }
            if (crm_compact_series_bound(d, tolerance, t3_top) <= 0.5 * tolerance) {
                c = d;
                continue;
            }
            value = crm_line_value(f); /* past the series' bound: exactly, in a line */
            if (value == 0.0) break;
        }
        int i = 0;
        while (i < CRM_COMPACT_LINES && c.line[i] != 0.0f) ++i;
        if (i == CRM_COMPACT_LINES) break; /* every line taken: needs a histogram */
        if (value > 0.0) { /* a stop raises the levels that passes lowered: none may sit at the floor */
            float p[CRM_BELIEF_CAPACITY];
            crm_compact_belief(c, table, level, n, 0.0, p, 0, 0);
            int j = 0;
            while (j < n - 1 && p[j] >= CRM_FLOOR_MARGIN) ++j;
            if (j < n - 1) break;
        }
        c.line[i] = (float)value;
    }
    *record = c;
    return k;
}

/* Whether a record whose belief has the error bound `bound` (crm_compact_belief) must be promoted. */
CRM_FN int crm_compact_promotes(double bound, double tolerance) { return bound > tolerance ? 1 : 0; }

/* K2 for a compact voxel: takes its factors in order while the record can (crm_compact_absorb, skip
 * markers counted in *skipped) and returns how many it took. When it took them all, *mean_out receives the
 * mean of the belief the record now holds (the value every query of it reads) and *promote is 1 if the
 * record's error bound exceeds τ; when it took fewer, *promote is 1 and the mean is left to the caller,
 * which materialises the histogram (crm_compact_expand) and applies the remaining factors there. The host
 * backends and a CPU device do the same CRM_COMPACT_BATCH voxels at a time: crm_compact_absorb for each,
 * then crm_compact_stats16. */
CRM_FN int crm_update_compact(CRM_GLOBAL crm_compact* record, const CRM_GLOBAL float* table, const float* level, int n,
                              const CRM_GLOBAL crm_factor* factors, const CRM_GLOBAL crm_u32* order, int count,
                              double tolerance, float* mean_out, int* skipped, int* promote)
{
    const int taken = crm_compact_absorb(record, factors, order, count, tolerance, table, level, n, skipped);
    if (taken < count) {
        *promote = 1;
        return taken;
    }
    float p[CRM_BELIEF_CAPACITY];
    double bound = 0.0;
    crm_compact_belief(*record, table, level, n, tolerance, p, mean_out, &bound);
    *promote = crm_compact_promotes(bound, tolerance);
    return taken;
}

/* ---------------------------------------------------------------------------------------------- */
/* Traversal (crm.md §2: each voxel a ray crosses once, in order)                                 */

/* Amanatides & Woo's 3D DDA in the cell-centred index convention of crmap/map.h (voxel (i, j, k) is
 * centred at (i, j, k) · s; the continuous index coordinate of x is x / s + ½, whose floor is the voxel
 * that holds x). Every backend traverses with it: the host through crmap/traversal.h, the device
 * pipeline one work-item per ray. Everything is in double with contraction off, so both sides visit
 * the same voxels with the same distances. Preconditions (the integrator checks them of every ray):
 * s > 0, d a unit vector, extent finite and ≥ 0, both ends of the segment inside ±2^30 voxels. */
typedef struct crm_dda {
    double o[3], d[3];          /* origin (m) and unit direction, world frame */
    double t_max[3], t_delta[3]; /* distance to the next plane of each axis, and between planes */
    double s, extent;           /* voxel edge (m), segment length (m) */
    int ijk[3], step[3];        /* the current voxel; ±1 or 0 per axis */
    int done;                   /* the segment's last voxel was emitted */
    crm_i64 remaining;          /* the bound on voxels still to emit (crm_max_traversal_steps) */
} crm_dda;

/* The most voxels a traversal of a segment of extent_m visits at voxel edge s: the segment crosses at
 * most extent_m / s + 1 planes per axis. */
CRM_FN crm_i64 crm_max_traversal_steps(double extent_m, double s) { return 3 * ((crm_i64)(extent_m * (1.0 / s)) + 2); }

/* Starts the traversal of origin + t · direction, t ∈ [0, extent_m], at the voxel that holds origin. */
CRM_FN void crm_dda_begin(crm_dda* t, double ox, double oy, double oz, double dx, double dy, double dz,
                          double extent_m, double s)
{
    const double inv_s = 1.0 / s;
    t->o[0] = ox; t->o[1] = oy; t->o[2] = oz;
    t->d[0] = dx; t->d[1] = dy; t->d[2] = dz;
    t->s = s;
    t->extent = extent_m;
    t->done = 0;
    t->remaining = crm_max_traversal_steps(extent_m, s);
    for (int a = 0; a < 3; ++a) {
        const double u = t->o[a] * inv_s + 0.5;
        t->ijk[a] = (int)CRM_M(floor)(u);
        if (t->d[a] > 0.0) {
            t->step[a] = 1;
            t->t_delta[a] = s / t->d[a];
            t->t_max[a] = ((double)t->ijk[a] + 1.0 - u) * t->t_delta[a];
        } else if (t->d[a] < 0.0) {
            t->step[a] = -1;
            t->t_delta[a] = -s / t->d[a];
            t->t_max[a] = (u - (double)t->ijk[a]) * t->t_delta[a];
        } else {
            t->step[a] = 0;
            t->t_delta[a] = (double)INFINITY;
            t->t_max[a] = (double)INFINITY;
        }
    }
}

/* The next voxel of the traversal into ijk, with r_m, the distance (m) from the origin to the projection
 * of its centre on the ray; returns 0 (writing nothing) once the voxel that holds the segment's end has
 * been emitted. */
CRM_FN int crm_dda_next(crm_dda* t, int* ijk, double* r_m)
{
    if (t->done || t->remaining <= 0) return 0;
    --t->remaining;
    for (int a = 0; a < 3; ++a) ijk[a] = t->ijk[a];
    *r_m = ((double)t->ijk[0] * t->s - t->o[0]) * t->d[0] + ((double)t->ijk[1] * t->s - t->o[1]) * t->d[1] +
           ((double)t->ijk[2] * t->s - t->o[2]) * t->d[2];
    /* The axis whose next plane is nearest (the lowest on a tie), chosen and stepped without branching
     * on it: the choice follows the ray's direction from step to step, which a branch predictor cannot;
     * the other axes add 0, which changes no value. */
    const double t0 = t->t_max[0], t1 = t->t_max[1], t2 = t->t_max[2];
    const int pick1 = t1 < t0;
    const double t01 = pick1 ? t1 : t0;
    const int pick2 = t2 < t01;
    const double t_next = pick2 ? t2 : t01;
    if (!(t_next <= t->extent)) {
        t->done = 1;
    } else {
        const int a1 = pick1 && !pick2, a2 = pick2, a0 = !a1 && !a2;
        t->ijk[0] += a0 ? t->step[0] : 0;
        t->ijk[1] += a1 ? t->step[1] : 0;
        t->ijk[2] += a2 ? t->step[2] : 0;
        t->t_max[0] += a0 ? t->t_delta[0] : 0.0;
        t->t_max[1] += a1 ? t->t_delta[1] : 0.0;
        t->t_max[2] += a2 ? t->t_delta[2] : 0.0;
    }
    return 1;
}

#if !defined(__OPENCL_VERSION__) && defined(__GNUC__) && !defined(__clang__)
#pragma GCC diagnostic pop
#elif !defined(__OPENCL_VERSION__) && defined(__clang__)
#pragma clang diagnostic pop
#endif

#endif /* CRMAP_KERNELS_CRM_MATH_H */
