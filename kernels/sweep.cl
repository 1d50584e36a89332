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
INLINE vec3 compose(int a, float k, float u, float v) {
    return a == 0 ? v3(k, u, v) : (a == 1 ? v3(u, k, v) : v3(u, v, k));
}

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

// Start of a frame: every voxel gets emission plus ambient scattering (eq. 8's first two
// terms) and its eye-ray extinction.
__kernel void sweep_init(__global const Volume *vols, int vi, __global const float *rho,
                         __global float *shaded, float4 ambient) {
    __global const Volume *v = vols + vi;
    int n = v->dims[0] * v->dims[1] * v->dims[2];
    int i = get_global_id(0);
    if (i >= n) return;
    int g = v->offset + i;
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
    int nu = a == 0 ? v->dims[1] : v->dims[0];
    int nv = a == 2 ? v->dims[1] : v->dims[2];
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

// Shade voxel `vox` (index point p, density r) with transmittance T from the light, and
// remember T for the write-back to the global buffer.
INLINE void shade_voxel(__global const Volume *v, __global const float *rho, __global float *shaded,
                        __global float *tgrid, int write_t, int vox, vec3 p, float r, float T,
                        float4 lpos, float4 lpow, float4 eye) {
    if (write_t) tgrid[vox] = T;
    vec3 x = affine(v->i2w, p);
    vec3 grad = v3(0.0f, 0.0f, 0.0f);
    if (has_surface_terms(v)) grad = density_gradient(v, rho, p);
    vec3 s = shade_light(v, v->sigma_t * r, x, vnorm(vsub(vxyz(eye), x)), lpos, lpow, T, grad);
    int g = 4 * (v->offset + vox);
    shaded[g] += s.x;
    shaded[g + 1] += s.y;
    shaded[g + 2] += s.z;
}

// One slice of the sweep. Work-item (u, v) owns in-plane voxel (u, v) of the slice; the
// global size is exactly the slice (no guard: PoCL vectorises only straight-line kernels).
// prev/cur: bordered planes of (transmittance, shadow extinction) of the previous slice
// (on the first slice: the box face, border and all from the global buffer) and this one.
// ea: index-space unit vector of the sweep axis, w = this slice's index k; eu, ev: the
// in-plane axes; strides: voxel index = strides.z + u * strides.x + v * strides.y.
// Directional light: the point where the ray toward the light crosses the previous plane
// is (u, v) + shift.xy for every voxel, the segment to it shift.z long (world units).
__kernel void sweep_slice_directional(
        __global const Volume *restrict vols, int vi, __global const float *restrict rho,
        __global float *restrict shaded, __global float *restrict tgrid, int write_t,
        __global const float *restrict prevT, __global const float *restrict prevE,
        __global float *restrict curT, __global float *restrict curE, int first,
        int4 strides, float4 ea, float4 eu, float4 ev, float4 shift,
        float4 lpos, float4 lpow, float4 eye) {
    __global const Volume *v = vols + vi;
    int u = get_global_id(0), w = get_global_id(1), pw = get_global_size(0) + 2;
    int vox = strides.z + u * strides.x + w * strides.y;
    float r = rho[v->offset + vox];
    float ext = shadow_extinction(v, r);
    // uniform shift: the four taps are neighbours in memory for neighbouring work-items
    float fdu = floor(shift.x), fdv = floor(shift.y);
    float fu = shift.x - fdu, fv = shift.y - fdv;
    int i = (w + 1 + (int)fdv) * pw + u + 1 + (int)fdu;
    float tprev = mix(mix(prevT[i], prevT[i + 1], fu), mix(prevT[i + pw], prevT[i + pw + 1], fu), fv);
    float eprev = mix(mix(prevE[i], prevE[i + 1], fu), mix(prevE[i + pw], prevE[i + pw + 1], fu), fv);
    eprev = first ? ext : eprev;  // the first half step runs through the face voxel's density
    float T = tprev * exp_neg(shift.z * 0.5f * (eprev + ext));
    int pi = (w + 1) * pw + u + 1;
    curT[pi] = T;
    curE[pi] = ext;
    vec3 p = vadd(vmul(vxyz(ea), ea.w), vadd(vmul(vxyz(eu), (float)u), vmul(vxyz(ev), (float)w)));
    shade_voxel(v, rho, shaded, tgrid, write_t, vox, p, r, T, lpos, lpow, eye);
}

// The same for a point light at lidx (index space): the crossing point differs per voxel.
// A point light sweeps one of six pyramids and shades only the voxels in it, those whose
// dominant axis from the light is the sweep axis (ties to the lower axis: strides.w bit 0
// / bit 1 set when the u / v axis is lower than the sweep axis).
__kernel void sweep_slice_point(
        __global const Volume *restrict vols, int vi, __global const float *restrict rho,
        __global float *restrict shaded, __global float *restrict tgrid, int write_t,
        __global const float *restrict prevT, __global const float *restrict prevE,
        __global float *restrict curT, __global float *restrict curE, int first,
        int4 strides, float4 ea, float4 eu, float4 ev, float4 lidx,
        float4 lpos, float4 lpow, float4 eye) {
    __global const Volume *v = vols + vi;
    int u = get_global_id(0), w = get_global_id(1);
    int nu = get_global_size(0), nv = get_global_size(1), pw = nu + 2;
    int vox = strides.z + u * strides.x + w * strides.y;
    float r = rho[v->offset + vox];
    float ext = shadow_extinction(v, r);
    vec3 p = vadd(vmul(vxyz(ea), ea.w), vadd(vmul(vxyz(eu), (float)u), vmul(vxyz(ev), (float)w)));
    vec3 L = vxyz(lidx);
    vec3 d = vsub(p, L);
    float da = fabs(vdot(d, vxyz(ea)));
    float back = first ? 0.5f : 1.0f;
    int at_light = da <= back;
    vec3 q = at_light ? L : vmad(L, d, (da - back) / da);
    float seg = vlen(lin3(v->i2w, vsub(p, q)));
    float fu, fv;
    int iu = tap(vdot(q, vxyz(eu)) + 1.0f, nu + 2, &fu), iv = tap(vdot(q, vxyz(ev)) + 1.0f, nv + 2, &fv);
    int i = iv * pw + iu;
    float tprev = mix(mix(prevT[i], prevT[i + 1], fu), mix(prevT[i + pw], prevT[i + pw + 1], fu), fv);
    float eprev = mix(mix(prevE[i], prevE[i + 1], fu), mix(prevE[i + pw], prevE[i + pw + 1], fu), fv);
    eprev = (first || at_light) ? ext : eprev;
    tprev = at_light ? 1.0f : tprev;
    float T = tprev * exp_neg(seg * 0.5f * (eprev + ext));
    int pi = (w + 1) * pw + u + 1;
    curT[pi] = T;
    curE[pi] = ext;
    float du = fabs(vdot(d, vxyz(eu))), dv = fabs(vdot(d, vxyz(ev)));
    int owned = ((strides.w & 1) ? da > du : da >= du) && ((strides.w & 2) ? da > dv : da >= dv);
    if (owned) shade_voxel(v, rho, shaded, tgrid, write_t, vox, p, r, T, lpos, lpow, eye);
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
    float2 t = box_hit(oi, di, grid_of(v));
    if (t.x >= t.y || (lpos.w != 0.0f && t.y <= 0.0f)) return;
    Grid own = grid_of(v);
    own.off = 0;  // tgrid holds this volume only
    gmap[(face * gres.y + j) * gres.x + i] = sample_grid(tgrid, vmad(oi, di, t.y), own);
}
