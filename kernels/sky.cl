// The sky behind the volumes (render/sky.py, SkyBackground): each pixel's premultiplied
// rgba, composited over black, plus its transmittance (1 - alpha) times the sky's radiance
// along its eye ray: the Perez distribution of Preetham et al. (1999) for the luminance Y
// and the chromaticities x, y (render/sky.py's sky_Yxy, its twin), to XYZ, to RGB; below
// the horizon the ground's radiance.
#include "common.h"

// acos(x) by Abramowitz and Stegun 4.4.46 (error <= 2e-8 rad): the builtin is a call, and
// a call keeps PoCL from vectorising the kernel
INLINE float8 acos8(float8 x) {
    float8 a = fabs(x);
    float8 p = -0.0012624911f;
    p = p * a + 0.0066700901f;
    p = p * a - 0.0170881256f;
    p = p * a + 0.0308918810f;
    p = p * a - 0.0501743046f;
    p = p * a + 0.0889789874f;
    p = p * a - 0.2145988016f;
    p = p * a + 1.5707963050f;
    p *= sqrt(1.0f - a);
    return select(p, 3.14159265f - p, x < 0.0f);
}

INLINE float8 exp8(float8 x) { return exp2_fast8(x * LOG2E); }

// One of Y, x, y (Perez coefficients c.s0-s4, its zenith value over F(0, theta_s) c.s5).
INLINE float8 perez8(float8 c, float8 inv_cos, float8 gamma, float8 cos2) {
    return c.s5 * (1.0f + c.s0 * exp8(c.s1 * inv_cos)) * (1.0f + c.s2 * exp8(c.s3 * gamma) + c.s4 * cos2);
}

// rgba : n pixels, row-major of `width` (or the n continuous pixel coordinates x, y of
// `pixels` where `listed`), 8 a work-item (float8 lanes, as the compositors). d00, dx, dy :
// Camera.raster's rows: the eye ray through pixel coordinate p is d00 + p.x dx + p.y dy.
// sun : unit direction toward the sun. pY, px, py : the Perez coefficients A..E and the
// zenith's value over F(0, theta_s) of Y, x and y. rgb0..2 : the rows of XYZ (Preetham's
// kcd/m^2) -> RGB in scene units. ground : its RGB.
__kernel void add_sky(__global float4 *rgba, int n, int width, __global const float2 *pixels, int listed,
                      float4 d00, float4 dx, float4 dy, float4 sun, float8 pY, float8 px, float8 py,
                      float4 rgb0, float4 rgb1, float4 rgb2, float4 ground) {
    int i0 = 8 * get_global_id(0);
    int lanes = min(n - i0, 8);
    if (lanes <= 0)
        return;
    float u[8], v[8];
    for (int l = 0; l < 8; ++l) {
        int i = min(i0 + l, n - 1);
        float2 p = listed ? pixels[i] : (float2)((float)(i % width) + 0.5f, (float)(i / width) + 0.5f);
        u[l] = p.x;
        v[l] = p.y;
    }
    float8 pu = vload8(0, u), pv = vload8(0, v);
    float8 ex = d00.x + pu * dx.x + pv * dy.x, ey = d00.y + pu * dx.y + pv * dy.y, ez = d00.z + pu * dx.z + pv * dy.z;
    float8 norm = rsqrt(ex * ex + ey * ey + ez * ez);
    ex *= norm;
    ey *= norm;
    ez *= norm;
    // the horizon's limit: exp(B / cos theta) -> 0 (B < 0 for turbidity >= 2)
    float8 inv_cos = 1.0f / fmax(ey, 1e-6f);
    float8 cos_gamma = clamp(ex * sun.x + ey * sun.y + ez * sun.z, -1.0f, 1.0f);
    float8 gamma = acos8(cos_gamma), cos2 = cos_gamma * cos_gamma;
    float8 Y = perez8(pY, inv_cos, gamma, cos2), x = perez8(px, inv_cos, gamma, cos2);
    float8 y = perez8(py, inv_cos, gamma, cos2);
    float8 X = x * Y / y, Z = (1.0f - x - y) * Y / y;
    int8 sky = ey >= 0.0f;  // below the horizon, the ground
    float8 r = select((float8)ground.x, fmax(rgb0.x * X + rgb0.y * Y + rgb0.z * Z, 0.0f), sky);
    float8 g = select((float8)ground.y, fmax(rgb1.x * X + rgb1.y * Y + rgb1.z * Z, 0.0f), sky);
    float8 b = select((float8)ground.z, fmax(rgb2.x * X + rgb2.y * Y + rgb2.z * Z, 0.0f), sky);
    for (int l = 0; l < lanes; ++l) {
        float4 c = rgba[i0 + l];
        float T = 1.0f - c.w;
        rgba[i0 + l] = (float4)(c.x + T * r[l], c.y + T * g[l], c.z + T * b[l], c.w);
    }
}
