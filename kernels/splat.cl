// Metaball splat, gather form: density definition in skyfire/render/splat.py. Binning:
// each particle's box of bricks is counted into its bricks, per chunk of particles
// (splat_count, splat_offsets), a prefix sum gives each brick its list's start
// (splat_scan), and a fill writes the particles into the lists, each list in particle
// order (splat_fill). Then one work-item owns one brick of BRICK_Y x BRICK_Z rows of ROW
// voxels along x, accumulates the rows in private memory while looping over its list,
// and writes each voxel once. PoCL runs loops scalar per work-item, so each row is
// explicit SIMD: a particle updates the 4-voxel window its support fits in along x, or
// else the one or two 8-voxel windows of a row it reaches, in the rows of its support's
// y-z box (the rows outside its disc add zeros: cheaper than a square root per z).
// BRICK_Y, BRICK_Z : -D from splat.py (they size the private arrays).
#include "noise.h"

#define ROW 16
#if ROW != 2 * OCC_BRICK || BRICK_Y % OCC_BRICK || BRICK_Z % OCC_BRICK
#error "a splat brick must be two occupancy bricks along x and whole ones along y and z"
#endif
#define OCC_Y (BRICK_Y / OCC_BRICK)  // occupancy bricks in a splat brick along y, z
#define OCC_Z (BRICK_Z / OCC_BRICK)
#define ROWS (BRICK_Y * BRICK_Z)
#define LANES ((float16)(0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15))
// Vectors at any float's address of the private rows, read and written by operators:
// PoCL's vloadn, vstoren and fmax are calls here (docs/pocl-notes.md, section 1)
typedef float row4 __attribute__((ext_vector_type(4), aligned(4)));
typedef float row8 __attribute__((ext_vector_type(8), aligned(4)));
#define AT4(p, w) (*((row4 *)(p) + (w)))
#define AT8(p, w) (*((row8 *)(p) + (w)))

// The noise factor (noise.h) of the ROW voxels of a row at tile coordinates u0 + i du
inline float16 row_noise_factor(__global const float *tile, int shift, float3 u0, float3 du,
                                float amplitude) {
    return noise_factor16(tile, shift, u0.x + LANES * du.x, u0.y + LANES * du.y, u0.z + LANES * du.z, amplitude);
}

// A particle's brick box, box = (first brick x, y, z, 0, bricks spanned x, y, z, 0) (int8,
// held privately: a box read from global memory would be read again after every store);
// nb = bricks along x, y, z. Calls visit(brick index) for each brick of the box.
#define FOR_BRICKS(box, nb, visit)                                                           \
    for (int z = box.s2; z < box.s2 + box.s6; ++z)                                           \
        for (int y = box.s1; y < box.s1 + box.s5; ++y)                                       \
            for (int x = box.s0; x < box.s0 + box.s4; ++x)                                   \
                visit((z * nb.y + y) * nb.x + x);

// The noise tile padded by one cell along each axis (kernels/noise.h; render/splat.py,
// padded_tile), one work-item per padded cell: global size (2^shift + 1) along x, y, z
__kernel void splat_pad_tile(__global const float *tile, int shift, __global float *padded) {
    int x = get_global_id(0), y = get_global_id(1), z = get_global_id(2), side = get_global_size(0);
    int mask = (1 << shift) - 1;
    padded[(z * side + y) * side + x] = tile[((z & mask) << (2 * shift)) + ((y & mask) << shift) + (x & mask)];
}

// The particles are cut into chunks of `chunk` consecutive particles, one work-item each,
// and each chunk counts its pairs in its own histogram: hist[g * bricks + b] for chunk g
// (no atomics: on PoCL they are slow and serialise the cores on shared counters).
// Chunk g, particle i (particles[5 i ..] = world x, y, z, radius, weight): its record for
// splat_metaballs (records[8 i ..] = centre in voxel index x, y, z; support in voxels
// along x; 1/r^2; weight; support in voxels along y, z), its brick box (boxes, as
// FOR_BRICKS; empty when its support misses the grid) and hist[g * bricks + b] += 1 for
// every brick b of the box (hist zeroed by the host). w2i_*: rows of world -> voxel index;
// reach: voxels per world unit along x, y, z; voxel: world size of a voxel along x, y, z;
// dims: nx, ny, nz; nb: bricks along x, y, z.
__kernel void splat_count(__global const float *particles, int n, int chunk, float4 w2i_x, float4 w2i_y,
                          float4 w2i_z, float4 reach, float4 voxel, float amplitude, int4 dims, int4 nb,
                          __global float *records, __global int *boxes, __global int *hist) {
    int g = get_global_id(0), bricks = nb.x * nb.y * nb.z;
    __global int *h = hist + (size_t)g * bricks;
    for (int i = g * chunk; i < min(n, (g + 1) * chunk); ++i) {
        __global const float *p = particles + 5 * i;
        float3 x = (float3)(p[0], p[1], p[2]);
        float r = p[3], sup = r * (1.0f + amplitude);
        float3 c = (float3)(dot(w2i_x.xyz, x) + w2i_x.w, dot(w2i_y.xyz, x) + w2i_y.w, dot(w2i_z.xyz, x) + w2i_z.w);
        float3 e = sup * reach.xyz + 1e-3f;
        int3 lo = max(ceil_int4((float4)(c - e, 0.0f)).xyz, (int3)(0));
        int3 hi = min(floor_int4((float4)(c + e, 0.0f)).xyz, dims.xyz - 1);
        int3 size = (int3)(ROW, BRICK_Y, BRICK_Z);
        int3 b0 = lo / size, ext = any(hi < lo) ? (int3)(0) : hi / size - b0 + 1;
        vstore8((float8)(c, sup / voxel.x, 1.0f / (r * r), p[4], sup / voxel.y, sup / voxel.z), i, records);
        int8 box = (int8)(b0, 0, ext, 0);
        vstore8(box, i, boxes);
#define COUNT(b) ++h[b]
        FOR_BRICKS(box, nb, COUNT)
    }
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

// items[start[b] ..] = the particles of brick b in increasing order: chunk g writes its
// particles, in order, after those of the chunks before it
__kernel void splat_fill(__global const int *boxes, int n, int chunk, __global int *hist,
                         __global const int *start, __global int *items, int4 nb) {
    int g = get_global_id(0);
    __global int *h = hist + (size_t)g * nb.x * nb.y * nb.z;
    for (int i = g * chunk; i < min(n, (g + 1) * chunk); ++i) {
        int8 box = vload8(i, boxes);
#define FILL(b) items[start[b] + h[b]++] = i
        FOR_BRICKS(box, nb, FILL)
    }
}

// density: output, nx*ny*nz floats (x fastest) from float index `offset` on.
// records: per particle (splat_count): centre in voxel index; support in voxels along x;
// 1/r^2; weight; support in voxels along y, z. noise_x/y/z: rows of the affine voxel
// index -> tile cells. voxel: world size of a voxel along x, y, z. dims: nx, ny, nz.
// nbricks: bricks along x, y. occ: the grid's occupancy from byte occ_offset on,
// (nocc.z, nocc.y, nocc.x) bricks of OCC_BRICK voxels, zeroed by the host; only bytes set
// to 1 are written (nocc = 0: none). zeros: a byte per brick, set where the brick has no
// particles (so all its voxels are 0); where zeros_known, it says so of `density` as it
// is before the launch (the last splat into it), and such a brick is not written again.
// A row of ROW voxels into the grid at dst, of which `left` lie inside it.
INLINE void store_row(__global float *dst, float16 a, int left) {
    if (left >= ROW) {
        // the grid is larger than the caches and read only by later passes
        if (!STREAM_STORE(float16, a, dst)) vstore16(a, 0, dst);
    } else {
        float s[ROW];
        vstore16(a, 0, s);
        for (int i = 0; i < left; ++i)
            dst[i] = s[i];
    }
}

// TEMPERATURE (-D, render/splat.py): the particles carry kelvin too (temps[i]), and the
// grid's temperature channel (from float index temp_offset on) is their falloff-weighted
// mean, sum T F / max(sum F, 1): a particle's own temperature where it covers a voxel
// alone, fading toward 0 K where particles cover less than once (render/metaballs.py).
__kernel void splat_metaballs(__global float *density, int offset, int temp_offset, __global const float *temps,
                              __global const float8 *records,
                              __global const int *brick_start, __global const int *brick_items,
                              __global const float *tile, int tile_shift,
                              float4 noise_x, float4 noise_y, float4 noise_z, float amplitude,
                              float4 voxel, int4 dims, int2 nbricks,
                              __global uchar *occ, int occ_offset, int4 nocc,
                              __global uchar *zeros, int zeros_known) {
    int bx = get_global_id(0), by = get_global_id(1), bz = get_global_id(2);
    int b = (bz * nbricks.y + by) * nbricks.x + bx;
    int x0 = bx * ROW, y0 = by * BRICK_Y, z0 = bz * BRICK_Z;
    int y1 = min(y0 + BRICK_Y, dims.y) - 1, z1 = min(z0 + BRICK_Z, dims.z) - 1;
    float3 du = (float3)(noise_x.x, noise_y.x, noise_z.x);
    // the list is in particle order: every run adds the same floats in the same order
    int begin = brick_start[b], end = brick_start[b + 1];
    // a brick with no particles is all zeros: nothing to write where it already is
    bool empty = begin == end;
    if (empty && zeros_known && zeros[b])
        return;
    zeros[b] = empty;
    // rows of ROW floats (most particles span a few voxels along x: one window of 8)
    float acc[ROWS * ROW], g[ROWS * ROW];
#if TEMPERATURE
    float heat[ROWS * ROW], cover[ROWS * ROW];
#endif
    bool ready[ROWS];  // noise factor of the row computed (lazily: only rows some particle reaches)
    for (int r = 0; r < ROWS; ++r) {
        vstore16(0.0f, r, acc);
#if TEMPERATURE
        vstore16(0.0f, r, heat);
        vstore16(0.0f, r, cover);
#endif
        ready[r] = amplitude == 0.0f;
    }
    if (amplitude == 0.0f)  // else each row's g is computed before it is read
        for (int r = 0; r < ROWS; ++r)
            vstore16(1.0f, r, g);
    // the next particle's record is loaded a particle ahead: it is usually a cache miss
    float8 next = begin < end ? records[brick_items[begin]] : 0.0f;
    for (int k = begin; k < end; ++k) {
        float8 p = next;
#if TEMPERATURE
        float kelvin = temps[brick_items[k]];
#endif
        if (k + 1 < end)
            next = records[brick_items[k + 1]];
        // the support's voxels in this brick: za .. zc, ya .. yc, and xa .. xc along its rows
        float4 centre = (float4)(p.s0, p.s1, p.s2, 0.0f), reach = (float4)(p.s3, p.s6, p.s7, 0.0f);
        int4 lo = max(ceil_int4(centre - reach), (int4)(x0, y0, z0, 0));
        int4 hi = min(floor_int4(centre + reach), (int4)(x0 + ROW - 1, y1, z1, 0));
        int za = lo.z, zc = hi.z, ya = lo.y, yc = hi.y, xa = lo.x - x0, xc = hi.x - x0;
        // the rows of the support's y-z box: `update` with the row's acc and g at window
        // offset o, and e = dy^2 + dz^2
#define SUPPORT_ROWS(update)                                                                   \
        for (int z = za; z <= zc; ++z) {                                                       \
            float dz = ((float)z - p.s2) * voxel.z;                                            \
            for (int y = ya; y <= yc; ++y) {                                                   \
                float dy = ((float)y - p.s1) * voxel.y;                                        \
                int r = (z - z0) * BRICK_Y + (y - y0);                                         \
                if (!ready[r]) {                                                               \
                    float3 i0 = (float3)(x0, y, z);                                            \
                    float3 u0 = (float3)(dot(noise_x.xyz, i0) + noise_x.w, dot(noise_y.xyz, i0) + noise_y.w, \
                                         dot(noise_z.xyz, i0) + noise_z.w);                    \
                    vstore16(row_noise_factor(tile, tile_shift, u0, du, amplitude), r, g);     \
                    ready[r] = true;                                                           \
                }                                                                              \
                float e = dy * dy + dz * dz;                                                   \
                float *ar = acc + r * ROW + o, *gr = g + r * ROW + o;                          \
                HEAT_ROWS                                                                      \
                update;                                                                        \
            }                                                                                  \
        }
#if TEMPERATURE
#define HEAT_ROWS float *hr = heat + r * ROW + o, *cr = cover + r * ROW + o;
        // with the density (weight w) at window w of n lanes, falloff f: the heat and cover
#define ADD_HEAT(n, f, w) AT##n(hr, w) += kelvin * (f); AT##n(cr, w) += (f);
#else
#define HEAT_ROWS
#define ADD_HEAT(n, f, w)
#endif
        if (xc - xa < 4) {
            // the support spans at most 4 voxels along x (most particles): a window of 4,
            // half the work of 8 lanes on a core that splits 8-wide operations in two
            int o = min(xa, ROW - 4);
            float4 dx = (LANES.lo.lo + (float)(x0 + o) - p.s0) * voxel.x, dx2 = dx * dx;
            SUPPORT_ROWS({
                float4 t = 1.0f - (dx2 + e) * p.s4 * AT4(gr, 0);
                t = t > 0.0f ? t : 0.0f;
                float4 f = t * t * t;
                AT4(ar, 0) += p.s5 * f;
                ADD_HEAT(4, f, 0)
            })
        } else {
            // the one window [o, o + 8) the support reaches, or for a wider particle the
            // two of the row, [0, 8) and [8, 16)
            int o = min(xa, ROW - 8), windows = xc - o < 8 ? 1 : 2;
            if (windows == 2)
                o = 0;
            float8 xs = LANES.lo + (float)(x0 + o);
            float8 dx2[2];
            for (int w = 0; w < 2; ++w) {
                float8 dx = (xs + 8.0f * w - p.s0) * voxel.x;
                dx2[w] = dx * dx;
            }
            SUPPORT_ROWS(for (int w = 0; w < windows; ++w) {
                float8 t = 1.0f - (dx2[w] + e) * p.s4 * AT8(gr, w);
                t = t > 0.0f ? t : 0.0f;
                float8 f = t * t * t;
                AT8(ar, w) += p.s5 * f;
                ADD_HEAT(8, f, w)
            })
        }
#undef SUPPORT_ROWS
#undef HEAT_ROWS
#undef ADD_HEAT
    }
    // the occupancy (kernels/composite.cl's rule) as the rows are written: each voxel with
    // density marks every occupancy brick whose box grown by one voxel holds it. Along an
    // axis, voxel v of this brick lies in occupancy brick v / OCC_BRICK (from this brick's
    // first, b0) and in the brick before or after too at a brick's first or last voxel:
    // this brick reaches occupancy bricks b0 - 1 .. b0 + B / OCC_BRICK (target t + 1 of
    // the maxima below). Along x (one row: 2 bricks) the lanes of a float4 of maxima hold
    // voxel 0; voxels 0 .. 8; 7 .. 15; 15; the rows' maxima per y target make a plane's
    // (rows[]), the planes' per z target the brick's (reach[][]).
    float4 reach[OCC_Z + 2][OCC_Y + 2];
    for (int k = 0; k < OCC_Z + 2; ++k)
        for (int j = 0; j < OCC_Y + 2; ++j)
            reach[k][j] = 0.0f;
    for (int z = z0; z <= z1; ++z) {
        float4 rows[OCC_Y + 2];
        for (int j = 0; j < OCC_Y + 2; ++j)
            rows[j] = 0.0f;
        for (int y = y0; y <= y1; ++y) {
            int row = (z - z0) * BRICK_Y + (y - y0);
            size_t at = ((size_t)z * dims.y + y) * dims.x + x0;
            float16 a = vload16(row, acc);
            store_row(density + offset + at, a, dims.x - x0);
#if TEMPERATURE
            float16 c = vload16(row, cover);
            store_row(density + temp_offset + at, vload16(row, heat) / fmax(c, 1.0f), dims.x - x0);
            a = fmax(a, c);  // a voxel with particles marks its bricks, cold or without soot
#endif
            if (x0 + ROW > dims.x)
                a = select(a, 0.0f, LANES >= (float)(dims.x - x0));  // lanes past the grid's end
            if (empty)  // an empty brick marks nothing
                continue;
            float4 l = fmax(a.lo.lo, a.lo.hi), r = fmax(a.hi.lo, a.hi.hi);
            l.xy = fmax(l.xy, l.zw);
            r.xy = fmax(r.xy, r.zw);
            float4 m = (float4)(a.s0, fmax(fmax(l.x, l.y), a.s8), fmax(fmax(r.x, r.y), a.s7), a.sf);
            int v = y - y0, t = v / OCC_BRICK + 1;
            rows[t] = fmax(rows[t], m);
            if (v % OCC_BRICK == 0)
                rows[t - 1] = fmax(rows[t - 1], m);
            if (v % OCC_BRICK == OCC_BRICK - 1)
                rows[t + 1] = fmax(rows[t + 1], m);
        }
        int v = z - z0, t = v / OCC_BRICK + 1;
        for (int j = 0; j < OCC_Y + 2; ++j) {
            reach[t][j] = fmax(reach[t][j], rows[j]);
            if (v % OCC_BRICK == 0)
                reach[t - 1][j] = fmax(reach[t - 1][j], rows[j]);
            if (v % OCC_BRICK == OCC_BRICK - 1)
                reach[t + 1][j] = fmax(reach[t + 1][j], rows[j]);
        }
    }
    if (empty)
        return;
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
