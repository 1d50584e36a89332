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
    int4 occ;           // occupancy bricks along x, y, z, offset of brick (0,0,0)
} Volume;

// Occupancy: one byte per brick of OCC_BRICK^3 voxels, set when any voxel that a sample
// inside the brick interpolates from (the brick grown by one voxel) has density > 0.
#define OCC_BRICK 8

// Points and directions are structs of three floats, not float3: PoCL vectorises a kernel
// across work-items only when its body is scalar code (measured 7x on normalize()).
typedef struct { float x, y, z; } vec3;

inline vec3 v3(float x, float y, float z) { vec3 r = {x, y, z}; return r; }
inline vec3 vadd(vec3 a, vec3 b) { return v3(a.x + b.x, a.y + b.y, a.z + b.z); }
inline vec3 vsub(vec3 a, vec3 b) { return v3(a.x - b.x, a.y - b.y, a.z - b.z); }
inline vec3 vmul(vec3 a, float s) { return v3(a.x * s, a.y * s, a.z * s); }
inline vec3 vmad(vec3 a, vec3 d, float t) { return v3(a.x + d.x * t, a.y + d.y * t, a.z + d.z * t); }
inline float vdot(vec3 a, vec3 b) { return a.x * b.x + a.y * b.y + a.z * b.z; }
inline float vlen(vec3 a) { return sqrt(vdot(a, a)); }
inline vec3 vnorm(vec3 a) { return vmul(a, rsqrt(vdot(a, a))); }
inline vec3 vxyz(float4 a) { return v3(a.x, a.y, a.z); }
inline float vget(vec3 a, int axis) { return axis == 0 ? a.x : (axis == 1 ? a.y : a.z); }

inline vec3 affine(__global const float4 *m, vec3 p) {
    return v3(m[0].x * p.x + m[0].y * p.y + m[0].z * p.z + m[0].w,
              m[1].x * p.x + m[1].y * p.y + m[1].z * p.z + m[1].w,
              m[2].x * p.x + m[2].y * p.y + m[2].z * p.z + m[2].w);
}

inline vec3 lin3(__global const float4 *m, vec3 p) {
    return v3(m[0].x * p.x + m[0].y * p.y + m[0].z * p.z,
              m[1].x * p.x + m[1].y * p.y + m[1].z * p.z,
              m[2].x * p.x + m[2].y * p.y + m[2].z * p.z);
}

// Ray (o + t d, index space) against the box [-0.5, n - 0.5]^3: (entry, exit) t, entry >
// exit if missed. Division by a zero component gives +-inf, which min/max handle.
inline float2 box_hit(vec3 o, vec3 d, int4 dims) {
    float ax = (-0.5f - o.x) / d.x, bx = (dims.x - 0.5f - o.x) / d.x;
    float ay = (-0.5f - o.y) / d.y, by = (dims.y - 0.5f - o.y) / d.y;
    float az = (-0.5f - o.z) / d.z, bz = (dims.z - 0.5f - o.z) / d.z;
    float t0 = fmax(fmax(fmin(ax, bx), fmin(ay, by)), fmin(az, bz));
    float t1 = fmin(fmin(fmax(ax, bx), fmax(ay, by)), fmax(az, bz));
    return (float2)(t0, t1);
}

inline int inside_box(vec3 p, int4 dims) {
    return p.x >= -0.5f && p.y >= -0.5f && p.z >= -0.5f &&
           p.x <= dims.x - 0.5f && p.y <= dims.y - 0.5f && p.z <= dims.z - 0.5f;
}

// One axis of a clamped linear lookup: lower tap index and weight of the upper tap, the
// value within half a voxel of a face being the face voxel's.
inline int tap(float p, int n, float *f) {
    p = clamp(p, 0.0f, (float)(n - 1));
    float fl = fmin(floor(p), fmax((float)(n - 2), 0.0f));
    *f = p - fl;
    return (int)fl;
}

// Trilinear lookup at continuous index p; dims.w offsets the grid in a shared buffer.
inline float sample_grid(__global const float *g, vec3 p, int4 dims) {
    float fx, fy, fz;
    int ix = tap(p.x, dims.x, &fx), iy = tap(p.y, dims.y, &fy), iz = tap(p.z, dims.z, &fz);
    int sx = dims.x > 1 ? 1 : 0, sy = dims.y > 1 ? dims.x : 0, sz = dims.z > 1 ? dims.x * dims.y : 0;
    int b = dims.w + (iz * dims.y + iy) * dims.x + ix;
    float c00 = mix(g[b], g[b + sx], fx);
    float c10 = mix(g[b + sy], g[b + sy + sx], fx);
    float c01 = mix(g[b + sz], g[b + sz + sx], fx);
    float c11 = mix(g[b + sz + sy], g[b + sz + sy + sx], fx);
    return mix(mix(c00, c10, fy), mix(c01, c11, fy), fz);
}

inline float4 sample_grid4(__global const float4 *g, vec3 p, int4 dims) {
    float fx, fy, fz;
    int ix = tap(p.x, dims.x, &fx), iy = tap(p.y, dims.y, &fy), iz = tap(p.z, dims.z, &fz);
    int sx = dims.x > 1 ? 1 : 0, sy = dims.y > 1 ? dims.x : 0, sz = dims.z > 1 ? dims.x * dims.y : 0;
    int b = dims.w + (iz * dims.y + iy) * dims.x + ix;
    float4 c00 = mix(g[b], g[b + sx], fx);
    float4 c10 = mix(g[b + sy], g[b + sy + sx], fx);
    float4 c01 = mix(g[b + sz], g[b + sz + sx], fx);
    float4 c11 = mix(g[b + sz + sy], g[b + sz + sy + sx], fx);
    return mix(mix(c00, c10, fy), mix(c01, c11, fy), fz);
}

// Extinction seen by shadow rays: sigma_t * the paper's attenuation curve of density.
inline float shadow_extinction(__global const Volume *v, float rho) {
    float e = v->surf.w == 1.0f ? rho : exp2(v->surf.w * log2(fmax(rho, 1e-30f)));
    return (v->wmax.w != 0.0f || rho <= 0.0f) ? 0.0f : v->albedo.w * v->surf.z * e;  // "add" media do not shadow
}

// Extinction seen by eye rays.
inline float eye_extinction(__global const Volume *v, float rho) {
    return v->wmax.w != 0.0f ? 0.0f : v->albedo.w * rho;
}
