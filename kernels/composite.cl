// Front-to-back compositing of the shaded voxels toward the camera (the paper's Z-sorted
// blending, done as "under" with early termination), then the warp to the output image.
// Every volume a ray crosses is sampled at each step, so overlapping boxes sum their
// extinction and source exactly and the result does not depend on volume order.
#include "march.h"
#include "shade.h"

// Lane l's record (radiance r, g, b per unit extinction, density) trilinear at Corners8 c.
#define LANE_TRI(l)                                                                                       \
    mix(mix(mix(vload4(c.b.s##l, shaded), vload4(c.b.s##l + c.sx, shaded), c.fx.s##l),                  \
            mix(vload4(c.b.s##l + c.sy, shaded), vload4(c.b.s##l + c.sy + c.sx, shaded), c.fx.s##l),     \
            c.fy.s##l),                                                                                 \
        mix(mix(vload4(c.b.s##l + c.sz, shaded), vload4(c.b.s##l + c.sz + c.sx, shaded), c.fx.s##l),     \
            mix(vload4(c.b.s##l + c.sz + c.sy, shaded), vload4(c.b.s##l + c.sz + c.sy + c.sx, shaded),   \
                c.fx.s##l), c.fy.s##l), c.fz.s##l)

// The 8 lanes' records lane(0) .. lane(7) (float4: radiance r, g, b per unit extinction,
// density) as a float8 per channel
#define SPLIT_RECORDS(lane, r, g, b, rho)                                                                  \
    {                                                                                                     \
        float4 r0 = lane(0), r1 = lane(1), r2 = lane(2), r3 = lane(3);                                    \
        float4 r4 = lane(4), r5 = lane(5), r6 = lane(6), r7 = lane(7);                                    \
        r = (float8)(r0.x, r1.x, r2.x, r3.x, r4.x, r5.x, r6.x, r7.x);                                     \
        g = (float8)(r0.y, r1.y, r2.y, r3.y, r4.y, r5.y, r6.y, r7.y);                                     \
        b = (float8)(r0.z, r1.z, r2.z, r3.z, r4.z, r5.z, r6.z, r7.z);                                     \
        rho = (float8)(r0.w, r1.w, r2.w, r3.w, r4.w, r5.w, r6.w, r7.w);                                   \
    }

// The records (radiance r, g, b per unit extinction, density; float4 per voxel) summed
// over cubic taps t (common.h, FOR_TAPS8), each clamped at 0 (as sample_taps8).
INLINE void records_taps8(__global const float *shaded, const Taps8 *t, int outer, float8 *r, float8 *g, float8 *b,
                          float8 *rho) {
    float8 sr = 0.0f, sg = 0.0f, sb = 0.0f, sw = 0.0f;
#define RECORD_LANE(l)                                                                                    \
    {                                                                                                     \
        float4 x = vload4(index.s##l, shaded);                                                            \
        sr.s##l += weight.s##l * x.x;                                                                     \
        sg.s##l += weight.s##l * x.y;                                                                     \
        sb.s##l += weight.s##l * x.z;                                                                     \
        sw.s##l += weight.s##l * x.w;                                                                     \
    }
    FOR_TAPS8(t, outer, RECORD_LANE(0) RECORD_LANE(1) RECORD_LANE(2) RECORD_LANE(3)
              RECORD_LANE(4) RECORD_LANE(5) RECORD_LANE(6) RECORD_LANE(7))
#undef RECORD_LANE
    *r = sr > 0.0f ? sr : 0.0f;
    *g = sg > 0.0f ? sg : 0.0f;
    *b = sb > 0.0f ? sb : 0.0f;
    *rho = sw > 0.0f ? sw : 0.0f;
}

// Composite at (w, h) samples spread over the output's (out_w, out_h) pixels: 8 samples
// of a row per work-item, their eye rays marched in step (explicit float8: a ray march
// per work-item runs scalar on PoCL). Each ray integrates L = sum T * source * w(segment)
// over its own samples (ray_span), with the exact weight of a homogeneous segment, stops
// below min_t, then takes the background behind; lanes outside their span or stopped
// only mask their samples.
__kernel void composite(__global const Volume *vols, int nvol, __global const uchar *occ,
                        __global const float *shaded, __global const float *grids,
                        __global const float4 *tables,
                        float4 cam0, float4 cam1, float4 cam2, float4 cam3,
                        int w, int h, int out_w, int out_h, float step, float min_t,
                        float4 background, __global float4 *image, __global float4 *aov) {
    int x0 = 8 * get_global_id(0), y = get_global_id(1);
    vec3 o = vxyz(cam0);
    float px[8], py[8];
    for (int l = 0; l < 8; ++l) {
        px[l] = (min(x0 + l, w - 1) + 0.5f) * ((float)out_w / w);
        py[l] = (y + 0.5f) * ((float)out_h / h);
    }
    Packet k = packet(vols, nvol, occ, o, cam1, cam2, cam3, px, py, min(w - x0, 8), step);
    Gathered got = nothing_gathered();
    for (int s = k.first; s < k.last; ++s) {
        PacketSample q = packet_sample(&k, o, s, got.T, min_t);
        if (q.go < 0) break;
        if (q.go == 0) continue;
        // scattered and emitted rgb, extinction
        float8 ar = 0.0f, ag = 0.0f, ab = 0.0f, jr = 0.0f, jg = 0.0f, jb = 0.0f, ae = 0.0f;
        for (int i = 0; i < nvol; ++i) {
            __global const Volume *v = vols + i;
            float8 qx, qy, qz;
            affine8(v->w2i, q.x, q.y, q.z, &qx, &qy, &qz);
            Grid g = grid_of(v);
            int8 in = q.live && inside_box8(qx, qy, qz, g);
            if (!any(in)) continue;
            float8 rho = 0.0f;
            if (reads_records(v)) {  // else emission alone (a bolt's): nothing the records hold counts
                // scattered radiance per extinction and density, each interpolated: their
                // product stays right where a voxel is optically thick
                float8 sr, sg, sb;
                if (v->filter == FILTER_CATMULL_ROM) {
                    Taps8 t;
                    cubic_taps8(qx, qy, qz, g, &t);
                    records_taps8(shaded, &t, 4, &sr, &sg, &sb, &rho);
                } else {
                    Corners8 c = corners8(qx, qy, qz, g);
                    SPLIT_RECORDS(LANE_TRI, sr, sg, sb, rho)
                }
                rho = select((float8)0.0f, rho, in);
                float8 kx = v->sigma_t * rho;
                ar += kx * sr;
                ag += kx * sg;
                ab += kx * sb;
            }
            if (emits(v)) {
                float8 er, eg, eb;
                volume_emission8(v, tables, grids, qx, qy, qz, rho, &er, &eg, &eb);
                jr += select((float8)0.0f, er, in);
                jg += select((float8)0.0f, eg, in);
                jb += select((float8)0.0f, eb, in);
            }
            ae += eye_extinction(v, 1.0f) * rho;  // linear in density
        }
        packet_composite(&k, q.live, s, ae, ar, ag, ab, jr, jg, jb, &got);
    }
    store_gathered(image, aov, y * w + x0, min(w - x0, 8), &got, background);
}

// Occupancy of volume vi: brick (bx, by, bz) is set when any voxel a sample in it can read
// (the brick grown by one voxel on every side) has density > 0. Three passes, each the
// maximum of 10 taps along one axis (x, then y, then z); the y and z passes loop-free, so
// PoCL vectorises them (one work-item per brick with three nested loops ran scalar).
// Taps beyond the grid are clamped to its edge, which leaves a maximum unchanged.
#define MAX10(T) max(max(max(max(T(-1), T(0)), max(T(1), T(2))), max(max(T(3), T(4)), max(T(5), T(6)))), \
                     max(T(7), T(8)))

// Whether a brick of a row holds a value above `above`: its 8 voxels a and its outer taps,
// the voxel before it and the one after it.
INLINE uchar brick_density(float8 a, float before, float after, float above) {
    float4 b = fmax(a.lo, a.hi);
    float2 c = fmax(b.lo, b.hi);
    return fmax(fmax(c.x, c.y), fmax(before, after)) > above;
}

// One channel of volume vi (the grid at float `at` of the channel buffer, nz, ny, nx)
// -> mx (nz, ny, nbx), 1 where the row's 10 taps hold a value above `above` (the channel's
// threshold: render/composite.py, occupancy_channels), with `add` or-ed into what mx holds
// (the volume's other channels); bytes: the y and z passes read a quarter of what floats
// would; global size (ny, nz). A work-item walks a row a brick (one float8) at a time, each
// brick's outer taps from its neighbours' vectors, and stores 4 bricks' bytes at once (one
// work-item per brick read at half the memory's speed: docs/pocl-notes.md).
__kernel void occupancy_x(__global const Volume *vols, int vi, __global const float *restrict rho, int at,
                          float above, int add, __global uchar *restrict mx) {
    __global const Volume *v = vols + vi;
    int y = get_global_id(0), z = get_global_id(1), nx = v->dims[0];
    int nbx = (nx + OCC_BRICK - 1) >> OCC_SHIFT, full = nx >> OCC_SHIFT;
    __global const float *r = rho + at + (z * v->dims[1] + y) * nx;
    __global uchar *o = mx + (z * v->dims[1] + y) * nbx;
    float last = r[0];  // the tap before a brick: clamped to voxel 0 before the first
    int bx = 0;
    if (full > 0) {
        float8 a = vload8(0, r);
        for (; bx + 4 < full; bx += 4) {
            float8 n0 = vload8(bx + 1, r), n1 = vload8(bx + 2, r), n2 = vload8(bx + 3, r), n3 = vload8(bx + 4, r);
            uchar4 m = (uchar4)(brick_density(a, last, n0.s0, above), brick_density(n0, a.s7, n1.s0, above),
                                brick_density(n1, n0.s7, n2.s0, above), brick_density(n2, n1.s7, n3.s0, above));
            vstore4(add ? m | vload4(0, o + bx) : m, 0, o + bx);
            last = n2.s7;
            a = n3;
        }
        for (; bx + 1 < full; ++bx) {
            float8 n = vload8(bx + 1, r);
            o[bx] = brick_density(a, last, n.s0, above) | (add ? o[bx] : 0);
            last = a.s7;
            a = n;
        }
        // the row's last whole brick: its next tap is the partial brick's first, or clamped
        o[bx] = brick_density(a, last, full < nbx ? r[OCC_BRICK * full] : a.s7, above) | (add ? o[bx] : 0);
        last = a.s7;
    }
    if (full < nbx) {  // a brick cut short by the grid's edge: its taps from `last` to the end
        float m = last;
        for (int x = OCC_BRICK * full; x < nx; ++x)
            m = fmax(m, r[x]);
        o[full] = (m > above) | (add ? o[full] : 0);
    }
}

// mx (nz, ny, nbx) -> mxy (nz, nby, nbx); global size (nbx, nby, nz)
__kernel void occupancy_y(__global const Volume *vols, int vi, __global const uchar *restrict mx,
                          __global uchar *restrict mxy) {
    __global const Volume *v = vols + vi;
    int bx = get_global_id(0), by = get_global_id(1), z = get_global_id(2);
    int nbx = get_global_size(0), nby = get_global_size(1), ny = v->dims[1];
#define TY(k) mx[(z * ny + clamp(OCC_BRICK * by + (k), 0, ny - 1)) * nbx + bx]
    mxy[(z * nby + by) * nbx + bx] = MAX10(TY);
}

// mxy (nz, nby, nbx) -> occ of volume vi, one byte per brick; global size (nbx, nby, nbz)
__kernel void occupancy_z(__global const Volume *vols, int vi, __global const uchar *restrict mxy,
                          __global uchar *restrict occ) {
    __global const Volume *v = vols + vi;
    int bx = get_global_id(0), by = get_global_id(1), bz = get_global_id(2);
    int nbx = get_global_size(0), nby = get_global_size(1), nz = v->dims[2];
#define TZ(k) mxy[(clamp(OCC_BRICK * bz + (k), 0, nz - 1) * nby + by) * nbx + bx]
    occ[v->occ_offset + (bz * nby + by) * nbx + bx] = MAX10(TZ);
}

// Warp the (w, h) composite to (out_w, out_h) pixels: both sample the same camera, so the
// map is a scale; bilinear between the composite's sample centres. 8 output pixels of a
// row per work-item, their taps found as float8 (one pixel a work-item: 3 times slower at
// 1600x1200); lanes past the row's end write nothing. With AOVS also the composite's AOV
// records (aov_src, two float4 a pixel: kernels/march.h, store_gathered) into aov, the
// depth from the nearest sample (depth is not blended across a silhouette).
__kernel void warp(__global const float4 *src, int w, int h, __global float4 *dst, int out_w, int out_h,
                   __global const float4 *aov_src, __global float4 *aov) {
    int x0 = 8 * get_global_id(0), y = get_global_id(1);
    float8 u = ((float8)(0.5f, 1.5f, 2.5f, 3.5f, 4.5f, 5.5f, 6.5f, 7.5f) + (float)x0) * ((float)w / out_w) - 0.5f;
    float v = clamp((y + 0.5f) * ((float)h / out_h) - 0.5f, 0.0f, (float)(h - 1));
    u = clamp(u, 0.0f, (float)(w - 1));
    float8 u0 = fmin(floor(u), fmax((float)(w - 2), 0.0f)), fu = u - u0;
    float v0 = fmin(floor(v), fmax((float)(h - 2), 0.0f)), fv = v - v0;
    int8 i = (int)v0 * w + convert_int8(u0);
    int sx = w > 1 ? 1 : 0, sy = h > 1 ? w : 0;
#define BILINEAR(m, i, sx, sy, l) mix(mix(m[i], m[(i) + (sx)], fu.s##l), mix(m[(i) + (sy)], m[(i) + (sy) + (sx)], fu.s##l), fv)
    // AOV records 2 i and 2 i + 1: a pixel's neighbours are 2 sx, 2 sy records on
#define WARP_PIXEL(l)                                                                                  \
    if (x0 + l < out_w) {                                                                              \
        int o = y * out_w + x0 + l;                                                                    \
        dst[o] = BILINEAR(src, i.s##l, sx, sy, l);                                                     \
        if (AOVS) {                                                                                    \
            aov[2 * o] = BILINEAR(aov_src, 2 * i.s##l, 2 * sx, 2 * sy, l);                             \
            float4 e = BILINEAR(aov_src, 2 * i.s##l + 1, 2 * sx, 2 * sy, l);                           \
            e.w = aov_src[2 * i.s##l + 1 + (fu.s##l > 0.5f ? 2 * sx : 0) + (fv > 0.5f ? 2 * sy : 0)].w;   \
            aov[2 * o + 1] = e;                                                                        \
        }                                                                                              \
    }
    WARP_PIXEL(0) WARP_PIXEL(1) WARP_PIXEL(2) WARP_PIXEL(3) WARP_PIXEL(4) WARP_PIXEL(5) WARP_PIXEL(6) WARP_PIXEL(7)
#undef WARP_PIXEL
#undef BILINEAR
}

// Shear-warp compositing of one volume (Lacroute and Levoy 1994), object order like the
// light sweep. Eye rays are fixed by their point on the base plane (the box face nearest
// the eye, across the principal axis): the intermediate image's pixel (i, k) is the ray
// through base point (u0 + i du, v0 + k dv). The volume is cut into planes across the
// principal axis, front to back, PLANES_PER_LAUNCH planes a launch; on plane j that ray is
// at in-plane point (Au + Bu i, Av + Bv k) (the perspective scales each plane about the eye), where it
// takes the grid (bilinear in the slice; `tri`: also between two slices, for planes that
// are not at voxel centres; the cubic filter: bicubic, `tri` 4 slices: plane_taps8) and
// composites under what is in front, as the ray compositor (composite) does.
// Per plane, from tables the host fills once per frame (render/composite.py,
// slice_plan): itab[8j..] = (voxel index of slice k_lo's (0, 0), step to slice k_lo + 1,
// k_lo, 0, the steps to slices k_lo - 1, k_lo, k_lo + 1, k_lo + 2 clamped to the grid);
// ftab[8j..] = (Au, Bu, Av, Bv, weight of slice k_lo + 1, distance from the eye per unit of the
// segment ds, 0, 0). layout = (in-plane
// voxel strides su, sv, sizes nu, nv). The ray's segment between planes has squared length
// (world units, the same on every plane) q0.x + q0.y i + q0.z k + q1.x i^2 + q1.y i k +
// q1.z k^2. acc: planes of n pixels, the intermediate image's radiance r, g, b and
// transmittance, updated in place (the host fills them with 0 and 1 first), then with
// `shade` the light per ray (composite_ray_light). A launch may cover only the rows that
// can meet density on its plane (a global offset).
//
// The grid: without `shade`, the sweep's shaded records (radiance r, g, b per unit
// extinction, density) per voxel; with `shade` (RenderSettings.shading "ray"), the
// transmittance toward the one directional light per voxel, the density coming from rho:
// along an eye ray the phase function is constant, so the light's irradiance times albedo
// times phase is found once per ray and each sample scatters ambient + that times T.
//
// Each work-item takes 8 neighbouring pixels of a row as float8: the taps are at positions
// that vary per pixel, and with 16 gathers LLVM's cost model leaves the kernel scalar if it
// is written per pixel.
#define SLICES_PARAMS __global const Volume *restrict vols, int vi, __global const float *restrict grid, \
        __global const float *restrict rho, __global float *restrict acc, int n,                       \
        __global const int *restrict itab, __global const float *restrict ftab, int4 layout,           \
        float4 q0, float4 q1, float min_t, float4 ambient, __global const uchar *restrict occ, int4 bstr,    \
        __global const float4 *restrict tables, float8 ms
#define SLICES_ARGS vols, vi, grid, rho, acc, n, itab, ftab, layout, q0, q1, min_t, ambient, occ, bstr, tables, ms
// With `shade` and multiple scattering (ms = (octaves, a, b, c, d, ...): shade.h), acc's planes from
// OCTAVE_PLANES on hold each ray's ratio of octave n's light to single scattering's, plane
// OCTAVE_PLANES + n - 1 (composite_ray_light).
#define OCTAVE_PLANES 11

// Lane l's record (radiance r, g, b per unit extinction, density) bilinear in the slice at
// float offset o from its lower taps: each tap one 16-byte load (faster than gathering the
// 4 channels of 8 lanes one float at a time); `tri`: also between two slices.
#define LANE_REC(l, o) mix(mix(vload4(0, grid + t.s##l + (o)), vload4(0, grid + t.s##l + (o) + tu), fu.s##l), \
                           mix(vload4(0, grid + t.s##l + (o) + tv), vload4(0, grid + t.s##l + (o) + tv + tu), fu.s##l), fv)
#define LANE_PLANE(l) (tri ? mix(LANE_REC(l, 0), LANE_REC(l, tz), fz) : LANE_REC(l, 0))
// The same for one float per voxel, 8 lanes at once (gathers).
#define TAPS8(m, o) mix(mix(GATHER8(m, t, o), GATHER8(m, t, (o) + tu), fu), \
                        mix(GATHER8(m, t, (o) + tv), GATHER8(m, t, (o) + tv + tu), fu), fv)
#define PLANE8(m) (tri ? mix(TAPS8(m, 0), TAPS8(m, tz), fz) : TAPS8(m, 0))

// The cubic taps (common.h, Taps8) of a plane's samples at in-slice points (pu, pv), its
// tables' row it = itab + 8 j: 4 x 4 in the slice (layout as composite_plane's); along the
// principal axis slice k_lo alone (weight 1) or, with `tri`, slices k_lo - 1 .. k_lo + 2 with
// the Catmull-Rom weights of fz, the plane's place between k_lo and k_lo + 1.
INLINE void plane_taps8(__global const int *it, int4 layout, float8 pu, float pv, float fz, int tri, Taps8 *t) {
    cubic_axis8(pu, layout.z, t->oc, t->wc);
    cubic_axis8((float8)(pv), layout.w, t->ob, t->wb);
    cubic_weights8((float8)(fz), t->wa, t->wa + 1, t->wa + 2, t->wa + 3);
    if (!tri) t->wa[0] = 1.0f;
    for (int k = 0; k < 4; ++k) {
        t->oa[k] = it[0] + (tri ? it[4 + k] : 0);
        t->ob[k] *= layout.y;
        t->oc[k] *= layout.x;
    }
}

// Plane j's samples of the 8 rays of row k, columns fi, composited under (L, T); with
// `shade`, C = the light per ray (irradiance times albedo times phase, r, g, b) and the
// octaves' ratios to it at `ratio`, planes `stride` floats apart; with `emit`, the medium's
// emission from its channels in rho_grid (the channel buffer).
INLINE void plane_sample(__global const Volume *v, __global const float *restrict grid,
                         __global const float *restrict rho_grid, __global const int *restrict itab,
                         __global const float *restrict ftab, int j, int4 layout, float8 fi, int k, float8 ds,
                         float min_t, int tri, int shade, int emit, float4 ambient, __global const uchar *restrict occ,
                         int4 bstr, __global const float4 *restrict tables, float8 Cr, float8 Cg, float8 Cb,
                         __global const float *ratio, int stride, float8 ms,
                         float8 *T, float8 *Lr, float8 *Lg, float8 *Lb, float8 *Er, float8 *Eg, float8 *Eb,
                         float8 *depth) {
    int nu = layout.z, nv = layout.w;
    float8 pu = ftab[8 * j] + ftab[8 * j + 1] * fi;
    float pv = ftab[8 * j + 2] + ftab[8 * j + 3] * k, fz = ftab[8 * j + 4];
    // a ray stops once its transmittance is below min_t, as in the ray compositor; where all 8
    // have, the plane is skipped
    float8 in = select((float8)(0.0f), (float8)(1.0f), pu >= -0.5f && pu <= nu - 0.5f && *T > min_t) *
                (float)(pv >= -0.5f && pv <= nv - 0.5f);
    float8 fu;
    float fv;
    int8 iu = tap8(pu, nu, &fu);
    int iv = tap(pv, nv, &fv);
    // all 8 stopped, or their taps only read density 0
    if (!any(*T > min_t) || !occupied_row(v, occ, bstr, itab[8 * j + 2], iu.s0, iu.s7, iv)) return;
    int c = shade ? 1 : 4;  // floats per voxel
    int8 t = c * (itab[8 * j] + iu * layout.x + iv * layout.y);
    int tu = nu > 1 ? c * layout.x : 0, tv = nv > 1 ? c * layout.y : 0, tz = c * itab[8 * j + 1];
    // the cubic filter: 4 x 4 taps in the slice; along the axis the slice itself where the
    // planes are at voxel centres, else the 4 slices around the plane (raytrace's tricubic)
    int cubic = v->filter == FILTER_CATMULL_ROM, outer = tri ? 4 : 1;
    Taps8 taps;
    if (cubic) plane_taps8(itab + 8 * j, layout, pu, pv, fz, tri, &taps);
    float8 sr, sg, sb, rho;
    if (shade) {
        vec3 a = ambient_scatter(v, ambient);
        float8 Tl = cubic ? sample_taps8(grid, &taps, outer) : PLANE8(grid), lit = Tl;
        rho = cubic ? sample_taps8(rho_grid, &taps, outer) : PLANE8(rho_grid);
        if (ms.s0 > 1.0f) lit += octave_buildup8(v->sigma_t * rho, ms.s4) * higher_octaves8(Tl, ratio, stride, ms);
        sr = a.x + Cr * lit;
        sg = a.y + Cg * lit;
        sb = a.z + Cb * lit;
    } else if (!reads_records(v)) {  // emission alone (a bolt's): nothing the records hold counts
        sr = sg = sb = rho = 0.0f;
    } else if (cubic) {
        records_taps8(grid, &taps, outer, &sr, &sg, &sb, &rho);
    } else {
        SPLIT_RECORDS(LANE_PLANE, sr, sg, sb, rho)
    }
    float8 jr = 0.0f, jg = 0.0f, jb = 0.0f;  // emitted radiance per world unit
    if (emit && cubic) {
        emission_taps8(v, tables, rho_grid, &taps, outer, &jr, &jg, &jb);
    } else if (emit) {
        // the channels at the density's taps (one float per voxel, from float index 0: the
        // slice compositor's one volume)
        int8 t1 = itab[8 * j] + iu * layout.x + iv * layout.y;
        int tu1 = nu > 1 ? layout.x : 0, tv1 = nv > 1 ? layout.y : 0, tz1 = itab[8 * j + 1];
        // (lerp8 is mix by operators: common.h)
#define CHANNEL8(o) (tri ? lerp8(TAPS1(o), TAPS1((o) + tz1), (float8)(fz)) : TAPS1(o))
#define TAPS1(o) lerp8(lerp8(GATHER8(rho_grid, t1, o), GATHER8(rho_grid, t1, (o) + tu1), fu), \
                       lerp8(GATHER8(rho_grid, t1, (o) + tv1), GATHER8(rho_grid, t1, (o) + tv1 + tu1), fu), (float8)(fv))
        if (v->emit_source == EMIT_TABLE) {
            // the table at each tap's voxel, then interpolated (medium.h): the taps as corners
            Corners8 c = {t1, tu1, tv1, tz1, fu, (float8)(fv), (float8)(fz)};
            grid_emission8(v, tables, rho_grid, c, rho, tri, &jr, &jg, &jb);
        } else {
            Channels8 ch = {rho, 0.0f, 0.0f, 0.0f, 0.0f};
            if (v->emit_source == EMIT_CHANNEL) {
                int nvox = v->dims[0] * v->dims[1] * v->dims[2];
                ch.r = CHANNEL8(v->emission - v->offset);
                ch.g = CHANNEL8(v->emission - v->offset + nvox);
                ch.b = CHANNEL8(v->emission - v->offset + 2 * nvox);
            }
            medium_emission8(v, tables, ch, &jr, &jg, &jb);
        }
#undef TAPS1
#undef CHANNEL8
    }
    float se = eye_extinction(v, 1.0f);  // linear in density
    float8 tau = in * se * rho * ds, tr = exp_neg8(tau);
    if (se > 0.0f) {
        // Scattering is the record's radiance per unit extinction, so the exact weight of a
        // homogeneous segment, T (1 - tr) / extinction, needs no division per sample;
        // emission per unit length has its own.
        float8 tw = *T * select(tau * (1.0f - 0.5f * tau), 1.0f - tr, tau > 1e-3f);  // no cancellation near 0
        *Lr += tw * sr;
        *Lg += tw * sg;
        *Lb += tw * sb;
        if (emit) {
            float8 te = *T * in * ds * segment_weight8(tau, tr);
            *Er += te * jr;
            *Eg += te * jg;
            *Eb += te * jb;
        }
    } else {  // no extinction along the ray ("add" media): weight ds
        float8 tw = *T * in * ds, kx = v->sigma_t * rho;
        *Lr += tw * kx * sr;
        *Lg += tw * kx * sg;
        *Lb += tw * kx * sb;
        *Er += tw * jr;
        *Eg += tw * jg;
        *Eb += tw * jb;
    }
    // flushed to 0 far below anything visible: denormals deep in a cloud slow every pixel
    float8 T1 = *T * tr;
    if (AOVS) {
        // the plane's segment starts half a step before it (ftab: its distance from the
        // eye per unit of ds); T falls as exp(-tau) along it and passes 0.5 ln(2 T) / tau in
        int8 passes = *T > 0.5f && T1 <= 0.5f;
        if (any(passes))
            *depth = select(*depth, ds * (ftab[8 * j + 5] - 0.5f + log2_pos8(2.0f * *T) / (LOG2E * tau)), passes);
    }
    *T = select(T1, (float8)(0.0f), T1 < 1e-20f);
}

// Planes j to j + PLANES_PER_LAUNCH - 1, j = PLANES_PER_LAUNCH get_global_id(2) (the host
// pads the tables with planes outside the box): the intermediate image is read and written
// once per PLANES_PER_LAUNCH planes (more planes a launch cover the union of more planes'
// rows: docs/pocl-notes.md). The launch's offset, not an argument, says which planes and
// rows, so the arguments are set once a frame.
#ifndef PLANES_PER_LAUNCH
#error "PLANES_PER_LAUNCH: -D from render/composite.py"
#endif
INLINE void composite_plane(SLICES_PARAMS, int tri, int shade, int emit) {
    __global const Volume *v = vols + vi;
    int i0 = 8 * get_global_id(0), k = get_global_id(1), w = 8 * get_global_size(0);
    int j = PLANES_PER_LAUNCH * get_global_id(2);
    float8 fi = (float8)(0.0f, 1.0f, 2.0f, 3.0f, 4.0f, 5.0f, 6.0f, 7.0f) + (float)i0;
    float fk = (float)k;
    float8 ds = sqrt(q0.x + fi * (q0.y + fi * q1.x + fk * q1.y) + fk * (q0.z + fk * q1.z));
    int p = k * w + i0;
    float8 Lr = vload8(0, acc + p), Lg = vload8(0, acc + p + n), Lb = vload8(0, acc + p + 2 * n);
    float8 T = vload8(0, acc + p + 3 * n), Cr = 0.0f, Cg = 0.0f, Cb = 0.0f;
    if (shade) {
        Cr = vload8(0, acc + p + 4 * n);
        Cg = vload8(0, acc + p + 5 * n);
        Cb = vload8(0, acc + p + 6 * n);
    }
    // emitted light: its own planes with AOVS (acc planes 7-9, the depth 10), else with the scattered
    float8 Er = 0.0f, Eg = 0.0f, Eb = 0.0f, depth = INFINITY;
    if (AOVS) {
        Er = vload8(0, acc + p + 7 * n);
        Eg = vload8(0, acc + p + 8 * n);
        Eb = vload8(0, acc + p + 9 * n);
        depth = vload8(0, acc + p + 10 * n);
    }
#pragma unroll
    for (int q = 0; q < PLANES_PER_LAUNCH; ++q)
        plane_sample(v, grid, rho, itab, ftab, j + q, layout, fi, k, ds, min_t, tri, shade, emit, ambient, occ,
                     bstr, tables, Cr, Cg, Cb, acc + p + OCTAVE_PLANES * n, n, ms, &T, &Lr, &Lg, &Lb, &Er, &Eg, &Eb,
                     &depth);
    if (AOVS) {
        vstore8(Er, 0, acc + p + 7 * n);
        vstore8(Eg, 0, acc + p + 8 * n);
        vstore8(Eb, 0, acc + p + 9 * n);
        vstore8(depth, 0, acc + p + 10 * n);
    } else if (emit) {
        Lr += Er;
        Lg += Eg;
        Lb += Eb;
    }
    vstore8(Lr, 0, acc + p);
    vstore8(Lg, 0, acc + p + n);
    vstore8(Lb, 0, acc + p + 2 * n);
    vstore8(T, 0, acc + p + 3 * n);
}

// by sampling (bilinear in a slice or trilinear), shading (the light per ray) and emission
#define PLANE_KERNEL(name, tri, shade, emit) \
    __kernel void name(SLICES_PARAMS) { composite_plane(SLICES_ARGS, tri, shade, emit); }
PLANE_KERNEL(composite_plane_bilinear, 0, 0, 0)
PLANE_KERNEL(composite_plane_trilinear, 1, 0, 0)
PLANE_KERNEL(composite_plane_bilinear_shade, 0, 1, 0)
PLANE_KERNEL(composite_plane_trilinear_shade, 1, 1, 0)
PLANE_KERNEL(composite_plane_bilinear_emit, 0, 0, 1)
PLANE_KERNEL(composite_plane_trilinear_emit, 1, 0, 1)
PLANE_KERNEL(composite_plane_bilinear_shade_emit, 0, 1, 1)
PLANE_KERNEL(composite_plane_trilinear_shade_emit, 1, 1, 1)

// The eye ray of intermediate pixel (i, k) (as composite_plane and warp_slices: from the
// eye through base point (u0 + i du, v0 + k dv), in index space eye = (e_u, e_v, e_a),
// texel = (u0, du, v0, dv), axes = (principal, u, v)) and the light it scatters toward the
// eye per unit extinction and transmittance: irradiance times albedo times the phase at
// the angle between the light (lpos: direction it travels, lpow: irradiance) and the
// ray's way back to the eye. Written to planes 4, 5, 6 of acc (n pixels, row length w);
// with multiple scattering (ms, shade.h) each octave n's a^n p(mu; g b^n) over that phase
// (from every volume's octave table octs) to plane OCTAVE_PLANES + n - 1 (a phase is never 0).
__kernel void composite_ray_light(__global const Volume *vols, int vi, __global float *acc, int n, int w,
                                  float4 eye, float4 texel, int4 axes, float base, float4 lpos, float4 lpow,
                                  float8 ms, __global const float *octs) {
    __global const Volume *v = vols + vi;
    int i = get_global_id(0), k = get_global_id(1);
    float du = texel.x + i * texel.y - eye.x, dv = texel.z + k * texel.w - eye.y, da = base - eye.z;
    vec3 to_eye = vmul(vnorm(lin3(v->i2w, compose(axes.x, da, du, dv))), -1.0f);
    float mu = vdot(vxyz(lpos), to_eye), c = phase_eval(v, mu);
    int p = k * w + i;
    acc[p + 4 * n] = c * v->albedo[0] * lpow.x;
    acc[p + 5 * n] = c * v->albedo[1] * lpow.y;
    acc[p + 6 * n] = c * v->albedo[2] * lpow.z;
    for (int o = 1; o < (int)ms.s0; ++o) {
        __global const float *row = octs + vi * OCTAVE_TABLE + (o - 1) * OCTAVE_ROW;
        acc[p + (OCTAVE_PLANES + o - 1) * n] = row[0] * octave_phase(row, mu, MAX_LOBES) / c;
    }
}

// The intermediate image's planes r, g, b, transmittance (n pixels each, in acc) as one
// float4 per pixel, so that each of the warp's taps is one 16-byte load (global size n).
// With AOVS also the emitted light and depth (acc planes 7-10) as a second float4 per pixel,
// after the n of rgbt.
__kernel void interleave_rgbt(__global const float *acc, int n, __global float4 *rgbt) {
    int i = get_global_id(0);
    rgbt[i] = (float4)(acc[i], acc[i + n], acc[i + 2 * n], acc[i + 3 * n]);
    if (AOVS) rgbt[n + i] = (float4)(acc[i + 7 * n], acc[i + 8 * n], acc[i + 9 * n], acc[i + 10 * n]);
}

// The warp of the shear-warp factorisation: output pixel (x, y)'s ray meets the base plane
// (coordinate `base` along principal axis axes.x, in-plane axes axes.y, axes.z) at a
// point whose intermediate pixel is read (bilinear; its outermost pixels are empty, so
// clamping there gives the background). eye = (e_u, e_v, e_a) in index space; texel =
// (u0, du, v0, dv) of the intermediate image (w, h), rgbt its pixels (interleave_rgbt).
// Rays that do not head for the base plane miss the box. 8 output pixels of a row per
// work-item (as composite_plane, for the gathers); lanes past the row's end write nothing.
#define PICK8(axis, x, y, z) ((axis) == 0 ? (x) : ((axis) == 1 ? (y) : (z)))
// (lerp4: mix by operators, common.h; with mix, vstore4 and clamp the warp took twice as long)
#define WARP_LANE(m, l)                                                                                   \
    lerp4(lerp4(m[i.s##l], m[i.s##l + sx], (float4)(fu.s##l)),                                            \
          lerp4(m[i.s##l + sy], m[i.s##l + sy + sx], (float4)(fu.s##l)), (float4)(fv.s##l))
// With AOVS, rgbt's second half (interleave_rgbt) is warped too, its depth from the nearest
// intermediate pixel (depth is not blended across a silhouette), into aov (render/settings.py,
// aov_layers), and the beauty gets the emitted light.
#define WARP_STORE(l)                                                                                     \
    if (x0 + l < out_w) {                                                                                 \
        int o = y * out_w + x0 + l;                                                                       \
        float4 p = hit.s##l ? WARP_LANE(rgbt, l) : (float4)(0.0f, 0.0f, 0.0f, 1.0f), e = 0.0f;            \
        if (AOVS) {                                                                                       \
            __global const float4 *ed = rgbt + w * h;                                                    \
            e = hit.s##l ? WARP_LANE(ed, l) : (float4)(0.0f, 0.0f, 0.0f, INFINITY);                       \
            if (hit.s##l) e.w = ed[i.s##l + (fu.s##l > 0.5f ? sx : 0) + (fv.s##l > 0.5f ? sy : 0)].w;    \
            aov[2 * o] = p;                                                                               \
            aov[2 * o + 1] = e;                                                                           \
        }                                                                                                 \
        dst[o] = (float4)(p.xyz + e.xyz + p.w * background.xyz, 1.0f - p.w);                              \
    }
__kernel void warp_slices(__global const Volume *vols, int vi, __global const float4 *rgbt, int w, int h,
                          float4 cam1, float4 cam2, float4 cam3, float4 eye, float4 texel, int4 axes,
                          float base, float4 background, __global float4 *dst, int out_w, __global float4 *aov) {
    __global const Volume *v = vols + vi;
    int x0 = 8 * get_global_id(0), y = get_global_id(1);
    float8 px = (float8)(0.5f, 1.5f, 2.5f, 3.5f, 4.5f, 5.5f, 6.5f, 7.5f) + (float)x0;
    float py = y + 0.5f;
    // the ray's direction, unnormalised (its scale drops out of the base-plane point)
    float8 wx = cam1.x + px * cam2.x + py * cam3.x, wy = cam1.y + px * cam2.y + py * cam3.y,
           wz = cam1.z + px * cam2.z + py * cam3.z;
    float8 dx, dy, dz;
    lin8(v->w2i, wx, wy, wz, &dx, &dy, &dz);
    float8 t = (base - eye.z) / PICK8(axes.x, dx, dy, dz);
    int8 hit = t > 0.0f && t < FLT_MAX;  // NaN and infinity: parallel to the base plane
    float8 u = select(0.0f, (eye.x + t * PICK8(axes.y, dx, dy, dz) - texel.x) / texel.y, hit);
    float8 q = select(0.0f, (eye.y + t * PICK8(axes.z, dx, dy, dz) - texel.z) / texel.w, hit);
    float8 fu, fv;
    int8 i = tap8(q, h, &fv) * w + tap8(u, w, &fu);
    int sx = w > 1 ? 1 : 0, sy = h > 1 ? w : 0;
    WARP_STORE(0); WARP_STORE(1); WARP_STORE(2); WARP_STORE(3);
    WARP_STORE(4); WARP_STORE(5); WARP_STORE(6); WARP_STORE(7);
}
