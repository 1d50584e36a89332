#pragma once
// The metaball noise factor (render/splat.py): 1 / (1 + a n)^2 with n the periodic noise
// tile (2^shift cells a side) looked up trilinearly at tile coordinates (ux, uy, uz), for
// N lanes at once (the splat's rows of 16 voxels, the reference's packets of 8 rays).
// `tile` is the tile padded by one cell along each axis ((2^shift + 1)^3 floats, its last
// layers copies of its first: render/splat.py, padded_tile), so that a lane's 8 corners
// lie at fixed offsets from its first (one index per lane to move out of the vectors
// instead of eight).
#include "common.h"
// float16 on AVX2 hosts: clang warns that the vector ABI differs from AVX-512; harmless
#pragma clang diagnostic ignored "-Wpsabi"

// m[t + off] for the 16 lanes of index vector t (GATHER8's twin)
#define GATHER16(m, t, off)                                                                    \
    (float16)(m[t.s0 + (off)], m[t.s1 + (off)], m[t.s2 + (off)], m[t.s3 + (off)],              \
              m[t.s4 + (off)], m[t.s5 + (off)], m[t.s6 + (off)], m[t.s7 + (off)],              \
              m[t.s8 + (off)], m[t.s9 + (off)], m[t.sa + (off)], m[t.sb + (off)],              \
              m[t.sc + (off)], m[t.sd + (off)], m[t.se + (off)], m[t.sf + (off)])

// floor of x (|x| < 2^31) as floats and as ints: truncation, one less where it rounded
// up (PoCL's floor is a call: docs/pocl-notes.md, section 1)
#define FLOOR_PAIR(N, x, xf, xi)                                                               \
    int##N xi = convert_int##N(x);                                                             \
    xi = convert_float##N(xi) > (x) ? xi - 1 : xi;                                             \
    float##N xf = convert_float##N(xi);

// coordinates and weights as vectors, the 8 corner fetches per lane as scalar loads
#define DEFINE_NOISE_FACTOR(N)                                                                  \
    INLINE float##N noise_factor##N(__global const float *tile, int shift, float##N ux, float##N uy, \
                                    float##N uz, float amplitude) {                             \
        int mask = (1 << shift) - 1, sy = (1 << shift) + 1, sz = sy * sy;                       \
        FLOOR_PAIR(N, ux, cx, ix) FLOOR_PAIR(N, uy, cy, iy) FLOOR_PAIR(N, uz, cz, iz)           \
        float##N fx = ux - cx, fy = uy - cy, fz = uz - cz;                                      \
        /* two's complement: & wraps negatives too */                                          \
        int##N c = (iz & mask) * sz + (iy & mask) * sy + (ix & mask);                           \
        float##N a = lerp##N(GATHER##N(tile, c, 0), GATHER##N(tile, c, 1), fx);                    \
        float##N b = lerp##N(GATHER##N(tile, c, sy), GATHER##N(tile, c, sy + 1), fx);              \
        float##N d = lerp##N(GATHER##N(tile, c, sz), GATHER##N(tile, c, sz + 1), fx);              \
        float##N e = lerp##N(GATHER##N(tile, c, sz + sy), GATHER##N(tile, c, sz + sy + 1), fx);    \
        float##N s = 1.0f + amplitude * lerp##N(lerp##N(a, b, fy), lerp##N(d, e, fy), fz);              \
        return 1.0f / (s * s);                                                                  \
    }
DEFINE_NOISE_FACTOR(8)
DEFINE_NOISE_FACTOR(16)
