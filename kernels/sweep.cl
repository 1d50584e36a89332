// The paper's light sweep (sections 2.1-2.3): a 2D shadow buffer, here one slice of the
// volume across the sweep axis, is carried through the voxels in light order: on each
// slice, read the optical depth the light had on the previous slice, add the segment
// between the slices, and keep it for the next slice and in a transmittance grid. A
// directional light's rays are parallel and followed whole (sweep_rays); point lights
// sweep six pyramids around the light (point_sweep.cl). Shading (step 1-3) is a separate
// pass over the grid in memory order (sweep_shade_*), for every light.
// The NumPy twin of every kernel here is render/reference.py.
//
// PoCL runs a kernel fast only when it vectorises it across work-items, or when it is
// written 8 lanes wide by hand (float8: then loops and branches are free); what keeps it
// from vectorising across work-items: a loop or an early return, a call, a load under a condition, and any
// vector-typed value (float4 loads, a vec3 through ?: or a phi, and the float4 stores and
// loads that LLVM's SLP vectoriser makes out of a record's four adjacent channels).
#include "common.h"
#include "shade.h"
#include "records.h"
#include "shadow_map.h"
// float16 loads on AVX2 hosts: clang warns that the vector ABI differs from AVX-512; harmless
#pragma clang diagnostic ignored "-Wpsabi"

// The occupancy a directional sweep along one axis tests, from volume vi's (occ, one byte
// per brick; bstr: its strides along the sweep axis and the plane's u and v, brick_strides),
// in slice, v, u order with nb = bricks along (u, v): rays[k, w, u] set where any brick (k,
// w + dv, u + du), 0 <= du <= reach.x, 0 <= dv <= reach.y, is (every brick a light-ray
// work-item's taps reach from brick u, w), pair[k, w, u] where brick u or u + 1 is (a
// voxel-pass group of 16 voxels). Made on the device, so the sweep need not wait for the
// host's copy of the occupancy; global size (nb.x, nb.y, bricks along the axis).
__kernel void sweep_ray_occupancy(__global const Volume *vols, int vi, __global const uchar *restrict occ,
                                  int4 bstr, int2 nb, int2 reach, __global uchar *restrict rays,
                                  __global uchar *restrict pair) {
    int u = get_global_id(0), w = get_global_id(1), k = get_global_id(2);
    __global const uchar *o = occ + vols[vi].occ_offset + k * bstr.x;
    int g = 0;
    for (int dv = 0; dv <= reach.y && w + dv < nb.y; ++dv)
        for (int du = 0; du <= reach.x && u + du < nb.x; ++du)
            g |= o[(u + du) * bstr.y + (w + dv) * bstr.z];
    int i = (k * nb.y + w) * nb.x + u;
    rays[i] = g != 0;
    pair[i] = (o[u * bstr.y + w * bstr.z] | (u + 1 < nb.x ? o[(u + 1) * bstr.y + w * bstr.z] : 0)) != 0;
}

// Directional light: the shadow buffer's texels are light rays ("columns") that keep
// their place across slices, so no slice resamples the buffer (resampling every slice
// blurs shadows by about half the square root of the slice count in voxels). Rays lie
// `s` voxels apart (the spacing, 1 or 2: RenderSettings.shadow_spacing; code for each is
// its own kernel). On slice j, texel (i, k) of the bordered plane pw x ph (plane_texels)
// is the ray through in-plane point s (i - 1 + frac.x, k - 1 + frac.y), frac in texels;
// from slice to slice a ray moves by a constant offset, so the ray at texel (i, k) of
// slice 0 is at texel (i + C.x, k + C.y) of slice j, C the whole-texel part of its moves so
// far, and `frac` is the same for every ray (both from the host). Rays are independent:
// a work-item follows RAY_ROWS rows of 8 neighbouring rays through a run of slices
// (explicit float8, so PoCL needs no vectorising across work-items, and a loop and
// branches cost nothing), instead of a launch per slice and texel. Ray (a, b) of the lattice, a = a0 + 8 get_global_id(0) + lane, b = b0 +
// RAY_ROWS get_global_id(1) + row, covers every texel a ray takes on some slice; its state
// (depth toward the light, extinction at its last slice) waits in `state` between runs of
// slices (each run launches only the rays on the plane during it, from a global offset;
// the host zeroes the state first). Taps in unoccupied bricks are 0 without loading them:
// occ is the occupancy grown to every brick a work-item's taps reach from a brick, in
// slice, v, u order (sweep_ray_occupancy; strides ostr.x, ostr.y), so a step
// tests one byte. Where that byte is 0 the rays' depths are not stored either (unless
// ostr.z): the voxels that read them lie in bricks with no density, whose transmittance no
// sample with density reads (a brick's flag covers one voxel beyond it).
// A ray outside the box has extinction 0, so it starts at depth 0 where it enters through
// the first face or a side; the global buffer's transmittance, constant along a
// directional ray, multiplies in when voxels read the buffer (sweep_voxels_directional).
// The per-slice values come from tables the host fills once per sweep (render/sweep.py,
// _columns): isteps[8 j ..] = (C.x, C.y, memory offset of the slice's voxel (0, 0), first
// slice, whole voxels of s frac (x, y), offset of the slice's bricks in occ, 0), fsteps[8 j
// ..] = (frac.x, frac.y, segment length, slice index, fractional part of s frac (x, y), 0,
// 0). layout = (memory stride of v, offset of the volume's rho, nu, nv); lattice = (a0, b0,
// state row length (a multiple of 8), slices j0 .. lattice.w - 1 of this run). depths: the
// depth of every texel of the run's slices, slice j at plane j - j0.
#define RAYS_PARAMS __global const Volume *restrict vols, int vi, __global const float *restrict rho,       \
        __global float *restrict depths, __global float *restrict state, __global const int *restrict isteps, \
        __global const float *restrict fsteps, int j0, int4 layout, int4 lattice,                      \
        __global const uchar *restrict occ, int4 ostr

// Texels along one side of a bordered plane of n voxels with rays s apart: a ray on each
// side of every voxel, whatever frac is.
INLINE int plane_texels(int n, int s) { return (n - 1) / s + 3; }

// Density at 8 rays of one row, lane l at in-plane point (iu + fu0 + s l, iv + fv0), near
// the box's sides: taps clamped to the slice, 0 outside the box (within half a voxel of its
// outermost centres), decided from the whole and fractional parts, not their float sum: its
// rounding would decide for a ray on the margin, which then carries the decision in its depth.
INLINE float8 ray_row_clamped(__global const float *restrict t0, int sv, int nu, int nv, int iu, int iv, float fu0,
                              float fv0, int s) {
    const float8 lane = (float8)(0.0f, 1.0f, 2.0f, 3.0f, 4.0f, 5.0f, 6.0f, 7.0f);
    float8 pu = (float)iu + fu0 + s * lane, fu;
    float pv = iv + fv0, fv;
    int8 tu = tap8(pu, nu, &fu);
    int tv = tap(pv, nv, &fv), su = nu > 1 ? 1 : 0, s2 = nv > 1 ? sv : 0;
    float r0[8], r1[8];
    for (int m = 0; m < 8; ++m) {
        __global const float *t = t0 + tu[m] + tv * sv;
        r0[m] = mix(t[0], t[su], fu[m]);
        r1[m] = mix(t[s2], t[s2 + su], fu[m]);
    }
    float8 r = mix(vload8(0, r0), vload8(0, r1), fv);
    int8 lu = iu + s * convert_int8(lane);
    int8 cols_in = (lu > -1 || (lu == -1 && fu0 >= 0.5f)) & (lu < nu - 1 || (lu == nu - 1 && fu0 <= 0.5f));
    int rows_in = (iv > -1 || (iv == -1 && fv0 >= 0.5f)) && (iv < nv - 1 || (iv == nv - 1 && fv0 <= 0.5f));
    return select((float8)0.0f, r, cols_in & (int8)(rows_in ? -1 : 0));
}

// Ray row k's depths d into its texels i .. i + 7 of a plane pw x ph (those on it).
INLINE void store_ray_row(__global float *restrict plane, int pw, int ph, int i, int k, float8 d) {
    if (k < 0 || k >= ph) return;
    __global float *out = plane + k * pw + i;
    if (i >= 0 && i + 7 < pw) {
        vstore8(d, 0, out);
    } else {
        for (int m = 0; m < 8; ++m)
            if (i + m >= 0 && i + m < pw) out[m] = d[m];
    }
}

// RAY_ROWS rows of 8 rays per work-item (lattice rows b .. b + RAY_ROWS - 1): the per-slice
// work of finding the rays' taps is shared, and with rays 1 apart all but the first and
// last rows of taps serve two rows of rays (more rows spill registers: docs/pocl-notes.md).
#ifndef RAY_ROWS
#error "RAY_ROWS: -D from render/sweep.py"
#endif
INLINE void rays_directional(RAYS_PARAMS, int curve, int s) {
    __global const Volume *v = vols + vi;
    int sv = layout.x, nu = layout.z, nv = layout.w, pw = plane_texels(nu, s), ph = plane_texels(nv, s);
    int a = lattice.x + 8 * get_global_id(0), b = lattice.y + RAY_ROWS * get_global_id(1);
    __global float *sd = state + 2 * RAY_ROWS * (get_global_id(1) * lattice.z + 8 * get_global_id(0));
    float8 d[RAY_ROWS], e[RAY_ROWS];
#pragma unroll
    for (int m = 0; m < RAY_ROWS; ++m) {
        d[m] = j0 > 0 ? vload8(2 * m, sd) : 0.0f;
        e[m] = j0 > 0 ? vload8(2 * m + 1, sd) : 0.0f;
    }
    float kx = shadow_scale(v), ax = v->atten_exponent;  // read once, not per slice
    for (int j = j0; j < lattice.w; ++j) {
        int8 t8 = vload8(j, isteps);
        float8 f8 = vload8(j, fsteps);
        int i = a + t8.s0, k = b + t8.s1;
        if (k + RAY_ROWS - 1 < 0 || k >= ph || i + 7 < 0 || i >= pw) {  // all off the plane: in no voxel's reach
#pragma unroll
            for (int m = 0; m < RAY_ROWS; ++m) e[m] = 0.0f;
            continue;
        }
        // lane 0's ray of row k at in-plane point (iu + fu0, iv + fv0) = s (i - 1 + frac);
        // row k + m's is m s voxels further along v
        int iu = s * (i - 1) + t8.s4, iv = s * (k - 1) + t8.s5;
        float fu0 = f8.s4, fv0 = f8.s5;
        float8 r[RAY_ROWS];
        __global const float *t = rho + layout.y + t8.s2 + iu + iv * sv;
        int empty = !occ[t8.s6 + (clamp(iv, 0, nv - 1) >> OCC_SHIFT) * ostr.y + (clamp(iu, 0, nu - 1) >> OCC_SHIFT)];
        if (empty) {
#pragma unroll
            for (int m = 0; m < RAY_ROWS; ++m) r[m] = 0.0f;  // empty space, not loaded
        } else if (iu >= 0 && iu + 7 * s + 1 <= nu - 1 && iv >= 0 && iv + (RAY_ROWS - 1) * s <= nv - 2) {
            // all taps inside the slice, at fixed offsets: unaligned 8-wide loads (rays 2
            // apart: a 16-wide load per row holds both taps of each ray)
            if (s == 1) {
                float8 h = mix(vload8(0, t), vload8(0, t + 1), fu0);
#pragma unroll
                for (int m = 0; m < RAY_ROWS; ++m) {
                    float8 h1 = mix(vload8(0, t + (m + 1) * sv), vload8(0, t + (m + 1) * sv + 1), fu0);
                    r[m] = mix(h, h1, fv0);
                    h = h1;
                }
            } else {
#pragma unroll
                for (int m = 0; m < RAY_ROWS; ++m) {
                    float16 q0 = vload16(0, t + 2 * m * sv), q1 = vload16(0, t + (2 * m + 1) * sv);
                    r[m] = mix(mix(q0.even, q0.odd, fu0), mix(q1.even, q1.odd, fu0), fv0);
                }
            }
        } else {
#pragma unroll
            for (int m = 0; m < RAY_ROWS; ++m)
                r[m] = ray_row_clamped(rho + layout.y + t8.s2, sv, nu, nv, iu, iv + m * s, fu0, fv0, s);
        }
        float hs = 0.5f * f8.s2;
        __global float *plane = depths + (j - j0) * pw * ph;
        int whole = i >= 0 && i + 7 < pw && k >= 0 && k + RAY_ROWS - 1 < ph;
#pragma unroll
        for (int m = 0; m < RAY_ROWS; ++m) {
            float8 x = shadow_extinction8_of(r[m], kx, ax, curve);
            if (t8.s3) e[m] = x;  // the first slice: half a step from the face
            d[m] += hs * (e[m] + x);
            e[m] = x;
            if (empty && !ostr.z) continue;
            if (whole) vstore8(d[m], 0, plane + (k + m) * pw + i);
            else store_ray_row(plane, pw, ph, i, k + m, d[m]);
        }
    }
#pragma unroll
    for (int m = 0; m < RAY_ROWS; ++m) {
        vstore8(d[m], 2 * m, sd);
        vstore8(e[m], 2 * m + 1, sd);
    }
}

// Transmittance exp(-depth) of voxels u .. u + 7 of row w on slice j into tgrid (at out),
// times the global buffer's where with_global (arguments as voxels_directional's).
INLINE void store_transmittance(__global const Volume *v, float8 depth, __global float *out, int u, int nu, int w,
                                float k, float4 ea, float4 eu, float4 ev, float4 lpos, __global const float *gmap,
                                float4 gorigin, float4 geu, float4 gev, int4 gres, int with_global) {
    float8 T = exp_neg8(depth);
    if (with_global) {
        for (int m = 0; m < 8; ++m) {
            vec3 p = vadd(vmul(vxyz(ea), k), vadd(vmul(vxyz(eu), (float)(u + m)), vmul(vxyz(ev), (float)w)));
            T[m] *= gmap_read(gmap, lpos, gorigin, geu, gev, gres, affine(v->i2w, p));
        }
    }
    if (u + 8 <= nu) {
        // nothing reads the grid before the compositor, which finds it gone from the caches
        if (!STREAM_STORE(float8, T, out)) vstore8(T, 0, out);
    } else {
        for (int m = 0; m < nu - u; ++m) out[m] = T[m];
    }
}

// Each voxel of slice j = j0 + get_global_id(2) reads its transmittance from the four rays
// around it, times the global buffer's value: voxel (u, v) is at texel (u / s + 1 - frac.x,
// v / s + 1 - frac.y) of the bordered plane (plane j - j0 of `depths`, as sweep_rays wrote
// it). Rays 1 apart: between texels u, u + 1 and v, v + 1, the upper ones' weights 1 - frac
// (the same for every voxel). Rays 2 apart: even voxels 2c of a row between texels c, c + 1
// (from the row's first), weight 1 - frac, and odd ones half a texel on. tgrid: the
// volume's transmittance grid (voxel (u, v) of the slice at isteps[8 j + 2] + u + v *
// layout.x); ea, eu, ev: index-space unit vectors of the sweep axis and of u and v.
// 16 voxels of a row at once, by hand, VOXEL_GROUPS such groups per work-item (the
// per-slice values found once; docs/pocl-notes.md); the depth buffer has 8 floats past its
// last plane for the taps of a row's last group. occ, ostr: whether brick u or u + 1 of a
// row is occupied (sweep_ray_occupancy's pair), one byte per group.
#ifndef VOXEL_GROUPS
#error "VOXEL_GROUPS: -D from render/sweep.py"
#endif
INLINE void voxels_directional(__global const Volume *vols, int vi, __global const float *depths,
                               __global float *tgrid, __global const int *isteps,
                               __global const float *fsteps, int j0, int4 layout, float4 ea, float4 eu,
                               float4 ev, float4 lpos, __global const float *gmap, float4 gorigin,
                               float4 geu, float4 gev, int4 gres, __global const uchar *occ, int4 ostr,
                               int every, int with_global, int s) {
    __global const Volume *v = vols + vi;
    int w = get_global_id(1), nu = layout.z;
    int pw = plane_texels(nu, s), ph = plane_texels(layout.w, s);
    int j = j0 + get_global_id(2);
    float k = fsteps[8 * j + 3];
    __global const float *plane = depths + get_global_id(2) * pw * ph;
    __global float *row = tgrid + isteps[8 * j + 2] + w * layout.x;
    __global const uchar *occ_row = occ + isteps[8 * j + 6] + (w >> OCC_SHIFT) * ostr.y;
    float wu = 1.0f - fsteps[8 * j], wv = 1.0f - fsteps[8 * j + 1];
    // rays 2 apart: the odd voxels' texels are one further where half a texel on passes one (h)
    float cv = 0.5f * w + wv, fv = cv - (int)cv;
    int h = wu >= 0.5f;
    float wo = h ? wu - 0.5f : wu + 0.5f;
    int u1 = min(nu, 16 * VOXEL_GROUPS * ((int)get_global_id(0) + 1));
    for (int u = 16 * VOXEL_GROUPS * get_global_id(0); u < u1; u += 16) {
        // No sample reads a voxel of an unoccupied brick where the density is not 0, so its
        // transmittance is never used (left as it was: the grid starts at 1, sweep.py), except
        // by the global buffer's write-back at the box's exit and by the other members of a
        // group (`every`).
        if (!every && !occ_row[u >> OCC_SHIFT]) continue;
        __global float *out = row + u;
#define STORE(depth, du) store_transmittance(v, depth, out + (du), u + (du), nu, w, k, ea, eu, ev, lpos, gmap, \
                                             gorigin, geu, gev, gres, with_global)
        if (s == 1) {
            for (int du = 0; du < 16 && u + du < nu; du += 8) {
                __global const float *t = plane + w * pw + u + du;
                STORE(mix(mix(vload8(0, t), vload8(0, t + 1), wu), mix(vload8(0, t + pw), vload8(0, t + pw + 1), wu),
                          wv), du);
            }
        } else {
            __global const float *t = plane + (int)cv * pw + u / 2;
            float8 a = vload8(0, t), b = vload8(0, t + 1), c = vload8(0, t + 2);
            float8 a1 = vload8(0, t + pw), b1 = vload8(0, t + pw + 1), c1 = vload8(0, t + pw + 2);
            float8 even = mix(mix(a, b, wu), mix(a1, b1, wu), fv);
            float8 odd = h ? mix(mix(b, c, wo), mix(b1, c1, wo), fv) : mix(mix(a, b, wo), mix(a1, b1, wo), fv);
            STORE(((float8)(even.s0, odd.s0, even.s1, odd.s1, even.s2, odd.s2, even.s3, odd.s3)), 0);
            if (u + 8 < nu) STORE(((float8)(even.s4, odd.s4, even.s5, odd.s5, even.s6, odd.s6, even.s7, odd.s7)), 8);
        }
    }
#undef STORE
}

#define RAYS_ARGS vols, vi, rho, depths, state, isteps, fsteps, j0, layout, lattice, occ, ostr
__kernel void sweep_rays(RAYS_PARAMS) { rays_directional(RAYS_ARGS, 0, 1); }
__kernel void sweep_rays_curve(RAYS_PARAMS) { rays_directional(RAYS_ARGS, 1, 1); }
__kernel void sweep_rays_s2(RAYS_PARAMS) { rays_directional(RAYS_ARGS, 0, 2); }
__kernel void sweep_rays_curve_s2(RAYS_PARAMS) { rays_directional(RAYS_ARGS, 1, 2); }
#define VOXELS_PARAMS __global const Volume *vols, int vi, __global const float *depths,                \
        __global float *tgrid, __global const int *isteps, __global const float *fsteps, int j0,         \
        int4 layout, float4 ea, float4 eu, float4 ev, float4 lpos, __global const float *gmap,         \
        float4 gorigin, float4 geu, float4 gev, int4 gres, __global const uchar *occ, int4 ostr
#define VOXELS_ARGS vols, vi, depths, tgrid, isteps, fsteps, j0, layout, ea, eu, ev, lpos, gmap, gorigin, geu, gev, gres, \
        occ, ostr
// variants: every voxel or only occupied bricks' (every), times the global buffer or not
__kernel void sweep_voxels_directional(VOXELS_PARAMS) { voxels_directional(VOXELS_ARGS, 0, 0, 1); }
__kernel void sweep_voxels_directional_global(VOXELS_PARAMS) { voxels_directional(VOXELS_ARGS, 1, 1, 1); }
__kernel void sweep_voxels_directional_every(VOXELS_PARAMS) { voxels_directional(VOXELS_ARGS, 1, 0, 1); }
__kernel void sweep_voxels_directional_s2(VOXELS_PARAMS) { voxels_directional(VOXELS_ARGS, 0, 0, 2); }
__kernel void sweep_voxels_directional_global_s2(VOXELS_PARAMS) { voxels_directional(VOXELS_ARGS, 1, 1, 2); }
__kernel void sweep_voxels_directional_every_s2(VOXELS_PARAMS) { voxels_directional(VOXELS_ARGS, 1, 0, 2); }
// Plane-wise transpose: dst[(z * b + c) * a + r] = src[src_off + (z * a + r) * b + c] for a
// grid of a x b planes (r < a, c < b, global size (a, b, planes)): rho to the copy with y
// fastest that the sweep along x reads, and its transmittance back.
__kernel void sweep_transpose(__global const float *restrict src, int src_off, __global float *restrict dst) {
    int r = get_global_id(0), c = get_global_id(1), z = get_global_id(2);
    int a = get_global_size(0), b = get_global_size(1);
    dst[(z * b + c) * a + r] = src[src_off + (z * a + r) * b + c];
}

// The voxel of this work-item in a launch over a volume's grid (global size = its dims
// exactly, no guard): its index in the volume and its continuous index point.
INLINE int grid_voxel(__global const Volume *v, vec3 *p) {
    int x = get_global_id(0), y = get_global_id(1), z = get_global_id(2);
    *p = v3((float)x, (float)y, (float)z);
    return (z * v->dims[1] + y) * v->dims[0] + x;
}

// No direct light: every voxel gets ambient scattering (with emission, eq. 8's first two
// terms, added by the compositor) and its density.
__kernel void sweep_init(__global const Volume *restrict vols, int vi, __global const float *restrict rho,
                         __global float *restrict shaded, float4 ambient) {
    __global const Volume *v = vols + vi;
    vec3 p;
    int i = grid_voxel(v, &p);
    float r = rho[v->offset + i];
    write_record(shaded, 4 * (v->offset + i), ambient_scatter(v, ambient), r);
}

// Shade every voxel with one light from the transmittance its sweep left in tgrid (section
// 2.1, step 1-3): add the light's scattered radiance to the voxel's record or, for the
// first light (`first`), write the whole record: ambient scattering, this light, the
// density (eq. 8; emission is added by the compositor). `bricked`: the launch covers only
// the occupied bricks (brick_voxel), for sparse volumes; the others are cleared
// (sweep_clear_bricks). `first`, `lobes` (the phase's lobe count: 1, 2 (mix2: the
// unused lobes' weight 0 adds nothing, so the same bits) or MAX_LOBES for a mix), `surface` (Kd or Ks > 0: normals from the density gradient) and `bricked` are
// constants of each kernel below, OCTAVES (of multiple scattering, ms = (octaves, a, b, c, d, ...):
// shade.h) of the program: a vectorised branch costs both of its paths. sums: every volume's
// table of the octaves' sum (shade.h, SUM_TABLE floats each).
#ifndef OCTAVES
#error "OCTAVES: -D from render/sweep.py (1 or 2: whether the settings have octaves beyond the first)"
#endif
INLINE void shade_grid(__global const Volume *v, __global const float *rho, __global const float *tgrid,
                       __global float *shaded, __global const int *bricks, float4 lpos,
                       float4 lpow, float4 eye, float4 ambient, float8 ms, __global const float *sums, int first,
                       int lobes, int surface, int bricked) {
    vec3 p;
    int g, i;
    if (bricked) {
        i = brick_voxel(v, bricks, &p, &g);
    } else {
        i = grid_voxel(v, &p);
        g = 4 * (v->offset + i);
    }
    float r = rho[v->offset + i];
    vec3 x = affine(v->i2w, p);
    vec3 grad = v3(0.0f, 0.0f, 0.0f);
    if (surface) grad = voxel_gradient(v, rho, i, p);
    // per unit extinction: ext = 1 (tgrid: eye-weighted, sweep_eye_weighted)
    vec3 s = shade_light_n(v, 1.0f, x, vnorm(vsub(vxyz(eye), x)), lpos, lpow, tgrid[i], grad, lobes, surface, ms,
                           sums, OCTAVES, v->sigma_t * r);
    if (g < 0) return;
    if (first) write_record(shaded, g, vadd(ambient_scatter(v, ambient), s), r);
    else add_record(shaded, g, s);
}

// dst = (1 - w) dst + w src over a transmittance grid (global size: its voxels): a
// directional light's sweeps along two axes blended near the switch between them
// (render/sweep.py, sweep_blend).
__kernel void sweep_blend(__global float *restrict dst, __global const float *restrict src, float w) {
    int i = get_global_id(0);
    dst[i] = mix(dst[i], src[i], w);
}

// The transmittance grid tgrid of volume vi as the shading takes it (eye_weighted_transmittance,
// shade.h: the light seen through optically thick voxels) into dst (voxel (0, 0, 0) at 0),
// over the listed bricks (brick_voxel: the occupied ones; no other voxel's light is read
// with density). Before each shading pass of a light and, with RenderSettings.shading
// "ray", before the slice compositor. Scalar: most voxels are thin and only copied.
__kernel void sweep_eye_weighted(__global const Volume *restrict vols, int vi, __global const float *restrict rho,
                                 __global const float *restrict tgrid, __global float *restrict dst,
                                 __global const int *restrict bricks, float4 eye) {
    __global const Volume *v = vols + vi;
    vec3 p;
    int g, i = brick_voxel(v, bricks, &p, &g);
    if (g < 0) return;
    dst[i] = eye_weighted_transmittance(v, tgrid, rho, i, p, vnorm(vsub(vxyz(eye), affine(v->i2w, p))));
}

#define SHADE_PARAMS __global const Volume *restrict vols, int vi, __global const float *restrict rho,    \
        __global const float *restrict tgrid, __global float *restrict shaded,                          \
        __global const int *restrict bricks, float4 lpos, float4 lpow, float4 eye, float4 ambient, \
        float8 ms, __global const float *restrict sums
#define SHADE_KERNELS(name, first, lobes, surface)                                                        \
    __kernel void name(SHADE_PARAMS) {                                                                   \
        shade_grid(vols + vi, rho, tgrid, shaded, bricks, lpos, lpow, eye, ambient, ms,                  \
                   sums + vi * SUM_TABLE, first, lobes, surface, 0);                                       \
    }                                                                                                    \
    __kernel void name##_bricks(SHADE_PARAMS) {                                                          \
        shade_grid(vols + vi, rho, tgrid, shaded, bricks, lpos, lpow, eye, ambient, ms,                  \
                   sums + vi * SUM_TABLE, first, lobes, surface, 1);                                       \
    }
SHADE_KERNELS(sweep_shade_first, 1, 1, 0)
SHADE_KERNELS(sweep_shade_first_mix2, 1, 2, 0)
SHADE_KERNELS(sweep_shade_first_mix, 1, MAX_LOBES, 0)
SHADE_KERNELS(sweep_shade_add, 0, 1, 0)
SHADE_KERNELS(sweep_shade_add_mix2, 0, 2, 0)
SHADE_KERNELS(sweep_shade_add_mix, 0, MAX_LOBES, 0)
SHADE_KERNELS(sweep_shade_first_surface, 1, 1, 1)
SHADE_KERNELS(sweep_shade_first_mix2_surface, 1, 2, 1)
SHADE_KERNELS(sweep_shade_first_mix_surface, 1, MAX_LOBES, 1)
SHADE_KERNELS(sweep_shade_add_surface, 0, 1, 1)
SHADE_KERNELS(sweep_shade_add_mix2_surface, 0, 2, 1)
SHADE_KERNELS(sweep_shade_add_mix_surface, 0, MAX_LOBES, 1)

// The records of a sparse volume's empty bricks (the list in `bricks`, as brick_voxel):
// radiance and density 0, what a sample there must read.
__kernel void sweep_clear_bricks(__global const Volume *restrict vols, int vi, __global float *restrict shaded,
                                 __global const int *restrict bricks) {
    vec3 p;
    int g;
    brick_voxel(vols + vi, bricks, &p, &g);
    if (g >= 0) write_record(shaded, g, v3(0.0f, 0.0f, 0.0f), 0.0f);
}

// box_hit for 8 rays o + t d (index space): entry t0 and exit t1 (t0 > t1: missed).
INLINE void box_span8(float8 ox, float8 oy, float8 oz, float8 dx, float8 dy, float8 dz, Grid g, float8 *t0,
                      float8 *t1) {
    float8 ax = (-0.5f - ox) / dx, bx = (g.nx - 0.5f - ox) / dx;
    float8 ay = (-0.5f - oy) / dy, by = (g.ny - 0.5f - oy) / dy;
    float8 az = (-0.5f - oz) / dz, bz = (g.nz - 0.5f - oz) / dz;
    *t0 = fmax(fmax(fmin(ax, bx), fmin(ay, by)), fmin(az, bz));
    *t1 = fmin(fmin(fmax(ax, bx), fmax(ay, by)), fmax(az, bz));
}

// Transmittance where 8 rays o + t d (volume v's index space) leave v's box at t1 (t0:
// where they enter), from the grid `own` (v's, voxel (0, 0, 0) at 0): its value where a
// ray leaves the box of the outermost voxel centres, times that of the half-voxel margin
// beyond at the extinction there (the density is constant across the margin, and the grid
// holds nothing past the centres: clamped there alone, it drops up to half a voxel of
// depth). t0, t1 finite. 8 lanes by hand: gathers keep PoCL from vectorising across
// work-items.
INLINE float8 exit_transmittance8(__global const Volume *v, __global const float *own, __global const float *rho,
                                  float8 ox, float8 oy, float8 oz, float8 dx, float8 dy, float8 dz, float8 t0,
                                  float8 t1) {
    Grid g = grid_of(v), centres = g;
    g.off = 0;
    centres.nx -= 1;  // [0, n - 1] is the box [-0.5, (n - 1) - 0.5] shifted by half a voxel
    centres.ny -= 1;
    centres.nz -= 1;
    float8 c0, c1;
    box_span8(ox - 0.5f, oy - 0.5f, oz - 0.5f, dx, dy, dz, centres, &c0, &c1);
    float8 s = fmax(t0, fmin(c1, t1));
    float8 T = sample_grid8(own, ox + dx * s, oy + dy * s, oz + dz * s, g);
    float8 r = sample_grid8(rho, ox + dx * t1, oy + dy * t1, oz + dz * t1, grid_of(v));
    float8 wx, wy, wz;
    lin8(v->i2w, dx, dy, dz, &wx, &wy, &wz);
    float8 ext = shadow_extinction8(v, r, v->atten_exponent != 1.0f);
    return T * exp_neg8(ext * (t1 - s) * sqrt(wx * wx + wy * wy + wz * wz));
}

// After a box's sweep (section 2.3, step 1-3): every global-buffer texel whose ray crosses
// the box takes the transmittance where the ray leaves it (from tgrid), or with `multiply`
// (a member of a group, tgrid its own transmittance) is multiplied by it. 8 texels of a
// row per work-item (global size (texels / 8 rounded up, rows, faces)).
__kernel void sweep_writeback(__global const Volume *vols, int vi, __global const float *tgrid,
                              __global const float *rho, __global float *gmap, float4 lpos, float4 gorigin,
                              float4 geu, float4 gev, int4 gres, int multiply) {
    __global const Volume *v = vols + vi;
    int i0 = 8 * get_global_id(0), j = get_global_id(1), face = get_global_id(2);
    int point = lpos.w != 0.0f;
    float8 fi = (float8)(0.5f, 1.5f, 2.5f, 3.5f, 4.5f, 5.5f, 6.5f, 7.5f) + (float)i0;
    float fj = j + 0.5f;
    float8 ox, oy, oz, dx, dy, dz;
    if (!point) {
        float su = 1.0f / dot(geu.xyz, geu.xyz), sv = fj / dot(gev.xyz, gev.xyz);
        ox = gorigin.x + geu.x * su * fi + gev.x * sv;
        oy = gorigin.y + geu.y * su * fi + gev.y * sv;
        oz = gorigin.z + geu.z * su * fi + gev.z * sv;
        dx = lpos.x;
        dy = lpos.y;
        dz = lpos.z;
    } else {  // cube face 2 a + (w < 0), texel (i, j) at (u, v) in [-1, 1]^2 on the plane w = +-1
        int a = face / 2;
        float w = (face & 1) ? -1.0f : 1.0f, fv = fj * (2.0f / gres.x) - 1.0f;
        float8 fu = fi * (2.0f / gres.x) - 1.0f;
        dx = a == 0 ? (float8)w : fu;
        dy = a == 0 ? fu : (a == 1 ? (float8)w : (float8)fv);
        dz = a == 2 ? (float8)w : (float8)fv;
        float8 inv = rsqrt(dx * dx + dy * dy + dz * dz);
        dx *= inv;
        dy *= inv;
        dz *= inv;
        ox = lpos.x;
        oy = lpos.y;
        oz = lpos.z;
    }
    float8 oix, oiy, oiz, dix, diy, diz, t0, t1;
    affine8(v->w2i, ox, oy, oz, &oix, &oiy, &oiz);
    lin8(v->w2i, dx, dy, dz, &dix, &diy, &diz);
    box_span8(oix, oiy, oiz, dix, diy, diz, grid_of(v), &t0, &t1);
    int8 hit = t0 < t1 && (point ? t1 > 0.0f : (int8)(-1));
    t0 = select(0.0f, point ? fmax(t0, 0.0f) : t0, hit);  // finite where missed
    t1 = select(0.0f, t1, hit);
    float8 T = exit_transmittance8(v, tgrid, rho, oix, oiy, oiz, dix, diy, diz, t0, t1);
    __global float *row = gmap + (face * gres.y + j) * gres.x;
    for (int l = 0; l < 8 && i0 + l < gres.x; ++l)
        if (hit[l]) row[i0 + l] = multiply ? row[i0 + l] * T[l] : T[l];
}

// Boxes that share volume cannot be swept one after another (render/sweep.py,
// sweep_groups): each member of such a group is swept with its own extinction only, then
// every voxel takes each other member's transmittance at the point of its light ray
// clamped to that member's span along the ray: 1 before it, the voxel's own point inside
// it, its exit beyond it. Optical depths add along a ray, so this is exact up to the
// lookup's interpolation, whatever the boxes' resolutions, rotations and order.
// Member vi's transmittance grid tgrid times member ci's (its own grid `own`, voxel (0, 0,
// 0) at 0) on each voxel's light ray, in place, over the listed bricks of vi (those with
// density that ci can shadow: render/sweep.py): bricks[get_global_id(1) / 8] = (bz nby + by)
// nbx + bx, its row (y, z) = (get_global_id(0), get_global_id(1) % 8) in it, the row's 8
// voxels one work-item's (by hand: gathers keep PoCL from vectorising across work-items).
__kernel void sweep_partner(__global const Volume *vols, int vi, int ci, __global const float *own,
                            __global const float *rho, __global float *tgrid, float4 lpos,
                            __global const int *restrict bricks) {
    __global const Volume *v = vols + vi, *c = vols + ci;
    int b = bricks[get_global_id(1) / OCC_BRICK], nbx = v->occ[0], nby = v->occ[1];
    int nx = v->dims[0], x0 = (b % nbx) * OCC_BRICK;
    int y = ((b / nbx) % nby) * OCC_BRICK + get_global_id(0), z = (b / (nbx * nby)) * OCC_BRICK + get_global_id(1) % OCC_BRICK;
    if (y >= v->dims[1] || z >= v->dims[2]) return;  // a brick cut short by the grid's edge
    Grid g = grid_of(c);
    g.off = 0;
    float8 px = (float8)(0.0f, 1.0f, 2.0f, 3.0f, 4.0f, 5.0f, 6.0f, 7.0f) + (float)x0, wx, wy, wz, xx, xy, xz;
    affine8(v->i2w, px, (float8)y, (float8)z, &wx, &wy, &wz);
    affine8(c->w2i, wx, wy, wz, &xx, &xy, &xz);  // in c's index space
    int point = lpos.w != 0.0f;
    // the ray o + t d: x at t = tx; a point light's starts at t = 0 (the light)
    vec3 li = affine(c->w2i, vxyz(lpos)), dl = lin3(c->w2i, vxyz(lpos));
    float8 ox = point ? (float8)li.x : xx, oy = point ? (float8)li.y : xy, oz = point ? (float8)li.z : xz;
    float8 dx = point ? xx - li.x : (float8)dl.x, dy = point ? xy - li.y : (float8)dl.y,
           dz = point ? xz - li.z : (float8)dl.z;
    float tx = point ? 1.0f : 0.0f, t_start = point ? 0.0f : -INFINITY;
    float8 enter, leave;
    box_span8(ox, oy, oz, dx, dy, dz, g, &enter, &leave);
    int8 crossed = fmax(enter, t_start) < fmin(leave, tx);  // the ray meets c before x
    int8 beyond = crossed && leave < tx;                   // x past c: c's exit
    float8 inside = sample_grid8(own, xx, xy, xz, g);
    float8 past = exit_transmittance8(c, own, rho, ox, oy, oz, dx, dy, dz, select(0.0f, fmax(enter, t_start), beyond),
                                      select(0.0f, leave, beyond));
    float8 T = select(1.0f, select(inside, past, beyond), crossed);
    __global float *row = tgrid + (z * v->dims[1] + y) * nx + x0;
    if (x0 + 8 <= nx) {
        vstore8(vload8(0, row) * T, 0, row);
    } else {
        for (int l = 0; l < nx - x0; ++l) row[l] *= T[l];
    }
}

// dst = src times the global buffer's transmittance at every voxel of volume vi (a group
// member's own transmittance and the shadow of the boxes swept before its group).
__kernel void sweep_global_shadow(__global const Volume *vols, int vi, __global const float *src,
                                  __global float *dst, float4 lpos, __global const float *gmap, float4 gorigin,
                                  float4 geu, float4 gev, int4 gres) {
    __global const Volume *v = vols + vi;
    vec3 p;
    int i = grid_voxel(v, &p);
    dst[i] = src[i] * gmap_read(gmap, lpos, gorigin, geu, gev, gres, affine(v->i2w, p));
}
