// The light sweep of point lights (section 2.1-2.3 for a light among the voxels): around
// the light the volume is cut into six pyramids (+-x, +-y, +-z: a voxel belongs to the
// pyramid of its dominant axis from the light), each swept slice by slice from the light
// outward. On each slice every texel of a bordered plane of (optical depth toward the
// light, shadow extinction) reads the previous slice's plane where its ray toward the
// light crosses it (the depth bicubic, the extinction bilinear: shadow_map.h, bicubic8),
// adds the segment between (trapezoid), and the voxels the pyramid owns keep exp(-depth)
// in a transmittance grid. The NumPy twin is render/reference.py, _point_pass.
//
// One work-item sweeps one pyramid whole, slice after slice (the planes are its own), so
// a light's sweep is one launch, not one per slice, and the lights of a volume sweep side
// by side. It computes on each slice only a window: the pyramid's footprint and
// POINT_MARGIN texels around it, its lookups' taps clamped to the previous slice's window
// (the contraction toward the light moves a texel at the footprint's edge inward by about
// one texel, and the bicubic taps reach two past it: the footprint's own texels read only
// texels of the window, the margin's outermost clamp; the windows chained exactly would
// widen toward the light to about the whole plane, three times the work), 8 texels of a
// row at once (explicit float8: PoCL runs a loop in a work-item scalar), and only the
// slices from the first whose plane holds an occupied brick to the last whose footprint
// (the pyramid's texels and one around them) does (render/sweep.py, point_slices): before
// the first the depth is 0 everywhere (nothing absorbs), after the last none of the
// pyramid's voxels is read.
//
// Planes are (nu + 2) x (nv + 2) floats, texel (u, v) at [(v + 1) * (nu + 2) + u + 1], u, v
// from -1: the border texels outside the box hold the depth the global shadow buffer says
// there (0 without one). The pyramids along x read the density's copy with y fastest and
// write their transmittance so (index (z * nx + x) * ny + y: sweep.cl, sweep_transpose),
// merged into the grid afterwards (sweep_point_merge): in the grid itself a slice across
// x is a plane of voxels each in its own cache line (2.5 times slower in all).
#include "common.h"
#include "records.h"
#include "shade.h"
#include "shadow_map.h"

#define LANES8 ((float8)(0.0f, 1.0f, 2.0f, 3.0f, 4.0f, 5.0f, 6.0f, 7.0f))
#ifndef POINT_MARGIN
#error "POINT_MARGIN: -D from render/sweep.py"
#endif

INLINE int other_axis(int a, int first) { return first ? (a == 0 ? 1 : 0) : (a == 2 ? 1 : 2); }
INLINE float axis_of(float4 p, int a) { return a == 0 ? p.x : (a == 1 ? p.y : p.z); }

// The depth a bordered plane's texel (u, v) at coordinate k along axis a starts with: the
// global buffer's (gres.w = 0: none, depth 0) at its world point.
INLINE float border_depth(__global const Volume *v, int a, float k, int u, int w, float4 lpos,
                          __global const float *gmap, float4 gorigin, float4 geu, float4 gev, int4 gres) {
    if (gres.w == 0) return 0.0f;
    return depth_of(gmap_read(gmap, lpos, gorigin, geu, gev, gres, affine(v->i2w, compose(a, k, (float)u, (float)w))));
}

// pyramids[p] = (axis, sign, first slice k0, slices n, whether k0 is the sweep's first
// slice (0 / 1), light l, float offset of the pyramid's 4 planes in `planes`, float offset
// of its transmittance grid in `tgrids`, light l's, or along x its copy with y fastest):
// slices k0, k0 + sign, ... of volume vi. rho_yx: volume vi's density with y fastest.
// lights[l]: the light in the volume's index space (w = 1). curve: the attenuation's
// exponent is not 1. toward_eye: the light is the eye, whose rays see the eye extinction
// (medium.h), not the shadow's curve (curve 0 then). gmap .. gres: the global buffer of lpos (a launch with one light), or
// gres.w = 0.
__kernel void sweep_point_pyramids(__global const Volume *restrict vols, int vi, __global const float *restrict rho,
                                   __global const float *restrict rho_yx, __global float *restrict tgrids,
                                   __global float *restrict planes,
                                   __global const int8 *restrict pyramids, __global const float4 *restrict lights,
                                   int curve, int toward_eye, float4 lpos, __global const float *gmap, float4 gorigin, float4 geu,
                                   float4 gev, int4 gres) {
    __global const Volume *v = vols + vi;
    int8 P = pyramids[get_global_id(0)];
    int a = P.s0, sgn = P.s1, k0 = P.s2, n = P.s3, first0 = P.s4;
    float4 L = lights[P.s5];
    int ub = other_axis(a, 1), vb = other_axis(a, 0);
    int dims[3] = {v->dims[0], v->dims[1], v->dims[2]};
    int yx = a == 0;  // the copies with y fastest
    int stride[3] = {yx ? dims[1] : 1, yx ? 1 : dims[0], dims[0] * dims[1]};
    int nu = dims[ub], nv = dims[vb], pw = nu + 2, ph = nv + 2, su = stride[ub], sv = stride[vb], sa = stride[a];
    float Lu = axis_of(L, ub), Lv = axis_of(L, vb), La = axis_of(L, a);
    // world length of an index step along a, u and v: the columns of i2w's linear part
    __global const float *m = v->i2w;
    float ma[3] = {m[a], m[4 + a], m[8 + a]}, mu[3] = {m[ub], m[4 + ub], m[8 + ub]}, mv[3] = {m[vb], m[4 + vb], m[8 + vb]};
    // ties to the lower axis: a voxel at equal distance along u (v) and a belongs to the
    // pyramid of the lower of the two axes
    int tie_u = ub < a, tie_v = vb < a;
    float ks = toward_eye ? eye_extinction(v, 1.0f) : shadow_scale(v), ke = v->atten_exponent;
    __global float *prevT = planes + P.s6, *prevE = prevT + pw * ph, *curT = prevE + pw * ph, *curE = curT + pw * ph;
    __global float *tg = tgrids + P.s7;
    __global const float *r0 = yx ? rho_yx : rho + v->offset;
    // the previous plane of the first slice, all of it (its window): the box face before the
    // sweep's first slice from the global buffer, else (slices skipped, depth 0 up to there)
    // zeros
    float kb = (float)k0 - 0.5f * sgn;
    int pu0 = -1, pu1 = nu, pw0 = -1, pw1 = nv;  // the previous plane's window
    for (int w = -1; w <= nv; ++w)
        for (int u = -1; u <= nu; ++u) {
            int i = (w + 1) * pw + u + 1;
            prevT[i] = first0 ? border_depth(v, a, kb, u, w, lpos, gmap, gorigin, geu, gev, gres) : 0.0f;
            prevE[i] = 0.0f;
        }
    // a pyramid that starts inside the box starts at the light: its first slice's rays reach
    // it (the plane before would lie inside the box, and nothing was swept there)
    int light_inside = La >= -0.5f && La <= dims[a] - 0.5f;
    for (int j = 0; j < n; ++j) {
        int k = k0 + sgn * j, first = first0 && j == 0;
        float dk = (float)k - La, da = fabs(dk), back = first ? 0.5f : 1.0f;
        int at_light = da <= back || (first && light_inside);
        // the ray of a texel at offset d from the light crosses the previous plane at L + f d
        float f = at_light ? 0.0f : (da - back) / da, seg_scale = at_light ? 1.0f : back / da;
        // this slice's window (u0 .. u1, w0 .. w1, border texels -1 and n included), and the
        // previous one's at (bordered) texel (pu0 + 1, pw0 + 1), tw x th texels; never empty:
        // a footprint beside the box keeps the border texel nearest it (the depth outside)
        float reach = da + POINT_MARGIN;
        int u0 = clamp((int)ceil(Lu - reach), -1, nu), u1 = clamp((int)floor(Lu + reach), -1, nu);
        int w0 = clamp((int)ceil(Lv - reach), -1, nv), w1 = clamp((int)floor(Lv + reach), -1, nv);
        int tw = pu1 - pu0 + 1, th = pw1 - pw0 + 1, origin = (pw0 + 1) * pw + pu0 + 1;
        __global const float *winT = prevT + origin, *winE = prevE + origin;
        int ua = max(u0, 0), uz = min(u1, nu - 1);
        for (int w = max(w0, 0); w <= min(w1, nv - 1); ++w) {
            float dv = (float)w - Lv, fv;
            int iv = tap(Lv + dv * f - (float)pw0, th, &fv);
            __global const float *e0 = winE + iv * pw, *e1 = e0 + (th > 1 ? pw : 0);
            int base = k * sa + w * sv;
            float wx = ma[0] * dk + mv[0] * dv, wy = ma[1] * dk + mv[1] * dv, wz = ma[2] * dk + mv[2] * dv;
            int owned_v = tie_v ? da > fabs(dv) : da >= fabs(dv);
            for (int u = ua; u <= uz; u += 8) {
                float8 uu = (float)u + LANES8, du = uu - Lu, fu;
                int8 live = uu <= (float)uz;
                int8 iu = tap8(Lu + du * f - (float)pu0, tw, &fu);
                // depth bicubic: resampled on every slice, bilinear blurs the shadow (a
                // diffusion of about f (1 - f) texels^2 a slice), first order in the voxel size;
                // the extinction, not carried from slice to slice, bilinear
                float8 dprev = bicubic8(winT, pw, tw, th, iu, iv, fu, fv);
                int8 iu1 = min(iu + 1, (int8)(tw - 1));  // vector bounds: Oclgrind (21.10), as bicubic8's
                float8 eprev = mix(mix(GATHER8(e0, iu, 0), GATHER8(e0, iu1, 0), fu),
                                   mix(GATHER8(e1, iu, 0), GATHER8(e1, iu1, 0), fu), fv);
                int8 at = base + convert_int8(min(uu, (float)uz)) * su;
                int whole = u + 7 <= uz;  // all 8 texels in the row: vector loads and stores
                float8 ext = shadow_extinction8_of(whole && su == 1 ? vload8(0, r0 + base + u) : GATHER8(r0, at, 0), ks, ke,
                                                   curve);
                if (first || at_light)
                    eprev = ext;
                if (at_light)
                    dprev = 0.0f;
                float8 px = wx + mu[0] * du, py = wy + mu[1] * du, pz = wz + mu[2] * du;
                float8 seg = sqrt(px * px + py * py + pz * pz) * seg_scale;
                float8 depth = dprev + seg * 0.5f * (eprev + ext);
                float8 T = exp_neg8(depth);
                float8 adu = fabs(du);
                // the v test as a scalar branch: Oclgrind (21.10) makes 1, not -1, of a vector && with a splat
                int8 owned = owned_v ? live && (tie_u ? da > adu : da >= adu) : (int8)(0);
                int c = (w + 1) * pw + u + 1;
                if (whole) {
                    vstore8(depth, 0, curT + c);
                    vstore8(ext, 0, curE + c);
                }
                if (whole && su == 1 && all(owned)) {
                    vstore8(T, 0, tg + base + u);
                } else {
                    float dd[8], ee[8], tt[8];
                    int ow[8], ai[8];
                    vstore8(depth, 0, dd);
                    vstore8(ext, 0, ee);
                    vstore8(T, 0, tt);
                    vstore8(owned, 0, ow);
                    vstore8(at, 0, ai);
                    for (int l = 0; l < 8 && u + l <= uz; ++l) {
                        if (!whole) {
                            curT[c + l] = dd[l];
                            curE[c + l] = ee[l];
                        }
                        if (ow[l]) tg[ai[l]] = tt[l];
                    }
                }
            }
        }
        // the border texels of the window: what the global buffer says at this slice
        for (int w = w0; w <= w1; ++w)
            for (int u = u0; u <= u1; ++u) {
                if (u >= 0 && u < nu && w >= 0 && w < nv) {
                    u = nu - 1;  // the interior is done: on to the row's last texel
                    continue;
                }
                int i = (w + 1) * pw + u + 1;
                curT[i] = border_depth(v, a, (float)k, u, w, lpos, gmap, gorigin, geu, gev, gres);
                curE[i] = 0.0f;
            }
        pu0 = u0;
        pu1 = u1;
        pw0 = w0;
        pw1 = w1;
        __global float *t = prevT, *e = prevE;
        prevT = curT;
        prevE = curE;
        curT = t;
        curE = e;
    }
}

// Light l's transmittance of the voxels the pyramids along x own (their dominant axis from
// the light lidx is x, ties to the lower axis: y and z never win a tie with x) from the
// copy with y fastest into the grid, over the listed bricks (records.h, brick_voxel: the
// bricks a sample can read, the occupied ones); elsewhere the grid keeps a value in
// [0, 1] from before.
__kernel void sweep_point_merge(__global const Volume *restrict vols, int vi, __global const float *restrict t_yx,
                                __global float *restrict tgrid, __global const int *restrict bricks, float4 lidx) {
    __global const Volume *v = vols + vi;
    vec3 p;
    int store, i = brick_voxel(v, bricks, &p, &store);
    float dx = fabs(p.x - lidx.x), dy = fabs(p.y - lidx.y), dz = fabs(p.z - lidx.z);
    if (store >= 0 && dx >= dy && dx >= dz)
        tgrid[i] = t_yx[((int)p.z * v->dims[0] + (int)p.x) * v->dims[1] + (int)p.y];
}

// POINT_LIGHTS point lights' light scattered by every voxel of the listed bricks (as
// brick_voxel's; a volume's occupied ones, its other records cleared by the sweep) added
// to its record (section 2.2, eq. 8's third term), all in one pass: light l at lights[2 l]
// (position, w = 1) with lights[2 l + 1] (intensity, w = radius squared), its
// transmittance grid at float tbase + l * tstride of tgrids (eye-weighted with THICK:
// RenderSettings.thick_voxels, shade.h). LOBES, SURFACE, OCTAVES, THICK (-D,
// render/sweep.py): the phase's lobes, whether the material has surface terms and the
// multiple-scattering octaves of ms, constants as the sweep's shading kernels' (sweep.cl,
// shade_grid), with every volume's table of the octaves' sum (shade.h, SUM_TABLE floats each).
#ifdef POINT_LIGHTS
#ifndef THICK
#error "THICK: -D from render/sweep.py (RenderSettings.thick_voxels)"
#endif
__kernel void sweep_shade_points(__global const Volume *restrict vols, int vi, __global const float *restrict rho,
                                 __global const float *restrict tgrids, int tbase, int tstride,
                                 __global float *restrict shaded,
                                 __global const int *restrict bricks, __global const float4 *restrict lights,
                                 float4 eye, float8 ms, __global const float *restrict sums) {
    __global const Volume *v = vols + vi;
    vec3 p;
    int g, i = brick_voxel(v, bricks, &p, &g);
    vec3 x = affine(v->i2w, p), to_eye = vnorm(vsub(vxyz(eye), x));
    vec3 grad = v3(0.0f, 0.0f, 0.0f);
    if (SURFACE) grad = voxel_gradient(v, rho, i, p);
    vec3 s = v3(0.0f, 0.0f, 0.0f);
#pragma unroll
    for (int l = 0; l < POINT_LIGHTS; ++l)
        s = vadd(s, shade_light_n(v, 1.0f, x, to_eye, lights[2 * l], lights[2 * l + 1],
                                  THICK ? eye_weighted_transmittance(v, tgrids + tbase + l * tstride, rho, i, p, to_eye)
                                        : tgrids[tbase + l * tstride + i], grad,
                                  LOBES, SURFACE, ms, sums + vi * SUM_TABLE, OCTAVES, v->sigma_t * rho[v->offset + i]));
    if (g >= 0) add_record(shaded, g, s);
}
#endif
