#pragma once
// Splatting primitives into a grid by gather, shared by the metaball splat (splat.cl) and
// the segment splat (segments.cl). The grid is cut into bricks of ROW x BRICK_Y x BRICK_Z
// voxels (BRICK_Y, BRICK_Z: -D from the owner). Binning: each primitive's box of bricks
// (brick_box) is counted into its bricks per chunk of primitives (the owner's count
// kernel, splat_offsets), a prefix sum gives each brick its list's start (splat_scan),
// and a fill writes the primitives into the lists, each list in primitive order
// (splat_fill): no atomics, and the same lists every run. Then one work-item owns one
// brick, accumulates its rows privately and writes each voxel once (store_row), marking
// the grid's occupancy as it goes (reach_row, reach_plane, store_reach).
#include "common.h"

#define ROW 16
#if ROW != 2 * OCC_BRICK || BRICK_Y % OCC_BRICK || BRICK_Z % OCC_BRICK
#error "a splat brick must be two occupancy bricks along x and whole ones along y and z"
#endif
#define OCC_Y (BRICK_Y / OCC_BRICK)  // occupancy bricks in a splat brick along y, z
#define OCC_Z (BRICK_Z / OCC_BRICK)
#define ROWS (BRICK_Y * BRICK_Z)
#define LANES ((float16)(0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15))

// A primitive's brick box, box = (first brick x, y, z, 0, bricks spanned x, y, z, 0) (int8,
// held privately: a box read from global memory would be read again after every store);
// nb = bricks along x, y, z. Calls visit(brick index) for each brick of the box.
#define FOR_BRICKS(box, nb, visit)                                                           \
    for (int z = box.s2; z < box.s2 + box.s6; ++z)                                           \
        for (int y = box.s1; y < box.s1 + box.s5; ++y)                                       \
            for (int x = box.s0; x < box.s0 + box.s4; ++x)                                   \
                visit((z * nb.y + y) * nb.x + x);

// The brick box (FOR_BRICKS) of the voxels lo .. hi (inclusive, already clipped to the
// grid; empty where some hi < lo).
INLINE int8 brick_box(int3 lo, int3 hi) {
    int3 size = (int3)(ROW, BRICK_Y, BRICK_Z);
    int3 b0 = lo / size, ext = any(hi < lo) ? (int3)(0) : hi / size - b0 + 1;
    return (int8)(b0, 0, ext, 0);
}

// Per brick b: count[b] = its pairs over all chunks, and hist[g * bricks + b] becomes the
// pairs of b in the chunks before g (where chunk g's part of b's list begins)
__kernel void splat_offsets(__global int *hist, int chunks, int bricks, __global int *count) {
    int b = get_global_id(0);
    if (b >= bricks) return;
    int s = 0;
    for (int g = 0; g < chunks; ++g) {
        int c = hist[(size_t)g * bricks + b];
        hist[(size_t)g * bricks + b] = s;
        s += c;
    }
    count[b] = s;
}

// start[b] = the sum of count before b (start[bricks] = all pairs): one work-item (a few
// thousand bricks)
__kernel void splat_scan(__global const int *count, int bricks, __global int *start) {
    int s = 0;
    for (int b = 0; b < bricks; ++b) {
        start[b] = s;
        s += count[b];
    }
    start[bricks] = s;
}

// items[start[b] ..] = the primitives of brick b in increasing order: chunk g writes its
// primitives, in order, after those of the chunks before it
__kernel void splat_fill(__global const int *boxes, int n, int chunk, __global int *hist,
                         __global const int *start, __global int *items, int4 nb) {
    int g = get_global_id(0);
    __global int *h = hist + (size_t)g * nb.x * nb.y * nb.z;
    for (int i = g * chunk; i < min(n, (g + 1) * chunk); ++i) {
        int8 box = vload8(i, boxes);
#define FILL(b) items[start[b] + h[b]++] = i
        FOR_BRICKS(box, nb, FILL)
#undef FILL
    }
}

// A row of ROW voxels into the grid at dst, of which `left` lie inside it.
INLINE void store_row(__global float *dst, float16 a, int left) {
    if (left >= ROW) {
        // the grid is larger than the caches and read only by later passes
        // in halves: a float16 handed to a builtin (vstore16, select) is passed in a way
        // that clang warns changes the ABI on a CPU without AVX-512, on every build
        if (!STREAM_STORE(float16, a, dst)) {
            vstore8(a.lo, 0, dst);
            vstore8(a.hi, 0, dst + 8);
        }
    } else {
        union { float16 v; float s[ROW]; } u;
        u.v = a;
        for (int i = 0; i < left; ++i)
            dst[i] = u.s[i];
    }
}

// The occupancy (kernels/composite.cl's rule) as a brick's rows are written: each voxel
// with a value marks every occupancy brick whose box grown by one voxel holds it. Along an
// axis, voxel v of this brick lies in occupancy brick v / OCC_BRICK (from this brick's
// first, b0) and in the brick before or after too at a brick's first or last voxel:
// this brick reaches occupancy bricks b0 - 1 .. b0 + B / OCC_BRICK (target t + 1 of
// the maxima below). Along x (one row: 2 bricks) the lanes of a float4 of maxima hold
// voxel 0; voxels 0 .. 8; 7 .. 15; 15; the rows' maxima per y target make a plane's
// (rows[], reach_row), the planes' per z target the brick's (reach[][], reach_plane).
// Row v (from the brick's first along y) of values a, x0 its first voxel, nx the grid's
// voxels along x (lanes past them mark nothing).
INLINE void reach_row(float4 *rows, float16 a, int x0, int nx, int v) {
    if (x0 + ROW > nx)
        a = LANES >= (float)(nx - x0) ? 0.0f : a;  // lanes past the grid's end
    float4 l = fmax(a.lo.lo, a.lo.hi), r = fmax(a.hi.lo, a.hi.hi);
    l.xy = fmax(l.xy, l.zw);
    r.xy = fmax(r.xy, r.zw);
    float4 m = (float4)(a.s0, fmax(fmax(l.x, l.y), a.s8), fmax(fmax(r.x, r.y), a.s7), a.sf);
    int t = v / OCC_BRICK + 1;
    rows[t] = fmax(rows[t], m);
    if (v % OCC_BRICK == 0)
        rows[t - 1] = fmax(rows[t - 1], m);
    if (v % OCC_BRICK == OCC_BRICK - 1)
        rows[t + 1] = fmax(rows[t + 1], m);
}

// Plane v (from the brick's first along z) of row maxima `rows` into the brick's reach.
INLINE void reach_plane(float4 reach[OCC_Z + 2][OCC_Y + 2], const float4 *rows, int v) {
    int t = v / OCC_BRICK + 1;
    for (int j = 0; j < OCC_Y + 2; ++j) {
        reach[t][j] = fmax(reach[t][j], rows[j]);
        if (v % OCC_BRICK == 0)
            reach[t - 1][j] = fmax(reach[t - 1][j], rows[j]);
        if (v % OCC_BRICK == OCC_BRICK - 1)
            reach[t + 1][j] = fmax(reach[t + 1][j], rows[j]);
    }
}

// A splat brick's rows written, and the occupancy they reach: for each row (z, y; its
// private row `row`, `at` the grid's index of its first voxel) the statement (the last
// argument) stores the row's channels and sets float16 `mark`, the values whose voxels
// mark the occupancy; in scope: the brick's bx, by, bz, x0, y0, z0, y1, z1, the grid's dims,
// `empty` (a brick without primitives marks nothing), occ, occ_offset and nocc.
#define WRITE_BRICK_ROWS(...)                                                                   \
    {                                                                                          \
        float4 reach[OCC_Z + 2][OCC_Y + 2];                                                    \
        for (int k = 0; k < OCC_Z + 2; ++k)                                                    \
            for (int j = 0; j < OCC_Y + 2; ++j)                                                \
                reach[k][j] = 0.0f;                                                            \
        for (int z = z0; z <= z1; ++z) {                                                       \
            float4 rows[OCC_Y + 2];                                                            \
            for (int j = 0; j < OCC_Y + 2; ++j)                                                \
                rows[j] = 0.0f;                                                                \
            for (int y = y0; y <= y1; ++y) {                                                   \
                int row = (z - z0) * BRICK_Y + (y - y0);                                       \
                size_t at = ((size_t)z * dims.y + y) * dims.x + x0;                            \
                float16 mark;                                                                  \
                __VA_ARGS__                                                                    \
                if (!empty)                                                                    \
                    reach_row(rows, mark, x0, dims.x, y - y0);                                 \
            }                                                                                  \
            reach_plane(reach, rows, z - z0);                                                  \
        }                                                                                      \
        if (!empty)                                                                            \
            store_reach(reach, bx, by, bz, occ, occ_offset, nocc);                             \
    }

// The occupancy bricks brick (bx, by, bz) reaches with a value: set to 1 in occ (from byte
// occ_offset on, (nocc.z, nocc.y, nocc.x) bricks; only bytes set to 1 are written).
INLINE void store_reach(float4 reach[OCC_Z + 2][OCC_Y + 2], int bx, int by, int bz, __global uchar *occ,
                        int occ_offset, int4 nocc) {
    for (int k = 0; k < OCC_Z + 2; ++k)
        for (int j = 0; j < OCC_Y + 2; ++j) {
            float m[4];
            vstore4(reach[k][j], 0, m);
            for (int i = 0; i < 4; ++i) {
                int3 t = (int3)(2 * bx - 1 + i, OCC_Y * by - 1 + j, OCC_Z * bz - 1 + k);
                if (m[i] > 0.0f && all(t >= 0) && all(t < nocc.xyz))
                    occ[occ_offset + (t.z * nocc.y + t.y) * nocc.x + t.x] = 1;
            }
        }
}
