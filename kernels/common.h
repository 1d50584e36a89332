#pragma once
// Shared math and the volume record. Layout of Volume must match render/gpu_scene.py
// (VOLUME_DTYPE): only float4/int4 members, so host and device agree without padding rules.

#define LOG2E 1.4426950408889634f

// 2^x for x <= 0 (transmittance): branch-free polynomial, ~2e-7 relative error; much
// cheaper than exp() on PoCL. Flushes to 0 below 2^-126 (no denormals deep in clouds).
inline float exp2_neg(float x) {
    x = fmax(x, -126.0f);
    float xi = floor(x);
    float f = x - xi;
    // fit of 2^f on [0, 1) exact at both ends (exp(0) = 1: empty space stays
    // transparent), relative error 2.0e-07
    float p = 1.87831768e-03f;
    p = p * f + 8.99005681e-03f;
    p = p * f + 5.58231920e-02f;
    p = p * f + 2.40156129e-01f;
    p = p * f + 6.93152308e-01f;
    p = p * f + 1.00000000e+00f;
    return p * as_float(((int)xi + 127) << 23);
}

// exp(-x) for x >= 0
inline float exp_neg(float x) { return exp2_neg(-x * LOG2E); }

// (1 - exp(-x)) / x, stable for small x: the weight of a constant source over a segment
// of optical depth x (exact integral of a homogeneous segment).
inline float segment_weight(float x, float tr) {
    return x > 1e-3f ? (1.0f - tr) / x : 1.0f - 0.5f * x;
}

typedef struct {
    float4 w2i[3];      // world -> continuous voxel index (voxel centre i at i), affine rows
    float4 i2w[3];      // continuous voxel index -> world, affine rows
    float4 wmin;        // world AABB min of the box; w = smallest voxel size (world units)
    float4 wmax;        // world AABB max; w = 1 for blend "add", 0 for "over"
    int4 dims;          // nx, ny, nz, offset of voxel (0,0,0) in the concatenated grids
    float4 albedo;      // rgb single-scattering albedo; w = sigma_t (per world unit)
    float4 emission;    // rgb emitted radiance per world unit at density 1; w = Kd
    float4 surf;        // Ks, Shi, attenuation scale, attenuation exponent
    float4 lobe_type;   // phase lobes: kernel codes (render/phase.py LOBES)
    float4 lobe_g;
    float4 lobe_w;      // normalised weights, 0 for unused lobes
} Volume;

inline float3 affine(__global const float4 *m, float3 p) {
    return (float3)(dot(m[0].xyz, p) + m[0].w, dot(m[1].xyz, p) + m[1].w, dot(m[2].xyz, p) + m[2].w);
}

inline float3 lin3(__global const float4 *m, float3 v) {
    return (float3)(dot(m[0].xyz, v), dot(m[1].xyz, v), dot(m[2].xyz, v));
}

// Ray (o + t d, index space) against the box [-0.5, n - 0.5]^3: entry/exit t, t0 > t1 if missed.
inline float2 box_hit(float3 o, float3 d, int4 dims) {
    float3 lo = (float3)(-0.5f);
    float3 hi = convert_float3(dims.xyz) - 0.5f;
    float3 inv = 1.0f / d;  // +-inf on axis-parallel rays: min/max below still correct
    float3 ta = (lo - o) * inv, tb = (hi - o) * inv;
    float3 tmin = fmin(ta, tb), tmax = fmax(ta, tb);
    return (float2)(fmax(fmax(tmin.x, tmin.y), tmin.z), fmin(fmin(tmax.x, tmax.y), tmax.z));
}

inline int inside_box(float3 p, int4 dims) {
    return all(p >= (float3)(-0.5f)) && all(p <= convert_float3(dims.xyz) - 0.5f);
}

// Corner index and weights for trilinear lookup at continuous index p, clamped to the
// outermost centres (the value within half a voxel of a face is the face voxel's).
inline int trilinear_setup(float3 p, int4 dims, float3 *f, int4 *step) {
    float3 hi = convert_float3(dims.xyz) - 1.0f;
    p = clamp(p, (float3)(0.0f), hi);
    float3 fl = fmin(floor(p), fmax(hi - 1.0f, 0.0f));
    *f = p - fl;
    int3 i = convert_int3(fl);
    int sx = dims.x > 1 ? 1 : 0;
    int sy = dims.y > 1 ? dims.x : 0;
    int sz = dims.z > 1 ? dims.x * dims.y : 0;
    *step = (int4)(sx, sy, sz, 0);
    return dims.w + (i.z * dims.y + i.y) * dims.x + i.x;
}

inline float sample_grid(__global const float *g, float3 p, int4 dims) {
    float3 f; int4 s;
    int b = trilinear_setup(p, dims, &f, &s);
    float c00 = mix(g[b], g[b + s.x], f.x);
    float c10 = mix(g[b + s.y], g[b + s.y + s.x], f.x);
    float c01 = mix(g[b + s.z], g[b + s.z + s.x], f.x);
    float c11 = mix(g[b + s.z + s.y], g[b + s.z + s.y + s.x], f.x);
    return mix(mix(c00, c10, f.y), mix(c01, c11, f.y), f.z);
}

inline float4 sample_grid4(__global const float4 *g, float3 p, int4 dims) {
    float3 f; int4 s;
    int b = trilinear_setup(p, dims, &f, &s);
    float4 c00 = mix(g[b], g[b + s.x], f.x);
    float4 c10 = mix(g[b + s.y], g[b + s.y + s.x], f.x);
    float4 c01 = mix(g[b + s.z], g[b + s.z + s.x], f.x);
    float4 c11 = mix(g[b + s.z + s.y], g[b + s.z + s.y + s.x], f.x);
    return mix(mix(c00, c10, f.y), mix(c01, c11, f.y), f.z);
}

// Extinction seen by shadow rays: sigma_t * the paper's attenuation curve of density.
inline float shadow_extinction(__global const Volume *v, float rho) {
    if (v->wmax.w != 0.0f || rho <= 0.0f) return 0.0f;  // "add" media do not shadow
    float e = v->surf.w == 1.0f ? rho : exp2(v->surf.w * log2(rho));
    return v->albedo.w * v->surf.z * e;
}

// Extinction seen by eye rays.
inline float eye_extinction(__global const Volume *v, float rho) {
    return v->wmax.w != 0.0f ? 0.0f : v->albedo.w * rho;
}
