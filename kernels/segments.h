#pragma once
// A segment's emission profile (render/segments.py's module doc, its twin `profile`), for
// the segment splat (segments.cl) and the raytrace reference (raytrace.cl). A record
// (SegmentSplat.records), float16: s0-s2 the start a, s3 the length L, s4-s6 the unit
// axis e; a segment's core: s7 its support W, s8 its norm 4 / (pi W^2); or a chord's glow:
// s9 its norm g c (> 0), sa 1 / R, sb the core's width squared w^2, sc its reach R_g;
// sd-sf the RGB intensity per length. Positions in grid-aligned world coordinates
// (continuous voxel index times the voxel's sides).
#include "common.h"

// max, min, sqrt and any for 8 lanes by operators and clang's scalar builtin: PyPI's PoCL
// calls its vector builtins, spilling every live register at each call (docs/pocl-notes.md,
// section 12). max8(x, c) and min8(x, c) are c where x is NaN, as fmax and fmin.
INLINE float8 max8(float8 x, float8 c) { return x > c ? x : c; }
INLINE float8 min8(float8 x, float8 c) { return x < c ? x : c; }
INLINE float8 sqrt8(float8 x) {
    return (float8)(sqrt_inline(x.s0), sqrt_inline(x.s1), sqrt_inline(x.s2), sqrt_inline(x.s3),
                    sqrt_inline(x.s4), sqrt_inline(x.s5), sqrt_inline(x.s6), sqrt_inline(x.s7));
}
INLINE int any8(int8 m) {
    int4 o = m.lo | m.hi;
    return (o.x | o.y | o.z | o.w) < 0;
}

// G(u), the cumulative of the bump 35/32 (1 - u^2)^3 on [-1, 1], clamped: 0 below, 1 above
INLINE float8 segment_ramp8(float8 u) {
    u = min8(max8(u, -1.0f), 1.0f);
    float8 u2 = u * u;
    return 0.5f + (35.0f / 32.0f) * u * (1.0f + u2 * (-1.0f + u2 * (0.6f - u2 * (1.0f / 7.0f))));
}

// H(s) = G(s / W) - G((s - L) / W): the segment of length L convolved with the bump of
// half-width W (inv = 1 / W), at places s along the axis from the start
INLINE float8 segment_along8(float8 s, float length, float inv) {
    return segment_ramp8(s * inv) - segment_ramp8((s - length) * inv);
}

// A glow's profile over its norm at q^2 = rho^2 + w^2, within its reach (rho <= R_g):
// exp(-q / R) / q (1 - rho^2 / R_g^2)^2 without its 1 / q (the caller's: the line integral
// cancels it)
INLINE float8 segment_glow8(float16 r, float8 q, float8 q2) {
    float8 t = max8(1.0f - (q2 - r.sb) * (1.0f / (r.sc * r.sc)), 0.0f);
    return exp_neg8(q * r.sa) * t * t;
}

// The profile (emission over the intensity per length) of record r, a core or (r.s9 > 0)
// a glow, at 8 lanes' offsets (dx, dy, dz) from its start; exactly 0 outside its support.
INLINE float8 segment_profile8(float16 r, float8 dx, float8 dy, float8 dz) {
    float8 s = dx * r.s4 + dy * r.s5 + dz * r.s6;
    float8 rho2 = max8(dx * dx + dy * dy + dz * dz - s * s, 0.0f);
    int glow = r.s9 > 0.0f;
    float inv = 1.0f / (glow ? r.sc : r.s7);
    float8 w;
    if (glow) {
        float8 q2 = rho2 + r.sb, q = sqrt8(q2);
        w = r.s9 * segment_glow8(r, q, q2) / q;
    } else {
        float8 t = max8(1.0f - rho2 * (inv * inv), 0.0f);
        w = r.s8 * t * t * t;
    }
    return w * segment_along8(s, r.s3, inv);
}

// How far from its line, and beyond its ends, segment r emits: its support's radius.
INLINE float segment_support(float16 r) { return r.s9 > 0.0f ? r.sc : r.s7; }

// The interval (in voxels from x0) of a row of voxels, x0 + i at offsets (dx0 + i hx, dy,
// dz) from segment r's start, inside the cylinder of radius rs around the segment that
// reaches rs beyond both ends (its support, widened by a hundredth of a voxel against
// float32 rounding); empty (x > y) where the row misses it. The row's squared distance
// from the line is a quadratic in i, its place along the axis linear.
INLINE float2 segment_row(float16 r, float dy, float dz, float rs, float dx0, float hx) {
    float ex = r.s4, s0 = dx0 * ex + dy * r.s5 + dz * r.s6;
    float c = dx0 * dx0 + dy * dy + dz * dz - s0 * s0;   // rho^2 at i = 0
    float a = (1.0f - ex * ex) * hx * hx, b = (dx0 - s0 * ex) * hx;  // rho^2 = a i^2 + 2 b i + c
    float rr = rs + 0.01f * hx;
    float lo = -INFINITY, hi = INFINITY;
    if (a > 1e-12f * rr * rr) {
        float disc = b * b - a * (c - rr * rr);
        if (disc < 0.0f) return (float2)(1.0f, 0.0f);
        float q = sqrt(disc);
        lo = (-b - q) / a;
        hi = (-b + q) / a;
    } else if (c > rr * rr) {
        return (float2)(1.0f, 0.0f);
    }
    float sx = ex * hx;  // s = s0 + sx i within [-rr, L + rr]
    if (fabs(sx) > 1e-12f * rr) {
        float t0 = (-rr - s0) / sx, t1 = (r.s3 + rr - s0) / sx;
        lo = fmax(lo, fmin(t0, t1));
        hi = fmin(hi, fmax(t0, t1));
    } else if (s0 < -rr || s0 > r.s3 + rr) {
        return (float2)(1.0f, 0.0f);
    }
    return (float2)(lo, hi);
}

// Gauss-Legendre's nodes and weights on [-1, 1], positive half (the rule is symmetric): on
// 8 nodes exact for polynomials of degree 15, so for a core's line integral (its profile is
// of degree 6 along a ray, its ramp of degree 7 between the points where it clamps, and C3
// there); on GLOW_NODES for a glow's (render/reference.py, the twin's GLOW_NODES)
__constant float GL8_NODE[4] = {0.18343464f, 0.52553241f, 0.79666648f, 0.96028986f};
__constant float GL8_WEIGHT[4] = {0.36268378f, 0.31370665f, 0.22238103f, 0.10122854f};
#ifndef GLOW_NODES
#define GLOW_NODES 6
#endif
#if GLOW_NODES == 8
#define GLOW_NODE GL8_NODE
#define GLOW_WEIGHT GL8_WEIGHT
#elif GLOW_NODES == 6
__constant float GLOW_NODE[3] = {0.23861919f, 0.66120939f, 0.93246951f};
__constant float GLOW_WEIGHT[3] = {0.46791393f, 0.36076157f, 0.17132449f};
#elif GLOW_NODES == 4
__constant float GLOW_NODE[2] = {0.33998104f, 0.86113631f};
__constant float GLOW_WEIGHT[2] = {0.65214515f, 0.34785485f};
#endif

// e^asinh(x) = x + sqrt(x^2 + 1), as 1 / (|x| + sqrt(x^2 + 1)) for x < 0 (no cancellation)
INLINE float8 segment_exp_asinh8(float8 x) {
    float8 ax = x < 0.0f ? -x : x, y = ax + sqrt8(ax * ax + 1.0f);
    return x < 0.0f ? 1.0f / y : y;
}

// A ray against record r's support, the ray taken from its point p nearest to r's midpoint
// (offset p from the midpoint; unit direction d; tau from p): rho^2(tau) = A tau^2 + 2 B tau
// + C and the place along the axis s(tau) = pe + de tau from the midpoint, in the cylinder
// of the support's radius rs reaching rs beyond both ends, and in front of the eye (tau >=
// tmin). Offsets from the midpoint, not the eye: rho^2 at the eye's distance would lose the
// support's width to float32 rounding. Returns the span (tau0, tau1), empty (tau0 >= tau1)
// where the ray misses it; and A, B, C. For 8 lanes (8 pixels).
INLINE void segment_span8(float16 r, float8 px, float8 py, float8 pz, float8 dx, float8 dy, float8 dz,
                          float8 tmin, float8 *tau0, float8 *tau1, float8 *A, float8 *B, float8 *C) {
    float rs = segment_support(r), ends = 0.5f * r.s3 + rs;
    float8 pe = px * r.s4 + py * r.s5 + pz * r.s6, de = dx * r.s4 + dy * r.s5 + dz * r.s6;
    float8 a = max8(1.0f - de * de, 0.0f);
    float8 b = px * dx + py * dy + pz * dz - pe * de;
    float8 c = px * px + py * py + pz * pz - pe * pe;
    float8 disc = b * b - a * (c - rs * rs), q = sqrt8(max8(disc, 0.0f)), inv_a = 1.0f / max8(a, 1e-12f);
    int8 oblique = a > 1e-9f;
    // along the axis (a ~ 0): inside the cylinder everywhere or nowhere
    float8 lo = oblique ? (-b - q) * inv_a : (float8)(-INFINITY);
    float8 hi = oblique ? (disc <= 0.0f ? (float8)(-INFINITY) : (-b + q) * inv_a)
                        : (c > rs * rs ? (float8)(-INFINITY) : (float8)(INFINITY));
    float8 inv = 1.0f / (de < 1e-30f && de > -1e-30f ? (float8)(1e-30f) : de);
    float8 u0 = (-ends - pe) * inv, u1 = (ends - pe) * inv;
    *tau0 = max8(max8(lo, min8(u0, u1)), tmin);
    *tau1 = min8(hi, max8(u0, u1));
    *A = a;
    *B = b;
    *C = c;
}

// What dims a bolt drawn into the image over a composited cloud (segments.cl,
// segments_image; render/segments.py, SegmentImage): the transmittance from the eye to a
// point at distance t along each of 8 eye rays. Each of `count` (<= EYE_ABSORBERS)
// absorbing volumes (absorbers[k] = (volume, float index of its grid in t_grids)) has a
// grid of its voxels' transmittance toward the eye through its own density (the point
// sweep with the eye as its light: render/sweep.py, eye_transmittance), read trilinearly
// where the ray is in its box, at the ray's exit beyond it, 1 before it; optical depths
// add, so the product over the volumes. Beyond `far` (the last box's exit along the ray) it
// is T_far, the composited cloud's 1 - alpha at the pixel: a bolt behind the cloud is
// dimmed by exactly the transmittance the cloud was drawn with. Per ray (eye_view8): each
// box's entry t0 and exit t1 (t0 >= t1: missed), the ray's direction in its index space
// (ix, iy, iz) and the eye there (o); `first`, the first entry.
#define EYE_ABSORBERS 4
typedef struct {
    __global const Volume *vols;
    __global const int2 *absorbers;
    __global const float *t_grids;
    int count;
    float8 far, first, T_far;
    float8 t0[EYE_ABSORBERS], t1[EYE_ABSORBERS], ix[EYE_ABSORBERS], iy[EYE_ABSORBERS], iz[EYE_ABSORBERS];
    vec3 o[EYE_ABSORBERS];
} EyeView;

// The view along 8 eye rays from `eye` (unit directions dx, dy, dz, world), T_far beyond the boxes.
INLINE void eye_view8(EyeView *e, __global const Volume *vols, __global const int2 *absorbers, int count,
                      __global const float *t_grids, float4 eye, float8 dx, float8 dy, float8 dz, float8 T_far) {
    e->vols = vols;
    e->absorbers = absorbers;
    e->t_grids = t_grids;
    e->count = min(count, EYE_ABSORBERS);
    e->T_far = T_far;
    e->far = -INFINITY;
    e->first = INFINITY;
    for (int k = 0; k < e->count; ++k) {
        __global const Volume *v = vols + absorbers[k].x;
        vec3 o = affine(v->w2i, vxyz(eye));
        float8 ix, iy, iz;
        lin8(v->w2i, dx, dy, dz, &ix, &iy, &iz);
        float8 ax = (-0.5f - o.x) / ix, bx = (v->dims[0] - 0.5f - o.x) / ix;
        float8 ay = (-0.5f - o.y) / iy, by = (v->dims[1] - 0.5f - o.y) / iy;
        float8 az = (-0.5f - o.z) / iz, bz = (v->dims[2] - 0.5f - o.z) / iz;
        // min and max by operators (PyPI's PoCL calls the builtins: common.h, tap8)
        float8 lx = ax < bx ? ax : bx, hx = ax < bx ? bx : ax, ly = ay < by ? ay : by, hy = ay < by ? by : ay;
        float8 lz = az < bz ? az : bz, hz = az < bz ? bz : az;
        float8 t0 = lx > ly ? lx : ly, t1 = hx < hy ? hx : hy;
        t0 = t0 > lz ? t0 : lz;
        t1 = t1 < hz ? t1 : hz;
        int8 hit = t0 < t1;
        e->far = hit && t1 > e->far ? t1 : e->far;
        e->first = hit && t0 < e->first ? t0 : e->first;
        e->t0[k] = t0;
        e->t1[k] = t1;
        e->ix[k] = ix;
        e->iy[k] = iy;
        e->iz[k] = iz;
        e->o[k] = o;
    }
}

// Whether the transmittance varies over the spans [lo, hi] (distances from the eye) of the
// view's rays: else *uniform is its value there, 1 before every box, T_far beyond the last
// (what eye_seen8 gives each node: node by node only where a span reaches into a box).
INLINE int eye_varies8(const EyeView *e, float8 lo, float8 hi, float8 *uniform) {
    int8 before = hi <= e->first, beyond = lo >= e->far;
    *uniform = select((float8)1.0f, e->T_far, beyond);
    return !all(before | beyond);
}

INLINE float8 eye_seen8(const EyeView *e, float8 t) {
    float8 T = 1.0f;
    for (int k = 0; k < e->count; ++k) {
        int8 in = t > e->t0[k] & e->t0[k] < e->t1[k];
        if (!any(in))
            continue;
        __global const Volume *v = e->vols + e->absorbers[k].x;
        float8 tt = t < e->t1[k] ? t : e->t1[k];
        vec3 o = e->o[k];
        Grid g = {v->dims[0], v->dims[1], v->dims[2], e->absorbers[k].y};
        T *= select((float8)1.0f, sample_grid8(e->t_grids, o.x + tt * e->ix[k], o.y + tt * e->iy[k],
                                               o.z + tt * e->iz[k], g), in);
    }
    return select(T, e->T_far, t >= e->far);
}

// The integral of record r's profile along that ray over its span (segment_span), by
// Gauss-Legendre: for a core in tau on 8 nodes, for a glow on GLOW_NODES in v, tau = tau_c +
// b sinh(v) about the point tau_c of the span nearest the axis, b = K / sqrt(A), K^2 the
// squared distance from the axis there (rho*^2 at the line's nearest point) plus the core's
// width w^2. Where the span holds the ray's nearest point, q^2 = rho^2 + w^2 = K^2 cosh^2(v)
// along it, so the glow's exp(-q / R) / q times dtau / dv = b cosh(v) is exp(-K cosh(v) / R)
// / sqrt(A): its 1 / q peak and square root leave the integrand (docs/lightning.md). Each
// node's tau is the place along the ray it samples.
// Over a cloud (`view`, not NULL; tm: tau's distance from the eye at 0), each node's
// emission times the eye's transmittance there (eye_seen8).
INLINE float8 segment_line_integral8(float16 r, float8 px, float8 py, float8 pz, float8 dx, float8 dy, float8 dz,
                                     float8 tau0, float8 tau1, float8 A, float8 B, float8 C, const EyeView *view,
                                     float8 tm) {
    int8 hit = tau0 < tau1;
    tau0 = hit ? tau0 : 0.0f;
    tau1 = hit ? tau1 : 0.0f;
    // the place along the axis from the start, s(tau) = s0 + de tau
    float8 de = dx * r.s4 + dy * r.s5 + dz * r.s6, s0 = px * r.s4 + py * r.s5 + pz * r.s6 + 0.5f * r.s3;
    float8 sum = 0.0f;
    if (r.s9 > 0.0f) {
        float inv = 1.0f / r.sc;
        float8 a = max8(A, 1e-12f), nearest = -B / a, k2 = max8(C + B * nearest, 0.0f) + r.sb;
        float8 mid = min8(max8(nearest, tau0), tau1), b = sqrt8(k2 / a), k = sqrt8(k2);
        // v0, v1 = asinh((tau - mid) / b) at the span's ends, as e^v0, e^v1: the nodes' e^v
        // are e^base e^(+-scale x_n), one exp and one division a pair of nodes
        float8 e0 = segment_exp_asinh8((tau0 - mid) / b), e1 = segment_exp_asinh8((tau1 - mid) / b);
        float8 scale = (0.5f / LOG2E) * log2_pos8(e1 / e0), e = 0.5f * sqrt8(e0 * e1), ei = 0.25f / e;
        // clamped (the span ends before the nearest point): q from rho^2 at tau itself (not
        // from K and the offset to the nearest point: far off for a ray along the axis)
        int exact = !any8((mid != nearest) & hit);
        float8 flat = r.s9 / sqrt8(a);
        for (int n = 0; n < GLOW_NODES / 2; ++n) {
            float8 up = exp2_fast8(scale * (GLOW_NODE[n] * LOG2E)), down = 1.0f / up;
            for (int side = 0; side < 2; ++side) {
                float8 ev = e * (side ? up : down), iv = ei * (side ? down : up);  // e^v / 2, e^-v / 2
                float8 sh = ev - iv, ch = ev + iv, tau = mid + b * sh, g;
                if (exact) {
                    g = flat * segment_glow8(r, k * ch, k2 * ch * ch);
                } else {
                    float8 q2 = max8((A * tau + 2.0f * B) * tau + C, 0.0f) + r.sb, q = sqrt8(q2);
                    g = r.s9 * b * ch / q * segment_glow8(r, q, q2);
                }
                float8 f = g * segment_along8(s0 + de * tau, r.s3, inv);
                if (view)
                    f *= eye_seen8(view, tm + tau);
                sum += GLOW_WEIGHT[n] * f;
            }
        }
        sum *= scale;
    } else {
        float inv = 1.0f / r.s7;
        float8 base = 0.5f * (tau0 + tau1), scale = 0.5f * (tau1 - tau0);
        for (int n = 0; n < 8; ++n) {
            float8 tau = base + scale * (n & 1 ? GL8_NODE[n >> 1] : -GL8_NODE[n >> 1]);
            float8 t = max8(1.0f - ((A * tau + 2.0f * B) * tau + C) * (inv * inv), 0.0f);
            float8 f = t * t * t * segment_along8(s0 + de * tau, r.s3, inv);
            if (view)
                f *= eye_seen8(view, tm + tau);
            sum += GL8_WEIGHT[n >> 1] * f;
        }
        sum *= r.s8 * scale;
    }
    return hit ? sum : 0.0f;
}
