#pragma once
// A segment's emission profile (render/segments.py's module doc, its twin `profile`), for
// the segment splat (segments.cl) and the raytrace reference (raytrace.cl). A record
// (SegmentSplat.records), float16: s0-s2 the start a, s3 the length L, s4-s6 the unit
// axis e; a segment's core: s7 its support W, s8 its norm 4 / (pi W^2); or a chord's glow:
// s9 its norm g c (> 0), sa 1 / R, sb the core's width squared w^2, sc its reach R_g;
// sd-sf the RGB intensity per length. Positions in grid-aligned world coordinates
// (continuous voxel index times the voxel's sides).
#include "common.h"

// G(u), the cumulative of the bump 35/32 (1 - u^2)^3 on [-1, 1], clamped: 0 below, 1 above
INLINE float8 segment_ramp8(float8 u) {
    u = clamp(u, -1.0f, 1.0f);
    float8 u2 = u * u;
    return 0.5f + (35.0f / 32.0f) * u * (1.0f + u2 * (-1.0f + u2 * (0.6f - u2 * (1.0f / 7.0f))));
}

// The profile (emission over the intensity per length) of record r, a core or (r.s9 > 0)
// a glow, at 8 lanes' offsets (dx, dy, dz) from its start; exactly 0 outside its support.
INLINE float8 segment_profile8(float16 r, float8 dx, float8 dy, float8 dz) {
    float8 s = dx * r.s4 + dy * r.s5 + dz * r.s6;
    float8 rho2 = fmax(dx * dx + dy * dy + dz * dz - s * s, 0.0f);
    int glow = r.s9 > 0.0f;
    float inv = 1.0f / (glow ? r.sc : r.s7);
    float8 t = fmax(1.0f - rho2 * (inv * inv), 0.0f), w;
    if (glow)
        w = r.s9 * exp_neg8(sqrt(rho2) * r.sa) * rsqrt(rho2 + r.sb) * t * t;
    else
        w = r.s8 * t * t * t;
    return w * (segment_ramp8(s * inv) - segment_ramp8((s - r.s3) * inv));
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

// Gauss-Legendre's 8 nodes and weights on [-1, 1]: exact for polynomials of degree 15, so
// for a core's line integral (its profile is of degree 6 along a ray, its ramp of degree
// 7 between the points where it clamps, and C3 there)
__constant float GL8_NODE[8] = {-0.96028986f, -0.79666648f, -0.52553241f, -0.18343464f,
                                0.18343464f,  0.52553241f,  0.79666648f,  0.96028986f};
__constant float GL8_WEIGHT[8] = {0.10122854f, 0.22238103f, 0.31370665f, 0.36268378f,
                                  0.36268378f, 0.31370665f, 0.22238103f, 0.10122854f};

// asinh(x) = sign(x) log(|x| + sqrt(x^2 + 1)), by log2_pos (the builtin is a call)
INLINE float8 segment_asinh8(float8 x) {
    float8 ax = fabs(x);
    return copysign(log2_pos8(ax + sqrt(ax * ax + 1.0f)) * (1.0f / LOG2E), x);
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
    float8 a = fmax(1.0f - de * de, 0.0f);
    float8 b = px * dx + py * dy + pz * dz - pe * de;
    float8 c = px * px + py * py + pz * pz - pe * pe;
    float8 disc = b * b - a * (c - rs * rs), q = sqrt(fmax(disc, 0.0f)), inv_a = 1.0f / fmax(a, 1e-12f);
    int8 oblique = a > 1e-9f;
    // along the axis (a ~ 0): inside the cylinder everywhere or nowhere
    float8 lo = select((float8)(-INFINITY), (-b - q) * inv_a, oblique);
    float8 hi = select(select((float8)(INFINITY), (float8)(-INFINITY), c > rs * rs), (-b + q) * inv_a, oblique);
    hi = select(hi, (float8)(-INFINITY), oblique & (disc <= 0.0f));
    float8 inv = 1.0f / select(de, (float8)(1e-30f), fabs(de) < 1e-30f);
    float8 u0 = (-ends - pe) * inv, u1 = (ends - pe) * inv;
    *tau0 = fmax(fmax(lo, fmin(u0, u1)), tmin);
    *tau1 = fmin(hi, fmax(u0, u1));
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
// Gauss-Legendre on 8 nodes: for a core in tau, for a glow in v, tau = tau* + b sinh(v)
// about the point tau* nearest the axis, b the distance from the axis there (softened by
// the core's width w) over sin of the ray's angle to the axis: that takes the glow's
// 1 / sqrt(rho^2 + w^2) peak out of the integrand (docs/lightning.md: 6e-4 of a fine rule,
// where the plain rule in tau was 9.5 % off). Over a cloud (`view`, not NULL; tm: tau's
// distance from the eye at 0), each node's emission times the eye's transmittance there
// (eye_seen8).
INLINE float8 segment_line_integral8(float16 r, float8 px, float8 py, float8 pz, float8 dx, float8 dy, float8 dz,
                                     float8 tau0, float8 tau1, float8 A, float8 B, float8 C, const EyeView *view,
                                     float8 tm) {
    int8 hit = tau0 < tau1;
    tau0 = select(0.0f, tau0, hit);
    tau1 = select(0.0f, tau1, hit);
    float8 base, scale, mid = 0.0f, b = 0.0f;
    int glow = r.s9 > 0.0f;
    if (glow) {
        float8 a = fmax(A, 1e-12f);
        mid = clamp(-B / a, tau0, tau1);
        b = sqrt((fmax(C - B * B / a, 0.0f) + r.sb) / a);
        float8 v0 = segment_asinh8((tau0 - mid) / b), v1 = segment_asinh8((tau1 - mid) / b);
        base = 0.5f * (v0 + v1);
        scale = 0.5f * (v1 - v0);
    } else {
        base = 0.5f * (tau0 + tau1);
        scale = 0.5f * (tau1 - tau0);
    }
    // offsets from the start, the profile's origin
    float h = 0.5f * r.s3;
    px += h * r.s4;
    py += h * r.s5;
    pz += h * r.s6;
    float8 sum = 0.0f;
    for (int k = 0; k < 8; ++k) {
        float8 x = base + scale * GL8_NODE[k], tau = x, jac = GL8_WEIGHT[k];
        if (glow) {
            float8 ev = exp2_fast8(x * LOG2E), iv = 1.0f / ev;
            tau = mid + 0.5f * b * (ev - iv);
            jac *= 0.5f * b * (ev + iv);
        }
        float8 f = segment_profile8(r, px + tau * dx, py + tau * dy, pz + tau * dz);
        if (view)
            f *= eye_seen8(view, tm + tau);
        sum += jac * f;
    }
    return select(0.0f, scale * sum, hit);
}
