#pragma once
// The metaball noise factor (render/splat.py): 1 / (1 + a n)^2 with n the periodic noise
// tile (2^shift cells a side) looked up trilinearly at tile coordinates (ux, uy, uz), for
// N lanes at once (the splat's rows of 16 voxels, the reference's packets of 8 rays).
#include "common.h"
// float16 on AVX2 hosts: clang warns that the vector ABI differs from AVX-512; harmless
#pragma clang diagnostic ignored "-Wpsabi"

// m[t + off] for the 16 lanes of index vector t (GATHER8's twin)
#define GATHER16(m, t, off)                                                                    \
    (float16)(m[t.s0 + (off)], m[t.s1 + (off)], m[t.s2 + (off)], m[t.s3 + (off)],              \
              m[t.s4 + (off)], m[t.s5 + (off)], m[t.s6 + (off)], m[t.s7 + (off)],              \
              m[t.s8 + (off)], m[t.s9 + (off)], m[t.sa + (off)], m[t.sb + (off)],              \
              m[t.sc + (off)], m[t.sd + (off)], m[t.se + (off)], m[t.sf + (off)])

// coordinates and weights as vectors, the 8 corner fetches per lane as scalar loads
#define DEFINE_NOISE_FACTOR(N)                                                                  \
    INLINE float##N noise_factor##N(__global const float *tile, int shift, float##N ux, float##N uy, \
                                    float##N uz, float amplitude) {                             \
        int mask = (1 << shift) - 1;                                                            \
        float##N cx = floor(ux), cy = floor(uy), cz = floor(uz);                                \
        float##N fx = ux - cx, fy = uy - cy, fz = uz - cz;                                      \
        int##N x0 = convert_int##N(cx) & mask; /* two's complement: & wraps negatives too */   \
        int##N y0 = convert_int##N(cy) & mask, z0 = convert_int##N(cz) & mask;                  \
        int##N x1 = (x0 + 1) & mask;                                                            \
        int##N y1 = ((y0 + 1) & mask) << shift, z1 = ((z0 + 1) & mask) << (2 * shift);         \
        y0 <<= shift;                                                                           \
        z0 <<= 2 * shift;                                                                       \
        int##N r00 = z0 + y0, r01 = z0 + y1, r10 = z1 + y0, r11 = z1 + y1;                      \
        float##N a = mix(GATHER##N(tile, (r00 + x0), 0), GATHER##N(tile, (r00 + x1), 0), fx);   \
        float##N b = mix(GATHER##N(tile, (r01 + x0), 0), GATHER##N(tile, (r01 + x1), 0), fx);   \
        float##N c = mix(GATHER##N(tile, (r10 + x0), 0), GATHER##N(tile, (r10 + x1), 0), fx);   \
        float##N d = mix(GATHER##N(tile, (r11 + x0), 0), GATHER##N(tile, (r11 + x1), 0), fx);   \
        float##N s = 1.0f + amplitude * mix(mix(a, b, fy), mix(c, d, fy), fz);                  \
        return 1.0f / (s * s);                                                                  \
    }
DEFINE_NOISE_FACTOR(8)
DEFINE_NOISE_FACTOR(16)
