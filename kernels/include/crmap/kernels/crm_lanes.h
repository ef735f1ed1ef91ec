/*
 * crm_lanes.h: the lane-wise helpers of crm_math.h, written once for any number of float lanes.
 *
 * crm_math.h includes this file once per width it computes with (8 and 16 lanes), after defining
 * CRM_LANES (the width), CRM_LV / CRM_LV_I / CRM_LV_U (float, int32 and uint32 lanes) and the
 * operations CRM_LV_SPLAT, CRM_LV_TO_I (float to int, truncating), CRM_LV_I_TO_F, CRM_LV_U_AS_F,
 * CRM_LV_F_AS_U, CRM_LV_U_AS_I, CRM_LV_I_AS_U and, for OpenCL, CRM_LV_TO_DOUBLE / CRM_LV_FROM_DOUBLE;
 * each function's name ends in the width (crm_exp8, crm_exp16). Every lane gets the same operations in the same order at every width, so a value does
 * not depend on how many lanes computed it. The file undefines those parameters at its end. The OpenCL
 * source embeds this file at each include (cmake/embed_kernels.cmake). Not a header of its own: no
 * include guard.
 */
#define CRM_LANE_PASTE_(name, width) name##width
#define CRM_LANE_PASTE(name, width) CRM_LANE_PASTE_(name, width)
#define CRM_LANE_FN(name) CRM_LANE_PASTE(name, CRM_LANES)

/* crm_recip lane-wise: in OpenCL, whose float division is not correctly rounded, through double. */
CRM_FN CRM_LV CRM_LANE_FN(crm_recip)(CRM_LV s)
{
#if defined(__OPENCL_VERSION__)
    return CRM_LV_FROM_DOUBLE(1.0 / CRM_LV_TO_DOUBLE(s));
#else
    return CRM_LV_SPLAT(1.0f) / s;
#endif
}

/* e^x for x ≤ 0, lane-wise, from +, × and bit operations only (the same bits on every device): x = k·ln2 + r
 * with a two-part ln2 (k·ln2_hi is exact), then the degree-6 Taylor polynomial of e^r for |r| ≤ ln2/2
 * (truncation below 2e-7 relative). Lanes below −87 read 0: far under the mass floor once normalised. */
CRM_FN CRM_LV CRM_LANE_FN(crm_exp)(CRM_LV x)
{
    const CRM_LV low = CRM_LV_SPLAT(-87.0f);
    const CRM_LV xc = x < low ? low : x;
    const CRM_LV_I k = CRM_LV_TO_I(xc * 0x1.715476p+0f - 0.5f); /* truncation of y − ½ rounds y ≤ 0 */
    const CRM_LV kf = CRM_LV_I_TO_F(k);
    CRM_LV r = xc - kf * 0x1.63p-1f;
    r = r - kf * -0x1.bd0106p-13f;
    CRM_LV p = r * 0x1.6c16c2p-10f + 0x1.111112p-7f;
    p = p * r + 0x1.555556p-5f;
    p = p * r + 0x1.555556p-3f;
    p = p * r + 0.5f;
    p = p * r + 1.0f;
    p = p * r + 1.0f;
    const CRM_LV v = p * CRM_LV_U_AS_F(CRM_LV_I_AS_U(k + 127) << 23);
    return x < low ? CRM_LV_SPLAT(0.0f) : v;
}

/* −ln(x) for normal 0 < x ≤ 1 (slightly above 1 reads as −0), lane-wise: the exponent bits plus a
 * degree-5 minimax polynomial of log2 on the mantissa (error below 1.1e-5 nat). */
CRM_FN CRM_LV CRM_LANE_FN(crm_neg_ln)(CRM_LV x)
{
    const CRM_LV_U u = CRM_LV_F_AS_U(x);
    const CRM_LV e = CRM_LV_I_TO_F(CRM_LV_U_AS_I(u >> 23) - 127);
    const CRM_LV t = CRM_LV_U_AS_F((u & 0x7fffffu) | 0x3f800000u) - 1.0f;
    const CRM_LV log2_m =
        t * (1.4419169f + t * (-0.70909543f + t * (0.41560340f + t * (-0.19357294f + t * 0.045148044f))));
    return -(e + log2_m) * 0.6931472f;
}

/* e · ∏ line_i(m) over `lines` ≥ 1 lines A + B·m (crm_compact_lines), lane-wise: levels of one record (a
 * and b splats) or one level of several records; products below the smallest normal float read 0, so
 * devices that flush subnormals give the same bits. */
CRM_FN CRM_LV CRM_LANE_FN(crm_times_lines)(CRM_LV e, CRM_LV m, const CRM_LV* a, const CRM_LV* b, int lines)
{
    CRM_LV g = a[0] + b[0] * m;
    for (int i = 1; i < lines; ++i) g = g * (a[i] + b[i] * m);
    const CRM_LV v = e * g;
    return v < CRM_LV_SPLAT(1.17549435e-38f) ? CRM_LV_SPLAT(0.0f) : v;
}

#undef CRM_LANE_FN
#undef CRM_LANE_PASTE
#undef CRM_LANE_PASTE_
#undef CRM_LANES
#undef CRM_LV
#undef CRM_LV_I
#undef CRM_LV_U
#undef CRM_LV_SPLAT
#undef CRM_LV_TO_I
#undef CRM_LV_I_TO_F
#undef CRM_LV_U_AS_F
#undef CRM_LV_F_AS_U
#undef CRM_LV_U_AS_I
#undef CRM_LV_I_AS_U
#undef CRM_LV_TO_DOUBLE
#undef CRM_LV_FROM_DOUBLE
