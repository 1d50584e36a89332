// The paper's light sweep (sections 2.1-2.3): a 2D shadow buffer, here one slice of the
// volume across the sweep axis, is carried through the voxels in light order. Each launch
// advances it by one slice: read the transmittance the light had on the previous slice
// (bilinear, at the point where the ray toward the light crosses it), attenuate over the
// segment between the slices, shade the voxel with it, and store it for the next slice.
// The buffer has a one-texel border outside the box holding what the global shadow buffer
// says there, so rays entering through a side or the first face read it without a branch.
// The NumPy twin of every kernel here is render/reference.py.
#include "common.h"
#include "shade.h"

// Continuous index point from (slice k along axis a, in-plane u, v along the other two
// axes in x, y, z order: work-item dimension 0 then walks the smallest stride in memory).
inline vec3 compose(int a, float k, float u, float v) {
    return a == 0 ? v3(k, u, v) : (a == 1 ? v3(u, k, v) : v3(u, v, k));
}

inline float in_u(int a, vec3 p) { return a == 0 ? p.y : p.x; }
inline float in_v(int a, vec3 p) { return a == 2 ? p.y : p.z; }

// Bilinear lookup in an (h, w) map clamped to its outermost texel centres.
inline float bilinear(__global const float *m, int w, int h, float u, float v) {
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
inline float gmap_read(__global const float *gmap, float4 lpos, float4 gorigin, float4 geu,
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

// Start of a frame: every voxel gets emission plus ambient scattering (eq. 8's first two
// terms) and its eye-ray extinction.
__kernel void sweep_init(__global const Volume *vols, int vi, __global const float *rho,
                         __global float *shaded, float4 ambient) {
    __global const Volume *v = vols + vi;
    int n = v->dims.x * v->dims.y * v->dims.z;
    int i = get_global_id(0);
    if (i >= n) return;
    int g = v->dims.w + i;
    float r = rho[g];
    vec3 c = shade_base(v, r, ambient);
    shaded[4 * g] = c.x;
    shaded[4 * g + 1] = c.y;
    shaded[4 * g + 2] = c.z;
    shaded[4 * g + 3] = eye_extinction(v, r);
}

// Fill the border of a shadow-buffer plane (all of it when `full`) lying at coordinate
// `k` along axis a with the global buffer's transmittance there. Planes are
// (nu + 2) x (nv + 2) floats, texel (u, v) at [(v + 1) * (nu + 2) + u + 1], u, v from -1.
__kernel void sweep_border(__global const Volume *vols, int vi, __global float *planeT,
                           __global float *planeE, int a, float k, int full, float4 lpos,
                           __global const float *gmap, float4 gorigin, float4 geu, float4 gev,
                           int4 gres) {
    __global const Volume *v = vols + vi;
    int nu = a == 0 ? v->dims.y : v->dims.x;
    int nv = a == 2 ? v->dims.y : v->dims.z;
    int i = get_global_id(0), pu, pv;
    if (full) {
        if (i >= (nu + 2) * (nv + 2)) return;
        pu = i % (nu + 2) - 1;
        pv = i / (nu + 2) - 1;
    } else {
        if (i >= 2 * (nu + 2) + 2 * nv) return;
        if (i < 2 * (nu + 2)) { pu = i % (nu + 2) - 1; pv = i < nu + 2 ? -1 : nv; }
        else { int j = i - 2 * (nu + 2); pu = (j & 1) ? nu : -1; pv = j / 2; }
    }
    vec3 q = affine(v->i2w, compose(a, k, (float)pu, (float)pv));
    int pi = (pv + 1) * (nu + 2) + pu + 1;
    planeT[pi] = gmap_read(gmap, lpos, gorigin, geu, gev, gres, q);
    planeE[pi] = 0.0f;
}

// One slice of the sweep for one light. Work-item (u, v) owns in-plane voxel (u, v) of
// slice k along axis a; `sgn` is the direction of the sweep along a (away from the light).
// prev/cur: bordered planes of (transmittance, shadow extinction) of the previous slice
// (on the first slice: the box face, border and all from the global buffer) and this one.
// lidx: the light in index space (directional: direction of travel, unnormalised; point:
// position). owned_only: a point light sweeps one of six pyramids and shades only the
// voxels in it (those for which a is the dominant axis of voxel - light).
__kernel void sweep_slice(__global const Volume *vols, int vi, __global const float *rho,
                          __global float *shaded, __global float *tgrid, int write_t,
                          __global const float *prevT, __global const float *prevE,
                          __global float *curT, __global float *curE,
                          int a, int k, int sgn, int first, int owned_only,
                          float4 lpos, float4 lpow, float4 lidx, float4 eye) {
    __global const Volume *v = vols + vi;
    int nu = a == 0 ? v->dims.y : v->dims.x;
    int nv = a == 2 ? v->dims.y : v->dims.z;
    int u = get_global_id(0), w = get_global_id(1);
    if (u >= nu || w >= nv) return;

    vec3 p = compose(a, (float)k, (float)u, (float)w);
    int vox = ((int)p.z * v->dims.y + (int)p.y) * v->dims.x + (int)p.x;
    float r = rho[v->dims.w + vox];
    float ext = shadow_extinction(v, r);

    // q: where the ray toward the light crosses the previous plane (half a step back on
    // the first slice: the box face)
    float back = first ? 0.5f : 1.0f;
    vec3 L = vxyz(lidx);
    vec3 d = vsub(p, L);
    float da = fabs(vget(d, a));
    int at_light = lidx.w != 0.0f && da <= back;
    vec3 q = lidx.w == 0.0f ? vmad(p, L, -back / fabs(vget(L, a)))
                            : (at_light ? L : vmad(L, d, (da - back) / da));
    float seg = vlen(lin3(v->i2w, vsub(p, q)));

    int pw = nu + 2;
    float fu, fv;
    int iu = tap(in_u(a, q) + 1.0f, nu + 2, &fu), iv = tap(in_v(a, q) + 1.0f, nv + 2, &fv);
    int i = iv * pw + iu;
    float tprev = mix(mix(prevT[i], prevT[i + 1], fu), mix(prevT[i + pw], prevT[i + pw + 1], fu), fv);
    float eprev = mix(mix(prevE[i], prevE[i + 1], fu), mix(prevE[i + pw], prevE[i + pw + 1], fu), fv);
    // the first half step runs through the face voxel's (clamped) density
    eprev = first ? ext : eprev;
    tprev = at_light ? 1.0f : tprev;
    eprev = at_light ? ext : eprev;
    float T = tprev * exp_neg(seg * 0.5f * (eprev + ext));
    int pi = (w + 1) * pw + u + 1;
    curT[pi] = T;
    curE[pi] = ext;

    if (owned_only) {
        float ax = fabs(d.x), ay = fabs(d.y), az = fabs(d.z);
        int dom = (ax >= ay && ax >= az) ? 0 : (ay >= az ? 1 : 2);
        if (dom != a) return;
    }
    if (write_t) tgrid[vox] = T;
    vec3 x = affine(v->i2w, p);
    vec3 grad = v3(0.0f, 0.0f, 0.0f);
    if (has_surface_terms(v)) grad = density_gradient(v, rho, p);
    vec3 s = shade_light(v, v->albedo.w * r, x, vnorm(vsub(vxyz(eye), x)), lpos, lpow, T, grad);
    int g = 4 * (v->dims.w + vox);
    shaded[g] += s.x;
    shaded[g + 1] += s.y;
    shaded[g + 2] += s.z;
}

// After a box's sweep (section 2.3, step 1-3): every global-buffer texel whose ray crosses
// the box takes the transmittance where the ray leaves it (tgrid sampled at the exit).
__kernel void sweep_writeback(__global const Volume *vols, int vi, __global const float *tgrid,
                              __global float *gmap, float4 lpos, float4 gorigin, float4 geu,
                              float4 gev, int4 gres) {
    __global const Volume *v = vols + vi;
    int i = get_global_id(0), j = get_global_id(1), face = get_global_id(2);
    if (i >= gres.x || j >= gres.y) return;
    vec3 o, d;
    if (lpos.w == 0.0f) {
        o = vadd(vxyz(gorigin), vadd(vmul(vxyz(geu), (i + 0.5f) / dot(geu.xyz, geu.xyz)),
                                     vmul(vxyz(gev), (j + 0.5f) / dot(gev.xyz, gev.xyz))));
        d = vxyz(lpos);
    } else {
        float s = (face & 1) ? -1.0f : 1.0f;
        d = vnorm(compose(face / 2, s, (i + 0.5f) * (2.0f / gres.x) - 1.0f, (j + 0.5f) * (2.0f / gres.x) - 1.0f));
        o = vxyz(lpos);
    }
    vec3 oi = affine(v->w2i, o), di = lin3(v->w2i, d);
    float2 t = box_hit(oi, di, v->dims);
    if (t.x >= t.y || (lpos.w != 0.0f && t.y <= 0.0f)) return;
    int4 local_dims = (int4)(v->dims.xyz, 0);
    gmap[(face * gres.y + j) * gres.x + i] = sample_grid(tgrid, vmad(oi, di, t.y), local_dims);
}
