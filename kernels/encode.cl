// A rendered frame's file encodings (render/encode.py, FrameEncoder): its values as half
// floats for the EXR, and its 8-bit sRGB preview codes for the PNG, both equal to what
// pipelines/export.py computes in NumPy (its twin), 8 values or pixels a work-item.
#include "common.h"

// float32 -> float16 bits, rounded to nearest even as NumPy's cast (and OpenEXR's half)
// does: beyond 65504 infinity, NaN a quiet NaN keeping the payload's top bits, below
// 2^-14 half's subnormals (rounded by the addition of 0.5, whose exponent aligns them).
INLINE ushort8 half_bits8(float8 f) {
    uint8 x = as_uint8(f);
    uint8 sign = (x >> 16) & 0x8000u;
    uint8 a = x & 0x7fffffffu;
    // the exponent rebased from 127 to 15 (+ 0xc8000000), then rounded at bit 13
    uint8 normal = (a + 0xc8000fffu + ((a >> 13) & 1u)) >> 13;
    uint8 subnormal = as_uint8(as_float8(a) + 0.5f) - 0x3f000000u;
    uint8 payload = (a & 0x7fffffu) >> 13;
    uint8 nan = 0x7c00u | (payload == 0u ? (uint8)1u : payload);
    uint8 o = a < 0x38800000u ? subnormal : normal;
    o = a >= 0x47800000u ? (uint8)0x7c00u : o;
    o = a > 0x7f800000u ? nan : o;
    return convert_ushort8(o | sign);
}

// out[i] = the half bits of values[i], for i < n
__kernel void half_values(__global const float *restrict values, int n, __global ushort *restrict out) {
    int i = 8 * get_global_id(0);
    if (i + 8 <= n) {
        vstore8(half_bits8(vload8(0, values + i)), 0, out + i);
    } else {
        for (; i < n; ++i)
            out[i] = half_bits8((float8)(values[i])).s0;
    }
}

// The 8-bit sRGB code of value x (a linear value of the frame over scale, the exposure's
// 2^exposure): code[b] + (x >= following[b]) for bin b of x scale in [0, 1] of
// export._srgb_codes (following over scale, rounded up to float32, so that the float32
// comparison is the float64 one). b is taken a hair low: one bin low is still exact (the
// next code's start is more than two bins away); one bin high would not be.
INLINE uchar srgb_code(float x, float scale, __global const uchar *code, __global const float *following) {
    float v = x * scale;
    v = v > 0.0f ? v : 0.0f;  // NaN to 0 too
    v = v < 1.0f ? v : 1.0f;
    int b = (int)(v * (65535.0f * (1.0f - 0x1p-20f)));
    uchar c = code[b];
    return c == 255 ? c : c + (x >= following[b]);  // past 255 nothing follows (x infinite)
}

// The preview of pixels rgba (n of them, float4, alpha dropped): out's 3 bytes a pixel.
__kernel void srgb_codes(__global const float4 *restrict rgba, int n, float scale, __global const uchar *restrict code,
                         __global const float *restrict following, __global uchar *restrict out) {
    int p0 = 8 * get_global_id(0), p1 = p0 + 8 < n ? p0 + 8 : n;
    for (int p = p0; p < p1; ++p) {
        float4 c = rgba[p];
        out[3 * p] = srgb_code(c.x, scale, code, following);
        out[3 * p + 1] = srgb_code(c.y, scale, code, following);
        out[3 * p + 2] = srgb_code(c.z, scale, code, following);
    }
}
