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
