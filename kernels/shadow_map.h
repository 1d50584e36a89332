#pragma once
// The global shadow buffer's lookups and the optical depth planes hold, shared by the
// light sweeps (sweep.cl: directional lights; point_sweep.cl: point lights).
#include "common.h"

INLINE float in_u(int a, vec3 p) { return a == 0 ? p.y : p.x; }
INLINE float in_v(int a, vec3 p) { return a == 2 ? p.y : p.z; }

// Bilinear lookup in an (h, w) map clamped to its outermost texel centres.
INLINE float bilinear(__global const float *m, int w, int h, float u, float v) {
    float fu, fv;
    int iu = tap(u, w, &fu), iv = tap(v, h, &fv);
    int i = iv * w + iu;
    int sx = w > 1 ? 1 : 0, sy = h > 1 ? w : 0;
    return mix(mix(m[i], m[i + sx], fu), mix(m[i + sy], m[i + sy + sx], fu), fv);
}

// Global shadow buffer of one light (section 2.3): transmittance of everything swept so
// far. Directional: one map in the plane perpendicular to the light, texel (i, j) centred
// at origin + (i + 0.5) eu / |eu|^2 + (j + 0.5) ev / |ev|^2 (eu, ev: axes / texel size);
// outside it, 1. Point: six cube faces around the light, gres.x texels square, face
// 2 * axis + (w < 0). gres.w = 0: no buffer (transmittance 1).
INLINE float gmap_read(__global const float *gmap, float4 lpos, float4 gorigin, float4 geu,
                       float4 gev, int4 gres, vec3 q) {
    if (gres.w == 0) return 1.0f;
    if (lpos.w == 0.0f) {
        vec3 r = vsub(q, vxyz(gorigin));
        float u = vdot(r, vxyz(geu)) - 0.5f, v = vdot(r, vxyz(gev)) - 0.5f;
        if (u < -0.5f || v < -0.5f || u > gres.x - 0.5f || v > gres.y - 0.5f) return 1.0f;
        return bilinear(gmap, gres.x, gres.y, u, v);
    }
    vec3 w = vsub(q, vxyz(lpos));
    float ax = fabs(w.x), ay = fabs(w.y), az = fabs(w.z);
    int a = (ax >= ay && ax >= az) ? 0 : (ay >= az ? 1 : 2);
    float wa = vget(w, a);
    int face = 2 * a + (wa < 0.0f ? 1 : 0);
    float s = 0.5f * gres.x / fabs(wa);
    return bilinear(gmap + face * gres.x * gres.x, gres.x, gres.x,
                    (in_u(a, w) * s + 0.5f * gres.x) - 0.5f, (in_v(a, w) * s + 0.5f * gres.x) - 0.5f);
}

// Fill the border of a shadow-buffer plane (all of it when `full`) lying at coordinate
// `k` along axis a with the optical depth the global buffer's transmittance means there.
// Planes hold optical depth, not transmittance: interpolating the convex exp(-depth)
// between texels brightens every slice a little, a bias that grows with depth. Planes are
// (nu + 2) x (nv + 2) floats, texel (u, v) at [(v + 1) * (nu + 2) + u + 1], u, v from -1.
// Optical depth of transmittance T, capped where exp(-depth) is 0 in float anyway (an
// infinite depth would make NaN of the bilinear weights).
INLINE float depth_of(float T) { return fmin(-log2_pos(fmax(T, 1e-37f)) / LOG2E, 88.0f); }


// Bicubic (Catmull-Rom) lookups in an (h, w) map (rows `stride` floats apart) at 8 points
// of one row of texels: between texels (iu, iv) and (iu + 1, iv + 1) at fractions (fu, fv)
// (as tap8 and tap give them), taps past the edges clamped to it, each result clamped to
// its four nearest texels' range (no overshoot where the map jumps).
INLINE float8 bicubic8(__global const float *m, int stride, int w, int h, int8 iu, int iv, float8 fu, float fv) {
    float8 a0, a1, a2, a3, b0, b1, b2, b3;
    cubic_weights8(fu, &a0, &a1, &a2, &a3);
    cubic_weights8((float8)fv, &b0, &b1, &b2, &b3);
    // vector bounds, not scalar ones: Oclgrind (21.10) gets integer min/max of a vector and
    // a scalar wrong in lanes 1-7
    int8 c0 = max(iu - 1, (int8)(0)), c1 = iu, c2 = min(iu + 1, (int8)(w - 1)), c3 = min(iu + 2, (int8)(w - 1));
    int r0 = max(iv - 1, 0) * stride, r1 = iv * stride, r2 = min(iv + 1, h - 1) * stride,
        r3 = min(iv + 2, h - 1) * stride;
#define CUBIC_ROW(r) (a0 * GATHER8(m, c0, r) + a1 * GATHER8(m, c1, r) + a2 * GATHER8(m, c2, r) + a3 * GATHER8(m, c3, r))
    float8 c = b0 * CUBIC_ROW(r0) + b1 * CUBIC_ROW(r1) + b2 * CUBIC_ROW(r2) + b3 * CUBIC_ROW(r3);
#undef CUBIC_ROW
    float8 p = GATHER8(m, c1, r1), q = GATHER8(m, c2, r1), s = GATHER8(m, c1, r2), t = GATHER8(m, c2, r2);
    return clamp(c, fmin(fmin(p, q), fmin(s, t)), fmax(fmax(p, q), fmax(s, t)));
}
