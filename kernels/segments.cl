// Segment splat, gather form: a bolt's segments into one grid's emission channel (the
// profile: render/segments.py, segments.h). Binning as the metaball splat's (bins.h):
// each segment's box of bricks from its voxel span (segments_count), then the shared
// offsets, scan and fill; one work-item owns a brick, accumulates its rows of r, g, b
// privately while looping over its list, visiting in each row of a segment's span only
// the voxels inside its support's cylinder (segment_row: a glow's cylinder fills a small
// part of its box), in the one or two 8-voxel windows of the row they lie in, and writes
// every voxel once (the same floats added in the same order every run), marking the
// occupancy as it goes.
// BRICK_Y, BRICK_Z : -D from render/segments.py (they size the private arrays).
#include "bins.h"
#include "segments.h"

// Chunk g of `chunk` consecutive segments, one work-item each: segment i's brick box (as
// FOR_BRICKS) from its voxel span (spans[8 i ..] = lo x, y, z, 0, hi x, y, z, 0, clipped to
// the grid: render/segments.py, voxel_ranges) into boxes, and hist[g * bricks + b] += 1 for
// every brick b of it (hist zeroed by the host; no atomics, as splat_count's).
__kernel void segments_count(__global const int *spans, int n, int chunk, int4 nb, __global int *boxes,
                             __global int *hist) {
    int g = get_global_id(0);
    __global int *h = hist + (size_t)g * nb.x * nb.y * nb.z;
    for (int i = g * chunk; i < min(n, (g + 1) * chunk); ++i) {
        int8 s = vload8(i, spans);
        int8 box = brick_box(s.s012, s.s456);
        vstore8(box, i, boxes);
#define COUNT(b) ++h[b]
        FOR_BRICKS(box, nb, COUNT)
#undef COUNT
    }
}

// grid: output, the r, g, b grids of nx*ny*nz floats each (x fastest) from float index
// `offset` on. records, spans: per segment (segments.h; voxel spans as segments_count's).
// voxel: world size of a voxel along x, y, z. dims: nx, ny, nz. nbricks: bricks along x,
// y. occ, occ_offset, nocc, zeros, zeros_known: as splat_metaballs' (splat.cl): the
// occupancy of every voxel where some channel is > 0, and the bricks left all zeros.
__kernel void segments_splat(__global float *grid, int offset, __global const float16 *records,
                             __global const int8 *spans, __global const int *brick_start,
                             __global const int *brick_items, float4 voxel, int4 dims, int2 nbricks,
                             __global uchar *occ, int occ_offset, int4 nocc, __global uchar *zeros, int zeros_known) {
    int bx = get_global_id(0), by = get_global_id(1), bz = get_global_id(2);
    int b = (bz * nbricks.y + by) * nbricks.x + bx;
    int x0 = bx * ROW, y0 = by * BRICK_Y, z0 = bz * BRICK_Z;
    int y1 = min(y0 + BRICK_Y, dims.y) - 1, z1 = min(z0 + BRICK_Z, dims.z) - 1;
    int begin = brick_start[b], end = brick_start[b + 1];
    bool empty = begin == end;
    if (empty && zeros_known && zeros[b])
        return;
    zeros[b] = empty;
    float acc[3][ROWS * ROW];
    for (int r = 0; r < ROWS; ++r)
        for (int c = 0; c < 3; ++c)
            vstore16(0.0f, r, acc[c]);
    for (int k = begin; k < end; ++k) {
        int i = brick_items[k];
        float16 p = records[i];
        int8 span = spans[i];
        int3 lo = max(span.s012, (int3)(x0, y0, z0)), hi = min(span.s456, (int3)(x0 + ROW - 1, y1, z1));
        float rs = segment_support(p);
        for (int z = lo.z; z <= hi.z; ++z) {
            float dz = z * voxel.z - p.s2;
            for (int y = lo.y; y <= hi.y; ++y) {
                float dy = y * voxel.y - p.s1;
                // the voxels of the row inside the support's cylinder, and of this brick
                float2 t = clamp(segment_row(p, dy, dz, rs, x0 * voxel.x - p.s0, voxel.x), -1.0f, (float)ROW);
                int xa = max(ceil_int(t.x), lo.x - x0), xc = min(floor_int(t.y), hi.x - x0);
                if (xa > xc)
                    continue;
                // the one window [o, o + 8) of the row holding them, or the row's two
                int o = min(xa, ROW - 8), windows = xc - o < 8 ? 1 : 2;
                if (windows == 2)
                    o = 0;
                int at = ((z - z0) * BRICK_Y + (y - y0)) * ROW + o;
                for (int w = 0; w < windows; ++w) {
                    float8 dx = (LANES.lo + (float)(x0 + o + 8 * w)) * voxel.x - p.s0;
                    float8 f = segment_profile8(p, dx, dy, dz);
                    vstore8(vload8(w, acc[0] + at) + p.sd * f, w, acc[0] + at);
                    vstore8(vload8(w, acc[1] + at) + p.se * f, w, acc[1] + at);
                    vstore8(vload8(w, acc[2] + at) + p.sf * f, w, acc[2] + at);
                }
            }
        }
    }
    // the rows written, and the occupancy they reach (bins.h)
    size_t n = (size_t)dims.x * dims.y * dims.z;
    WRITE_BRICK_ROWS(
        float16 r = vload16(row, acc[0]), g = vload16(row, acc[1]), bl = vload16(row, acc[2]);
        store_row(grid + offset + at, r, dims.x - x0);
        store_row(grid + offset + at + n, g, dims.x - x0);
        store_row(grid + offset + at + 2 * n, bl, dims.x - x0);
        mark = fmax(fmax(r, g), bl);
    )
}

// A bolt straight into the image (render/segments.py, SegmentImage): per pixel, the sum
// over the records near it of their profile's integral along the pixel's eye ray, added to
// the background (eq. 12; alpha 0). One work-item per tile of 8 x IMAGE_ROWS pixels,
// row after row of 8 pixels, looping over its list of records (binned on the host): the 8
// pixels find their spans, then each pixel in one integrates along its ray.
// records: world coordinates (the start a, axis e: SegmentSplat.records). tile_start (tiles
// + 1), tile_items: the records of each tile, tiles x fastest. origin, d00, ddx, ddy: the
// camera (Camera.raster). coarse: where `scale` > 0, an image of (coarse_h, coarse_w, 4)
// whose pixel (i, j) is centred at this one's continuous pixel coordinates ((i - 1/2) scale,
// (j - 1/2) scale) (the glows, drawn by this kernel at fewer pixels: segments.py,
// glow_grid), read bilinearly and added; coarse_start: its tiles' tile_start (a tile
// without records is zeros, and is not read). rgba: (height, width, 4) premultiplied RGBA.
// Over a cloud (under_w > 0): under, (under_h, under_w, 4), the cloud composited at the
// camera's pixels, whose pixel (x, y) this image's continuous pixel coordinate (px, py)
// reads at (map.x px + map.y, map.x py + map.y) (bilinearly): the bolt's emission is dimmed
// by the transmittance from the eye (EyeView: vols, the count absorbers and their grids
// t_grids; segments.h), and with `over` added to what rgba holds there (the cloud, in
// place: under may be rgba itself) instead of to the background. Row after row (one
// EyeView live at a time), each row's eye rays made once for all its records.
#define IMAGE_ROWS 8
__kernel void segments_image(__global const float16 *records, __global const int *tile_start,
                             __global const int *tile_items, float4 origin, float4 d00, float4 ddx, float4 ddy,
                             int width, int height, float4 background, __global const float4 *coarse,
                             __global const int *coarse_start, int coarse_w, int coarse_h, float scale,
                             __global const Volume *vols, __global const int2 *absorbers, int count,
                             __global const float *t_grids, __global const float *under, int under_w, int under_h,
                             float2 map, int over, __global float *rgba) {
    int tx = get_global_id(0), ty = get_global_id(1), t = ty * get_global_size(0) + tx;
    int x0 = 8 * tx, y0 = IMAGE_ROWS * ty;
    float8 px = LANES.lo + (x0 + 0.5f);
    int seen = under_w > 0;
    // the glows' taps under this tile (tap8: clamped by operators), and whether a tile of
    // the glows' image under them holds a record
    union { int8 v; int s[8]; } iu, iv;
    union { float8 v; float s[8]; } fu, fv;
    int du = coarse_w > 1 ? 1 : 0, dv = coarse_h > 1 ? coarse_w : 0, glows = 0;
    if (scale > 0.0f) {
        iu.v = tap8(px / scale + 0.5f, coarse_w, &fu.v);
        iv.v = tap8((LANES.lo + (y0 + 0.5f)) / scale + 0.5f, coarse_h, &fv.v);
        int ctx = (coarse_w + 7) / 8, u1 = min(iu.s[7] + du, coarse_w - 1) / 8, v1 = min(iv.s[7] + 1, coarse_h - 1) / IMAGE_ROWS;
        for (int cy = iv.s[0] / IMAGE_ROWS; cy <= v1; ++cy)
            for (int cx = iu.s[0] / 8; cx <= u1; ++cx)
                glows |= coarse_start[cy * ctx + cx + 1] > coarse_start[cy * ctx + cx];
    }
    for (int row = 0; row < IMAGE_ROWS && y0 + row < height; ++row) {
        float py = y0 + row + 0.5f;
        float8 dx = d00.x + px * ddx.x + py * ddy.x, dy = d00.y + px * ddx.y + py * ddy.y,
               dz = d00.z + px * ddx.z + py * ddy.z;
        float8 n = 1.0f / sqrt8(dx * dx + dy * dy + dz * dz);
        dx *= n; dy *= n; dz *= n;
        EyeView view;
        int viewed = 0;
        float8 acc[3] = {0.0f, 0.0f, 0.0f};
        for (int k = tile_start[t]; k < tile_start[t + 1]; ++k) {
            float16 r = records[tile_items[k]];
            float h = 0.5f * r.s3;
            float mx = r.s0 + h * r.s4 - origin.x, my = r.s1 + h * r.s5 - origin.y, mz = r.s2 + h * r.s6 - origin.z;
            // the point of each ray nearest the midpoint, from the midpoint
            float8 tm = mx * dx + my * dy + mz * dz;
            float8 qx = tm * dx - mx, qy = tm * dy - my, qz = tm * dz - mz;
            float8 tau0, tau1, A, B, C, T = 1.0f;
            segment_span8(r, qx, qy, qz, dx, dy, dz, -tm, &tau0, &tau1, &A, &B, &C);
            if (!any8(tau0 < tau1))
                continue;
            if (seen && !viewed) {
                // over a cloud, once a row meets a record: the rays through its boxes, and its
                // 1 - alpha at the pixels (operators, not builtins: PyPI's PoCL calls those)
                float wy, alpha[8];
                int j = tap(map.x * py + map.y, under_h, &wy), sy = under_h > 1 ? under_w : 0, sx = under_w > 1 ? 1 : 0;
                for (int i = 0; i < 8; ++i) {
                    float wx;
                    __global const float *a = under + 4 * (j * under_w + tap(map.x * (x0 + i + 0.5f) + map.y, under_w, &wx)) + 3;
                    alpha[i] = lerp(lerp(a[0], a[4 * sx], wx), lerp(a[4 * sy], a[4 * (sy + sx)], wx), wy);
                }
                eye_view8(&view, vols, absorbers, count, t_grids, origin, dx, dy, dz, 1.0f - vload8(0, alpha));
                viewed = 1;
            }
            // node by node only where the span reaches into a box short of its far side
            int varies = seen && eye_varies8(&view, tm + tau0, tm + tau1, &T);
            float8 w = T * segment_line_integral8(r, qx, qy, qz, dx, dy, dz, tau0, tau1, A, B, C,
                                                  varies ? &view : 0, tm);
            acc[0] += w * r.sd;
            acc[1] += w * r.se;
            acc[2] += w * r.sf;
        }
        union { float8 v; float s[8]; } o[3];
        float4 base = over ? 0.0f : background;
        o[0].v = acc[0] + base.x;
        o[1].v = acc[1] + base.y;
        o[2].v = acc[2] + base.z;
        __global float4 *dst = (__global float4 *)rgba + (size_t)(y0 + row) * width + x0;
        int m = min(8, width - x0);
        if (glows) {
            __global const float4 *c0 = coarse + iv.s[row] * coarse_w, *c1 = c0 + dv;
            float4 f = fv.s[row];
            for (int i = 0; i < m; ++i) {
                int u = iu.s[i];
                float4 e = fu.s[i];
                float4 c = (float4)(o[0].s[i], o[1].s[i], o[2].s[i], 0.0f)
                           + lerp4(lerp4(c0[u], c0[u + du], e), lerp4(c1[u], c1[u + du], e), f);
                dst[i] = over ? c + dst[i] : c;
            }
        } else {
            for (int i = 0; i < m; ++i) {
                float4 c = (float4)(o[0].s[i], o[1].s[i], o[2].s[i], 0.0f);
                dst[i] = over ? c + dst[i] : c;
            }
        }
    }
}
