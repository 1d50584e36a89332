// The paper's light sweep (sections 2.1-2.3): a 2D shadow buffer, here one slice of the
// volume across the sweep axis, is carried through the voxels in light order. Each launch
// advances it by one slice: read the transmittance the light had on the previous slice
// (bilinear, at the point where the ray toward the light crosses it), attenuate over the
// segment between the slices, shade the voxel with it, and store it for the next slice.
// Rays that enter the box through a side or the first face read the global shadow buffer.
// The NumPy twin of every kernel here is render/reference.py.
#include "common.h"
#include "shade.h"

// Continuous index point from (slice k along axis a, in-plane u, v along the other two
// axes in x, y, z order: work-item dimension 0 then walks the smallest stride in memory).
inline float3 compose(int a, float k, float u, float v) {
    return a == 0 ? (float3)(k, u, v) : (a == 1 ? (float3)(u, k, v) : (float3)(u, v, k));
}

inline float2 in_plane(int a, float3 p) {
    return a == 0 ? p.yz : (a == 1 ? p.xz : p.xy);
}

inline float along(int a, float3 p) { return a == 0 ? p.x : (a == 1 ? p.y : p.z); }

// Bilinear lookup in an (h, w) map clamped to its outermost texel centres.
inline float bilinear(__global const float *m, int w, int h, float2 uv) {
    uv = clamp(uv, (float2)(0.0f), (float2)(w - 1, h - 1));
    float2 fl = fmin(floor(uv), fmax((float2)(w - 2, h - 2), (float2)(0.0f)));
    float2 f = uv - fl;
    int i = (int)fl.y * w + (int)fl.x;
    int sx = w > 1 ? 1 : 0, sy = h > 1 ? w : 0;
    return mix(mix(m[i], m[i + sx], f.x), mix(m[i + sy], m[i + sy + sx], f.x), f.y);
}

// Global shadow buffer of one light (section 2.3): transmittance of everything swept so
// far. Directional: one map in the plane perpendicular to the light, texel (i, j) centred
// at origin + (i + 0.5) eu / |eu|^2 + (j + 0.5) ev / |ev|^2 (eu, ev: axes / texel size).
// Point: six cube faces around the light, gres.x texels square, face 2*axis + (w < 0).
// gres.w = 0: no buffer (transmittance 1 outside the box).
inline float2 gmap_coords(float4 lpos, float4 gorigin, float4 geu, float4 gev, int4 gres,
                          float3 q, int *face) {
    if (lpos.w == 0.0f) {
        float3 r = q - gorigin.xyz;
        *face = 0;
        return (float2)(dot(r, geu.xyz), dot(r, gev.xyz)) - 0.5f;
    }
    float3 w = q - lpos.xyz, aw = fabs(w);
    int a = (aw.x >= aw.y && aw.x >= aw.z) ? 0 : (aw.y >= aw.z ? 1 : 2);
    float wa = along(a, w);
    *face = 2 * a + (wa < 0.0f ? 1 : 0);
    float2 st = in_plane(a, w) / fabs(wa);
    return (st + 1.0f) * (0.5f * gres.x) - 0.5f;
}

inline float gmap_read(__global const float *gmap, float4 lpos, float4 gorigin, float4 geu,
                       float4 gev, int4 gres, float3 q) {
    if (gres.w == 0) return 1.0f;
    int face;
    float2 uv = gmap_coords(lpos, gorigin, geu, gev, gres, q, &face);
    if (lpos.w == 0.0f && (any(uv < (float2)(-0.5f)) || uv.x > gres.x - 0.5f || uv.y > gres.y - 0.5f))
        return 1.0f;
    return bilinear(gmap + face * gres.x * gres.y, gres.x, gres.y, uv);
}

// Start of a frame: every voxel gets emission plus ambient scattering (eq. 8's first two
// terms) and its eye-ray extinction.
__kernel void sweep_init(__global const Volume *vols, int vi, __global const float *rho,
                         __global float4 *shaded, float4 ambient) {
    __global const Volume *v = vols + vi;
    int n = v->dims.x * v->dims.y * v->dims.z;
    int i = get_global_id(0);
    if (i >= n) return;
    float r = rho[v->dims.w + i];
    shaded[v->dims.w + i] = (float4)(shade_base(v, r, ambient.xyz), eye_extinction(v, r));
}

// One slice of the sweep for one light. Work-item (u, v) owns in-plane voxel (u, v) of
// slice k along axis a; `sgn` is the direction of the sweep along a (away from the light).
// prev/cur: (n_u * n_v) float2 (transmittance, shadow extinction) of the previous/this slice.
// lidx: the light in index space (directional: direction of travel, unnormalised; point:
// position). owned_only: a point light sweeps one of six pyramids and shades only the
// voxels in it (those for which a is the dominant axis of voxel - light).
__kernel void sweep_slice(__global const Volume *vols, int vi, __global const float *rho,
                          __global float4 *shaded, __global float *tgrid, int write_t,
                          __global const float2 *prev, __global float2 *cur,
                          int a, int k, int sgn, int first, int owned_only,
                          float4 lpos, float4 lpow, float4 lidx, float4 eye,
                          __global const float *gmap, float4 gorigin, float4 geu, float4 gev,
                          int4 gres) {
    __global const Volume *v = vols + vi;
    int nu = a == 0 ? v->dims.y : v->dims.x;
    int nv = a == 2 ? v->dims.y : v->dims.z;
    int u = get_global_id(0), w = get_global_id(1);
    if (u >= nu || w >= nv) return;

    float3 p = compose(a, (float)k, (float)u, (float)w);
    int3 ip = convert_int3(p);
    int vox = (ip.z * v->dims.y + ip.y) * v->dims.x + ip.x;
    float r = rho[v->dims.w + vox];
    float ext = shadow_extinction(v, r);

    // q: where the ray toward the light leaves this slice's cell backward (half a step on
    // the first slice: the box face).
    float back = first ? 0.5f : 1.0f;
    float3 q;
    int at_light = 0;
    if (lidx.w == 0.0f) {
        q = p - lidx.xyz * (back / fabs(along(a, lidx.xyz)));
    } else {
        float3 d = p - lidx.xyz;
        float da = fabs(along(a, d));
        at_light = da <= back;
        q = at_light ? lidx.xyz : lidx.xyz + d * ((da - back) / da);
    }
    float seg = length(lin3(v->i2w, p - q));

    float tprev, eprev;
    float2 quv = in_plane(a, q);
    if (at_light) {
        tprev = 1.0f;
        eprev = ext;
    } else if (!first && all(quv >= (float2)(-0.5f)) && quv.x <= nu - 0.5f && quv.y <= nv - 0.5f) {
        float2 uv = clamp(quv, (float2)(0.0f), (float2)(nu - 1, nv - 1));
        float2 fl = fmin(floor(uv), fmax((float2)(nu - 2, nv - 2), (float2)(0.0f)));
        float2 f = uv - fl;
        int i = (int)fl.y * nu + (int)fl.x;
        int sx = nu > 1 ? 1 : 0, sy = nv > 1 ? nu : 0;
        float2 b = mix(mix(prev[i], prev[i + sx], f.x), mix(prev[i + sy], prev[i + sy + sx], f.x), f.y);
        tprev = b.x;
        eprev = b.y;
    } else {
        // outside the box: what the global buffer says; the first half step runs through
        // the face voxel's clamped density, a side exit through empty space.
        tprev = gmap_read(gmap, lpos, gorigin, geu, gev, gres, affine(v->i2w, q));
        eprev = first ? ext : 0.0f;
    }
    float T = tprev * exp_neg(seg * 0.5f * (eprev + ext));
    cur[w * nu + u] = (float2)(T, ext);

    if (owned_only) {
        float3 d = fabs(p - lidx.xyz);
        int dom = (d.x >= d.y && d.x >= d.z) ? 0 : (d.y >= d.z ? 1 : 2);
        if (dom != a) return;
    }
    if (write_t) tgrid[vox] = T;
    float3 x = affine(v->i2w, p);
    float3 grad = (float3)(0.0f);
    if (v->emission.w > 0.0f || v->surf.x > 0.0f) grad = density_gradient(v, rho, p);
    float3 s = shade_light(v, v->albedo.w * r, x, normalize(eye.xyz - x), lpos, lpow, T, grad);
    shaded[v->dims.w + vox].xyz += s;
}

// After a box's sweep (section 2.3, step 1-3): every global-buffer texel whose ray crosses
// the box takes the transmittance where the ray leaves it (tgrid sampled at the exit).
__kernel void sweep_writeback(__global const Volume *vols, int vi, __global const float *tgrid,
                              __global float *gmap, float4 lpos, float4 gorigin, float4 geu,
                              float4 gev, int4 gres) {
    __global const Volume *v = vols + vi;
    int i = get_global_id(0), j = get_global_id(1), face = get_global_id(2);
    if (i >= gres.x || j >= gres.y) return;
    float3 o, d;
    if (lpos.w == 0.0f) {
        o = gorigin.xyz + (i + 0.5f) * geu.xyz / dot(geu.xyz, geu.xyz)
                        + (j + 0.5f) * gev.xyz / dot(gev.xyz, gev.xyz);
        d = lpos.xyz;
    } else {
        int a = face / 2;
        float s = (face & 1) ? -1.0f : 1.0f;
        float2 st = ((float2)(i, j) + 0.5f) * (2.0f / gres.x) - 1.0f;
        d = normalize(compose(a, s, st.x, st.y));
        o = lpos.xyz;
    }
    float3 oi = affine(v->w2i, o), di = lin3(v->w2i, d);
    float2 t = box_hit(oi, di, v->dims);
    if (t.x >= t.y || (lpos.w != 0.0f && t.y <= 0.0f)) return;
    int4 local_dims = (int4)(v->dims.xyz, 0);
    gmap[(face * gres.y + j) * gres.x + i] = sample_grid(tgrid, oi + di * t.y, local_dims);
}
