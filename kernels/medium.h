#pragma once
// The medium at a point, for every kernel: extinction seen by eye rays and by shadow rays
// (the paper's attenuation curve), and the radiance it emits from its channels. Scattering
// is the record's albedo and phase (shade.h, phase.h). The NumPy twin is render/medium.py;
// emission types are render/emission.py's: j(x) = E(x) (k0 + k1 density).
#include "common.h"

// E(x), by the record's emit_source (render/emission.py SOURCES)
#define EMIT_NONE 0
#define EMIT_CONSTANT 1
#define EMIT_TABLE 2
#define EMIT_CHANNEL 3

// How a volume's grids are reconstructed between voxel centres, by its filter_type
// (render/scene.py FILTERS): trilinear (8 voxels), or tricubic Catmull-Rom (64 voxels,
// clamped at 0; exact for fields up to quadratic, where trilinear is exact for linear ones)
#define FILTER_TRILINEAR 0
#define FILTER_CATMULL_ROM 1

// shadow_extinction with the curve's power applied only when `curve` (atten_exponent != 1),
// a constant in the light sweep's kernels: a vectorised branch costs both of its paths.
// Fields are read before the selects: a load under a condition keeps PoCL from vectorising.
INLINE float shadow_extinction_n(__global const Volume *v, float rho, int curve) {
    float k = v->sigma_t * v->atten_scale, a = v->atten_exponent;
    int shadows = v->blend == 0.0f;  // "add" media do not shadow
    float e = curve ? pow_pos(fmax(rho, 1e-30f), a) : rho;
    return (shadows && rho > 0.0f) ? k * e : 0.0f;
}

// A volume's shadow extinction per unit of the attenuation curve's density: 0 for "add"
// media, which do not shadow.
INLINE float shadow_scale(__global const Volume *v) {
    return v->blend == 0.0f ? v->sigma_t * v->atten_scale : 0.0f;
}

// Extinction seen by shadow rays at 8 densities, given shadow_scale k and the curve's
// exponent a (kernels that vectorise by hand, and loops that read them once).
INLINE float8 shadow_extinction8_of(float8 rho, float k, float a, int curve) {
    float8 e = curve ? pow_pos8(fmax(rho, 1e-30f), a) : rho;
    return select((float8)0.0f, k * e, rho > 0.0f);
}

INLINE float8 shadow_extinction8(__global const Volume *v, float8 rho, int curve) {
    return shadow_extinction8_of(rho, shadow_scale(v), v->atten_exponent, curve);
}

// Extinction seen by shadow rays: sigma_t * the paper's attenuation curve of density.
INLINE float shadow_extinction(__global const Volume *v, float rho) {
    return shadow_extinction_n(v, rho, v->atten_exponent != 1.0f);
}

// Extinction seen by eye rays per unit density ("add" media do not absorb).
INLINE float eye_extinction(__global const Volume *v, float rho) {
    return v->blend != 0.0f ? 0.0f : v->sigma_t * rho;
}

INLINE int emits(__global const Volume *v) { return v->emit_source != EMIT_NONE; }

// The channels emission reads at 8 lanes, sampled where the density was: corners c of the
// density grid (whose float index is v->offset) moved to each channel's place.
typedef struct { float8 rho, temperature, r, g, b; } Channels8;

INLINE float8 tri8_at(__global const float *g, Corners8 c, int off) {
#define ROW8(o) mix(GATHER8(g, c.b, (o) + off), GATHER8(g, c.b, (o) + off + c.sx), c.fx)
    return mix(mix(ROW8(0), ROW8(c.sy), c.fy), mix(ROW8(c.sz), ROW8(c.sz + c.sy), c.fy), c.fz);
#undef ROW8
}

// rho: the density at the lanes (already sampled by the caller); the others 0 where absent
// (a colour table's temperature is not interpolated: grid_emission8)
INLINE Channels8 emission_channels8(__global const Volume *v, __global const float *grids, Corners8 c, float8 rho) {
    Channels8 ch = {rho, 0.0f, 0.0f, 0.0f, 0.0f};
    int n = v->dims[0] * v->dims[1] * v->dims[2], at = -v->offset;
    if (v->emit_source == EMIT_CHANNEL) {
        ch.r = tri8_at(grids, c, at + v->emission);
        ch.g = tri8_at(grids, c, at + v->emission + n);
        ch.b = tri8_at(grids, c, at + v->emission + 2 * n);
    }
    return ch;
}

// Emitted radiance per world unit (r, g, b) at 8 lanes from their channels: E (k0 + k1 rho),
// E from the colour table (linear in temperature, nothing below its first sample), the
// emission channel or 1.
INLINE void medium_emission8(__global const Volume *v, __global const float4 *tables, Channels8 ch, float8 *jr,
                             float8 *jg, float8 *jb) {
    float8 er = 1.0f, eg = 1.0f, eb = 1.0f;
    int src = v->emit_source;
    if (src == EMIT_TABLE) {
        // tap8's row and weight by operators (its clamp and min are calls: common.h, lerp)
        int n = v->table_count;
        float8 x = (ch.temperature - v->table_t0) * v->table_inv_dt;
        float8 p = x > 0.0f ? x : 0.0f;
        p = p < (float)(n - 1) ? p : (float)(n - 1);
        int8 i = convert_int8(p);
        i = i < n - 2 ? i : n - 2;  // n >= 2 (render/blackbody.py, SAMPLES)
        float8 f = p - convert_float8(i);
        __global const float4 *t = tables + v->table;
        // lane l's row, linear between samples, 0 below the table
#define TABLE_LANE(l)                                                                      \
        {                                                                                  \
            float4 m = lerp4(t[i.s##l], t[i.s##l + 1], (float4)(f.s##l));                  \
            m = x.s##l < 0.0f ? (float4)(0.0f) : m;                                        \
            er.s##l = m.x;                                                                 \
            eg.s##l = m.y;                                                                 \
            eb.s##l = m.z;                                                                 \
        }
        TABLE_LANE(0) TABLE_LANE(1) TABLE_LANE(2) TABLE_LANE(3)
        TABLE_LANE(4) TABLE_LANE(5) TABLE_LANE(6) TABLE_LANE(7)
#undef TABLE_LANE
    } else if (src == EMIT_CHANNEL) {
        er = ch.r;
        eg = ch.g;
        eb = ch.b;
    }
    float on = src == EMIT_NONE ? 0.0f : 1.0f;
    *jr = on * er * (v->emit_k0[0] + v->emit_k1[0] * ch.rho);
    *jg = on * eg * (v->emit_k0[1] + v->emit_k1[1] * ch.rho);
    *jb = on * eb * (v->emit_k0[2] + v->emit_k1[2] * ch.rho);
}

// Emitted radiance per world unit (r, g, b) at 8 lanes of a volume's grids, at corners c
// of its density grid (rho: the lanes' density, sampled by the caller); `trilinear` 0: only
// the 4 corners of c's lower slice (the slice compositor's bilinear planes; a constant,
// so that code is not generated). A colour table's emission is the medium's at each
// corner's voxel, then interpolated: the black body is steep (13 % of radiance per 1 % of
// temperature at 1700 K), so the table at a temperature interpolated between voxels is
// far from both voxels' (the bench's fireball at 96^3: 11 % from raytrace of its particles
// against 3.9 %: docs/explosion.md). The other sources interpolate their channels (the
// emission is linear in them).
INLINE void grid_emission8(__global const Volume *v, __global const float4 *tables, __global const float *grids,
                           Corners8 c, float8 rho, int trilinear, float8 *jr, float8 *jg, float8 *jb) {
    if (v->emit_source != EMIT_TABLE) {
        medium_emission8(v, tables, emission_channels8(v, grids, c, rho), jr, jg, jb);
        return;
    }
    int at = v->temperature - v->offset;
    float8 sr = 0.0f, sg = 0.0f, sb = 0.0f, gx = 1.0f - c.fx, gy = 1.0f - c.fy;
    float8 gz = trilinear ? 1.0f - c.fz : 1.0f;
#define CORNER_EMISSION(o, weight)                                                                  \
    {                                                                                               \
        Channels8 ch = {GATHER8(grids, c.b, o), GATHER8(grids, c.b, (o) + at), 0.0f, 0.0f, 0.0f};  \
        float8 er, eg, eb, w = (weight);                                                            \
        medium_emission8(v, tables, ch, &er, &eg, &eb);                                             \
        sr += w * er;                                                                               \
        sg += w * eg;                                                                               \
        sb += w * eb;                                                                               \
    }
    CORNER_EMISSION(0, gx * gy * gz) CORNER_EMISSION(c.sx, c.fx * gy * gz)
    CORNER_EMISSION(c.sy, gx * c.fy * gz) CORNER_EMISSION(c.sy + c.sx, c.fx * c.fy * gz)
    if (trilinear) {
        CORNER_EMISSION(c.sz, gx * gy * c.fz) CORNER_EMISSION(c.sz + c.sx, c.fx * gy * c.fz)
        CORNER_EMISSION(c.sz + c.sy, gx * c.fy * c.fz) CORNER_EMISSION(c.sz + c.sy + c.sx, c.fx * c.fy * c.fz)
    }
#undef CORNER_EMISSION
    *jr = sr;
    *jg = sg;
    *jb = sb;
}

// A volume's density at 8 continuous index points of its grid (the channel buffer `grids`),
// reconstructed by its filter.
INLINE float8 grid_density8(__global const Volume *v, __global const float *grids, float8 px, float8 py, float8 pz) {
    if (v->filter == FILTER_CATMULL_ROM)
        return sample_grid8_cubic(grids, px, py, pz, grid_of(v));
    return sample_grid8(grids, px, py, pz, grid_of(v));
}

// Emitted radiance per world unit (r, g, b) at 8 lanes from a volume's cubic taps t
// (common.h, FOR_TAPS8): the medium's emission at each tap's voxel (what the colour
// table's steepness needs, as grid_emission8's corners), then their sum, clamped at 0.
INLINE void emission_taps8(__global const Volume *v, __global const float4 *tables, __global const float *grids,
                           const Taps8 *taps, int outer, float8 *jr, float8 *jg, float8 *jb) {
    int n = v->dims[0] * v->dims[1] * v->dims[2], t = v->temperature - v->offset, e = v->emission - v->offset;
    int hot = v->emit_source == EMIT_TABLE, coloured = v->emit_source == EMIT_CHANNEL;
    float8 sr = 0.0f, sg = 0.0f, sb = 0.0f;
    FOR_TAPS8(taps, outer, {
        Channels8 ch = {GATHER8(grids, index, 0), 0.0f, 0.0f, 0.0f, 0.0f};
        if (hot)
            ch.temperature = GATHER8(grids, index, t);
        if (coloured) {
            ch.r = GATHER8(grids, index, e);
            ch.g = GATHER8(grids, index, e + n);
            ch.b = GATHER8(grids, index, e + 2 * n);
        }
        float8 er, eg, eb;
        medium_emission8(v, tables, ch, &er, &eg, &eb);
        sr += weight * er;
        sg += weight * eg;
        sb += weight * eb;
    })
    *jr = sr > 0.0f ? sr : 0.0f;
    *jg = sg > 0.0f ? sg : 0.0f;
    *jb = sb > 0.0f ? sb : 0.0f;
}

// Emitted radiance per world unit (r, g, b) at 8 continuous index points of a volume's
// grids, rho the density there (grid_density8), reconstructed by its filter: trilinear as
// grid_emission8 takes it, or tricubic (emission_taps8).
INLINE void volume_emission8(__global const Volume *v, __global const float4 *tables, __global const float *grids,
                             float8 px, float8 py, float8 pz, float8 rho, float8 *jr, float8 *jg, float8 *jb) {
    Grid d = grid_of(v);
    if (v->filter != FILTER_CATMULL_ROM) {
        grid_emission8(v, tables, grids, corners8(px, py, pz, d), rho, 1, jr, jg, jb);
        return;
    }
    Taps8 t;
    cubic_taps8(px, py, pz, d, &t);
    emission_taps8(v, tables, grids, &t, 4, jr, jg, jb);
}

// Whether a sample of the volume depends on its density (or the sweep's records of it):
// not where nothing absorbs or scatters (sigma_t 0) and the emission does not grow with
// density (k1 0): a bolt's emission channel alone.
INLINE int reads_records(__global const Volume *v) {
    return v->sigma_t > 0.0f || v->emit_k1[0] > 0.0f || v->emit_k1[1] > 0.0f || v->emit_k1[2] > 0.0f;
}
