#pragma once
// Shared math and the volume record. Layout of Volume must match render/gpu_scene.py
// (VOLUME_DTYPE): only float4/int4 members, so host and device agree without padding rules.

// Every helper is forced inline: PoCL vectorises a kernel only when no call is left in it.
#define INLINE static inline __attribute__((always_inline))

// A float16 handed to a function (a segment's record, a row of 16 voxels) makes clang warn
// at every build, on a CPU without AVX-512, that its ABI changes: printed to the user's
// terminal on a first run. The helpers are inlined and the builtins are built for the same
// CPU, so no ABI is crossed.
#ifdef __clang__
#pragma clang diagnostic ignored "-Wpsabi"
#endif

#define LOG2E 1.4426950408889634f

// Square root as one instruction: PoCL 3.0's builtins (sqrt, fmax, select, clamp ...) are
// calls, and a call keeps PoCL from vectorising a kernel and spills every live register
// (docs/multiscatter.md); clang's builtin is the instruction, correctly rounded as sqrt.
// Oclgrind (21.10) cannot run the llvm.sqrt intrinsic the builtin becomes: there, sqrt.
#if defined(__clang__) && !defined(OCLGRIND)
#define sqrt_inline __builtin_sqrtf
#else
#define sqrt_inline sqrt
#endif

// 2^x for |x| <= 126: branch-free polynomial, ~2e-7 relative error; much cheaper than
// exp() on PoCL. Flushes to 2^-126 below (no denormals deep in clouds). Defined for float
// and, for kernels that vectorise by hand (8 pixels per work-item), float8.
// The fit of 2^f on [0, 1) is exact at both ends (exp(0) = 1: empty space stays
// transparent), relative error 2.0e-07.
#define DEFINE_EXP2(name, N)                                                               \
    INLINE float##N name(float##N x) {                                                     \
        x = x > -126.0f ? x : -126.0f; /* clamp (a call), NaN to -126 as clamp */       \
        x = x < 126.0f ? x : 126.0f;                                                       \
        int##N i = convert_int##N(x);                                                      \
        i = x < convert_float##N(i) ? i - 1 : i; /* floor, cheaper than the builtin */       \
        float##N f = x - convert_float##N(i);                                              \
        float##N p = 1.87831768e-03f;                                                      \
        p = p * f + 8.99005681e-03f;                                                       \
        p = p * f + 5.58231920e-02f;                                                       \
        p = p * f + 2.40156129e-01f;                                                       \
        p = p * f + 6.93152308e-01f;                                                       \
        p = p * f + 1.00000000e+00f;                                                       \
        return p * as_float##N((i + 127) << 23);                                           \
    }
DEFINE_EXP2(exp2_fast, )
DEFINE_EXP2(exp2_fast8, 8)

// exp(-x) for x >= 0
INLINE float exp_neg(float x) { return exp2_fast(-x * LOG2E); }
INLINE float8 exp_neg8(float8 x) { return exp2_fast8(-x * LOG2E); }

// log2(x) for x > 0 from the float's exponent and a polynomial of its mantissa (absolute
// error 7e-7): the builtin is a call, and a call keeps PoCL from vectorising a kernel.
#define DEFINE_LOG2(name, N)                                                               \
    INLINE float##N name(float##N x) {                                                     \
        int##N bits = as_int##N(x);                                                        \
        float##N e = convert_float##N(((bits >> 23) & 255) - 127);                         \
        float##N t = as_float##N((bits & 0x7fffff) | 0x3f800000) - 1.0f;                   \
        float##N q = 1.52510498e-02f;                                                      \
        q = q * t - 7.83569142e-02f;                                                       \
        q = q * t + 1.92307100e-01f;                                                       \
        q = q * t - 3.24294865e-01f;                                                       \
        q = q * t + 4.72893397e-01f;                                                       \
        q = q * t - 7.20458269e-01f;                                                       \
        q = q * t + 1.44265926e+00f;                                                       \
        return e + q * t;                                                                  \
    }
DEFINE_LOG2(log2_pos, )
DEFINE_LOG2(log2_pos8, 8)

// x^p for x > 0 (results between 2^-126 and 2^126)
INLINE float pow_pos(float x, float p) { return exp2_fast(p * log2_pos(x)); }
INLINE float8 pow_pos8(float8 x, float p) { return exp2_fast8(p * log2_pos8(x)); }

// floor and ceil to int for |x| < 2^31: truncation corrected by one. PoCL's floor, ceil
// and rounding conversions are a dozen instructions each, with branches.
#define DEFINE_ROUNDING(N)                                                                 \
    INLINE int##N floor_int##N(float##N x) {                                               \
        int##N i = convert_int##N(x);                                                      \
        return select(i, i - 1, convert_float##N(i) > x);                                  \
    }                                                                                      \
    INLINE int##N ceil_int##N(float##N x) {                                                \
        int##N i = convert_int##N(x);                                                      \
        return select(i, i + 1, convert_float##N(i) < x);                                  \
    }
DEFINE_ROUNDING()
DEFINE_ROUNDING(4)

// Steps over a span of x step lengths: ceil(x) and at least 1, with x within STEP_SLACK of
// a whole number taken as that number: a ray along a box's axis crosses it in a whole
// number of voxels, which float32 and float64 round either way (render/reference.py,
// step_count: the kernels and their twins take the same steps).
#define STEP_SLACK 1e-4f
INLINE float step_count(float x) { return fmax(ceil(x - STEP_SLACK), 1.0f); }

// (1 - exp(-x)) / x, stable for small x: the weight of a constant source over a segment
// of optical depth x (exact integral of a homogeneous segment), 8 lanes; tr = exp(-x).
INLINE float8 segment_weight8(float8 x, float8 tr) {
    return select(1.0f - 0.5f * x, (1.0f - tr) / x, x > 1e-3f);
}

// A volume's record. Scalar fields only: a vector-typed load inside a kernel stops PoCL
// from vectorising it. Layout matches render/gpu_scene.py (VOLUME_DTYPE).
typedef struct {
    float w2i[12];      // world -> continuous voxel index (voxel centre i at i), 3x4 row-major
    float i2w[12];      // continuous voxel index -> world
    float wmin[3];      // world AABB of the (rotated) box
    float voxel;        // smallest voxel size (world units)
    float wmax[3];
    float blend;        // 0 "over", 1 "add"
    int dims[3];        // nx, ny, nz
    int offset;         // index of voxel (0,0,0) in the concatenated grids
    float albedo[3];    // single-scattering albedo
    float sigma_t;      // extinction per world unit at density 1
    float emit_k0[3];   // emission E(x) * (k0 + k1 density): render/emission.py
    float Kd;
    float Ks, Shi;
    float atten_scale, atten_exponent;  // shadow attenuation curve
    float lobe_type[4]; // phase lobes: kernel codes (render/phase.py LOBES)
    float lobe_g[4];
    float lobe_w[4];    // normalised weights, 0 for unused lobes
    int occ[3];         // occupancy bricks along x, y, z
    int occ_offset;     // index of brick (0,0,0) in the concatenated occupancy grids
    float emit_k1[3];
    int emit_source;    // what E(x) is: EMIT_* (medium.h)
    int temperature;    // float index of the temperature channel in the channel buffer, -1: none
    int emission;       // the same for the emission channel (3 grids, r, g, b), -1: none
    int table, table_count;  // the colour table: float4 samples table .. table + count - 1
    float table_t0, table_inv_dt;  // sample i at table_t0 + i / table_inv_dt kelvin
    int filter;         // how the grids are reconstructed between voxels: FILTER_* (medium.h)
    int pad[5];
} Volume;

// The distance between adjacent channels of a record (1), as a value that is not a
// constant until PoCL specialises a kernel for its local size, after the optimisation pass
// that runs LLVM's SLP vectoriser: adjacent channels it would fuse into a float4 access,
// which stops the loop vectoriser; these stay scalar and become interleaved vector
// accesses there.
INLINE int channel_stride(void) { return get_local_size(0) > 1 ? 1 : (int)get_local_size(0); }  // not min: a call

// A grid's extent and place in a shared buffer.
typedef struct { int nx, ny, nz, off; } Grid;

INLINE Grid grid_of(__global const Volume *v) {
    Grid g = {v->dims[0], v->dims[1], v->dims[2], v->offset};
    return g;
}

// Occupancy: one byte per brick of OCC_BRICK^3 voxels, set when any voxel that a sample
// inside the brick interpolates from (the brick grown by one voxel) has density > 0.
#define OCC_BRICK 8
#define OCC_SHIFT 3  // log2(OCC_BRICK): a shift, not a signed division, where indices are >= 0

// Whether a brick holding any of voxels u0 .. u1 (0 <= u0 <= u1, k, w >= 0) of row w on slice k is
// occupied, for kernels that work plane by plane: k along the plane's axis, u and w in the
// plane, bstr = the occupancy grid's brick strides along (axis, u, w). A sample whose
// lower taps all lie in unoccupied bricks reads density 0 only (its upper taps are one
// voxel on, inside the grown brick), so plane kernels skip it and change nothing.
INLINE int occupied_row(__global const Volume *v, __global const uchar *occ, int4 bstr, int k, int u0, int u1,
                        int w) {
    __global const uchar *o = occ + v->occ_offset + (k >> OCC_SHIFT) * bstr.x + (w >> OCC_SHIFT) * bstr.z;
    for (int b = u0 >> OCC_SHIFT; b <= u1 >> OCC_SHIFT; ++b)
        if (o[b * bstr.y]) return 1;
    return 0;
}

// Points and directions are structs of three floats, not float3: PoCL vectorises a kernel
// across work-items only when its body is scalar code (docs/pocl-notes.md, section 1).
typedef struct { float x, y, z; } vec3;

INLINE vec3 v3(float x, float y, float z) { vec3 r = {x, y, z}; return r; }
INLINE vec3 vadd(vec3 a, vec3 b) { return v3(a.x + b.x, a.y + b.y, a.z + b.z); }
INLINE vec3 vsub(vec3 a, vec3 b) { return v3(a.x - b.x, a.y - b.y, a.z - b.z); }
INLINE vec3 vmul(vec3 a, float s) { return v3(a.x * s, a.y * s, a.z * s); }
INLINE vec3 vmad(vec3 a, vec3 d, float t) { return v3(a.x + d.x * t, a.y + d.y * t, a.z + d.z * t); }
INLINE float vdot(vec3 a, vec3 b) { return a.x * b.x + a.y * b.y + a.z * b.z; }
INLINE float vlen(vec3 a) { return sqrt_inline(vdot(a, a)); }
INLINE vec3 vnorm(vec3 a) { return vmul(a, 1.0f / sqrt_inline(vdot(a, a))); }  // PoCL's rsqrt, inline
INLINE vec3 vxyz(float4 a) { return v3(a.x, a.y, a.z); }
// Per-component select: a vec3-valued ?: (or a vec3 assigned in a branch) leaves the
// {<2 x float>, float} pieces of the x86-64 struct ABI in the kernel, which PoCL cannot
// vectorise; scalar selects it can.
INLINE vec3 vsel(int c, vec3 a, vec3 b) { return v3(c ? a.x : b.x, c ? a.y : b.y, c ? a.z : b.z); }
INLINE float vget(vec3 a, int axis) { return axis == 0 ? a.x : (axis == 1 ? a.y : a.z); }

// Continuous index point from (slice k along axis a, in-plane u, v along the other two
// axes in x, y, z order: work-item dimension 0 then walks the smallest stride in memory).
INLINE vec3 compose(int a, float k, float u, float v) {
    // scalar selects: a vec3 through ?: keeps PoCL from vectorising a kernel
    return v3(a == 0 ? k : u, a == 0 ? u : (a == 1 ? k : v), a == 2 ? k : v);
}

// m: 3x4 row-major affine
INLINE vec3 affine(__global const float *m, vec3 p) {
    return v3(m[0] * p.x + m[1] * p.y + m[2] * p.z + m[3],
              m[4] * p.x + m[5] * p.y + m[6] * p.z + m[7],
              m[8] * p.x + m[9] * p.y + m[10] * p.z + m[11]);
}

INLINE vec3 lin3(__global const float *m, vec3 p) {
    return v3(m[0] * p.x + m[1] * p.y + m[2] * p.z,
              m[4] * p.x + m[5] * p.y + m[6] * p.z,
              m[8] * p.x + m[9] * p.y + m[10] * p.z);
}

// Ray (o + t d, index space) against the box [-0.5, n - 0.5]^3: (entry, exit) t, entry >
// exit if missed. Division by a zero component gives +-inf, which min/max handle.
INLINE float2 box_hit(vec3 o, vec3 d, Grid g) {
    float ax = (-0.5f - o.x) / d.x, bx = (g.nx - 0.5f - o.x) / d.x;
    float ay = (-0.5f - o.y) / d.y, by = (g.ny - 0.5f - o.y) / d.y;
    float az = (-0.5f - o.z) / d.z, bz = (g.nz - 0.5f - o.z) / d.z;
    float t0 = fmax(fmax(fmin(ax, bx), fmin(ay, by)), fmin(az, bz));
    float t1 = fmin(fmin(fmax(ax, bx), fmax(ay, by)), fmax(az, bz));
    return (float2)(t0, t1);
}

INLINE int inside_box(vec3 p, Grid g) {
    return p.x >= -0.5f && p.y >= -0.5f && p.z >= -0.5f &&
           p.x <= g.nx - 0.5f && p.y <= g.ny - 0.5f && p.z <= g.nz - 0.5f;
}

// One axis of a clamped linear lookup: lower tap index and weight of the upper tap, the
// value within half a voxel of a face being the face voxel's.
INLINE int tap(float p, int n, float *f) {
    p = clamp(p, 0.0f, (float)(n - 1));
    // p >= 0: truncation is floor. Integer min/max: with float ones, two taps in a kernel
    // tip LLVM's cost model into leaving it scalar.
    int i = min((int)p, max(n - 2, 0));
    *f = p - (float)i;
    return i;
}

// mix(a, b, t) as operators, to its bits (the product rounded apart, not fused with the
// sum: two statements). PyPI's PoCL calls its builtins (mix, fmax, vloadn, ...) in hot
// loops instead of inlining them (docs/pocl-notes.md, section 1).
#define DEFINE_LERP(N)                                                                     \
    INLINE float##N lerp##N(float##N a, float##N b, float##N t) {                          \
        float##N p = (b - a) * t;                                                          \
        return a + p;                                                                      \
    }
DEFINE_LERP()
DEFINE_LERP(4)
DEFINE_LERP(8)
DEFINE_LERP(16)

// tap for 8 lanes (kernels that vectorise by hand), clamped by operators: PyPI's PoCL
// calls vector clamp and min (the warp of 1600x1200 pixels took twice as long: docs/explosion.md)
INLINE int8 tap8(float8 p, int n, float8 *f) {
    float hi = (float)(n - 1);
    p = p > 0.0f ? p : 0.0f;
    p = p < hi ? p : hi;
    int8 i = convert_int8(p), top = (int8)(max(n - 2, 0));
    i = i < top ? i : top;
    *f = p - convert_float8(i);
    return i;
}

// The eight voxels of a trilinear lookup at continuous index p in grid d: the first's
// index, the steps to the others along x, y, z, and the weights of the upper ones.
typedef struct { int b, sx, sy, sz; float fx, fy, fz; } Corners;

INLINE Corners corners(vec3 p, Grid d) {
    Corners c;
    int ix = tap(p.x, d.nx, &c.fx), iy = tap(p.y, d.ny, &c.fy), iz = tap(p.z, d.nz, &c.fz);
    c.sx = d.nx > 1 ? 1 : 0;
    c.sy = d.ny > 1 ? d.nx : 0;
    c.sz = d.nz > 1 ? d.nx * d.ny : 0;
    c.b = d.off + (iz * d.ny + iy) * d.nx + ix;
    return c;
}

// Trilinear blend of grid g (float or float4 elements) at corners c.
#define TRILINEAR(g, c)                                                                           \
    mix(mix(mix(g[c.b], g[c.b + c.sx], c.fx), mix(g[c.b + c.sy], g[c.b + c.sy + c.sx], c.fx), c.fy), \
        mix(mix(g[c.b + c.sz], g[c.b + c.sz + c.sx], c.fx),                                     \
            mix(g[c.b + c.sz + c.sy], g[c.b + c.sz + c.sy + c.sx], c.fx), c.fy), c.fz)

INLINE float sample_grid(__global const float *g, vec3 p, Grid d) {
    Corners c = corners(p, d);
    return TRILINEAR(g, c);
}

// m[t + off] for the 8 lanes of index vector t.
#define GATHER8(m, t, off)                                                                     \
    (float8)(m[t.s0 + (off)], m[t.s1 + (off)], m[t.s2 + (off)], m[t.s3 + (off)],               \
             m[t.s4 + (off)], m[t.s5 + (off)], m[t.s6 + (off)], m[t.s7 + (off)])

// lin3(), affine() and inside_box() for 8 lanes (kernels that vectorise by hand).
INLINE void lin8(__global const float *m, float8 x, float8 y, float8 z, float8 *px, float8 *py, float8 *pz) {
    *px = m[0] * x + m[1] * y + m[2] * z;
    *py = m[4] * x + m[5] * y + m[6] * z;
    *pz = m[8] * x + m[9] * y + m[10] * z;
}

INLINE void affine8(__global const float *m, float8 x, float8 y, float8 z, float8 *px, float8 *py, float8 *pz) {
    lin8(m, x, y, z, px, py, pz);
    *px += m[3];
    *py += m[7];
    *pz += m[11];
}

INLINE int8 inside_box8(float8 px, float8 py, float8 pz, Grid g) {
    return px >= -0.5f && py >= -0.5f && pz >= -0.5f && px <= g.nx - 0.5f && py <= g.ny - 0.5f && pz <= g.nz - 0.5f;
}

// corners() for 8 continuous index points (kernels that vectorise by hand).
typedef struct { int8 b; int sx, sy, sz; float8 fx, fy, fz; } Corners8;

INLINE Corners8 corners8(float8 px, float8 py, float8 pz, Grid d) {
    Corners8 c;
    c.b = d.off + (tap8(pz, d.nz, &c.fz) * d.ny + tap8(py, d.ny, &c.fy)) * d.nx + tap8(px, d.nx, &c.fx);
    c.sx = d.nx > 1 ? 1 : 0;
    c.sy = d.ny > 1 ? d.nx : 0;
    c.sz = d.nz > 1 ? d.nx * d.ny : 0;
    return c;
}

// sample_grid at 8 continuous index points.
INLINE float8 sample_grid8(__global const float *g, float8 px, float8 py, float8 pz, Grid d) {
    Corners8 c = corners8(px, py, pz, d);
#define ROW8(o) mix(GATHER8(g, c.b, o), GATHER8(g, c.b, (o) + c.sx), c.fx)
    return mix(mix(ROW8(0), ROW8(c.sy), c.fy), mix(ROW8(c.sz), ROW8(c.sz + c.sy), c.fy), c.fz);
#undef ROW8
}

// Catmull-Rom weights of the taps at -1, 0, 1, 2 for the fractions f between taps 0 and 1.
INLINE void cubic_weights8(float8 f, float8 *w0, float8 *w1, float8 *w2, float8 *w3) {
    *w0 = ((-0.5f * f + 1.0f) * f - 0.5f) * f;
    *w1 = (1.5f * f - 2.5f) * f * f + 1.0f;
    *w2 = ((-1.5f * f + 2.0f) * f + 0.5f) * f;
    *w3 = (0.5f * f - 0.5f) * f * f;
}

// The 4 taps along one axis of a tricubic lookup (8 lanes): voxel indices clamped to the
// grid (the edge voxel repeated, as tap8 clamps the point) and their Catmull-Rom weights.
INLINE void cubic_axis8(float8 p, int n, int8 *i, float8 *w) {
    float8 f;
    int8 i0 = tap8(p, n, &f), top = (int8)(n - 1);
    cubic_weights8(f, w, w + 1, w + 2, w + 3);
    for (int k = 0; k < 4; ++k) {
        int8 j = i0 + (k - 1);
        j = j > 0 ? j : 0;
        i[k] = j < top ? j : top;
    }
}

// The taps of a separable cubic lookup at 8 lanes: along each of three axes a, b, c (a the
// slowest) 4 voxels' offsets in the concatenated grids (index times the axis's stride, a's
// with the grid's own offset) and their weights; FOR_TAPS8 reads `outer` of a's taps (4, or
// 1 where the samples lie on a's voxel planes: the slice compositor's, weight 1).
typedef struct { int8 oa[4], ob[4], oc[4]; float8 wa[4], wb[4], wc[4]; } Taps8;

// The statement (...) once per tap of t, with `index` (int8) of its voxel and its `weight`.
#define FOR_TAPS8(t, outer, ...)                                                               \
    for (int ka_ = 0; ka_ < (outer); ++ka_)                                                    \
        for (int kb_ = 0; kb_ < 4; ++kb_) {                                                    \
            int8 row_ = (t)->oa[ka_] + (t)->ob[kb_];                                           \
            float8 wab_ = (t)->wa[ka_] * (t)->wb[kb_];                                         \
            for (int kc_ = 0; kc_ < 4; ++kc_) {                                                \
                int8 index = row_ + (t)->oc[kc_];                                              \
                float8 weight = wab_ * (t)->wc[kc_];                                           \
                __VA_ARGS__;                                                                   \
            }                                                                                  \
        }

// The 64 taps of a tricubic (Catmull-Rom) lookup in grid d at 8 continuous index points
// (a = z, b = y, c = x), into t. Taps go by pointer: PoCL keeps each copy for every
// work-item of a work-group, and copies by value overflowed a thread's stack (docs/pocl-notes.md, 16).
INLINE void cubic_taps8(float8 px, float8 py, float8 pz, Grid d, Taps8 *t) {
    cubic_axis8(px, d.nx, t->oc, t->wc);
    cubic_axis8(py, d.ny, t->ob, t->wb);
    cubic_axis8(pz, d.nz, t->oa, t->wa);
    for (int k = 0; k < 4; ++k) {
        t->oa[k] = d.off + t->oa[k] * (d.ny * d.nx);
        t->ob[k] = t->ob[k] * d.nx;
    }
}

// The sum of grid g's taps t (FOR_TAPS8), clamped at 0 (the cubic's lobes overshoot below
// a steep edge; a density or radiance is not negative).
INLINE float8 sample_taps8(__global const float *g, const Taps8 *t, int outer) {
    float8 s = 0.0f;
    FOR_TAPS8(t, outer, s += weight * GATHER8(g, index, 0))
    return s > 0.0f ? s : 0.0f;
}

// Tricubic (Catmull-Rom) lookup at 8 continuous index points, clamped at 0.
INLINE float8 sample_grid8_cubic(__global const float *g, float8 px, float8 py, float8 pz, Grid d) {
    Taps8 t;
    cubic_taps8(px, py, pz, d, &t);
    return sample_taps8(g, &t, 4);
}

// A store nothing reads soon (a grid larger than the caches, read by a later pass): where
// clang targets x86 and p is aligned, a streaming store, which saves reading each line
// before writing it; evaluates to whether it stored (else the caller stores as usual).
#if defined(__clang__) && defined(__x86_64__)
#define STREAM_STORE(type, value, p) \
    ((((size_t)(p) & (sizeof(type) - 1)) == 0) ? (__builtin_nontemporal_store((value), (__global type *)(p)), 1) : 0)
#else
#define STREAM_STORE(type, value, p) 0
#endif
