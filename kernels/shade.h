#pragma once
// Shading of one sample by one light: the same function serves the light sweep (zbuffer)
// and the shadow-ray reference (raytrace), so the two differ only in how T is found.
// Scalar code throughout (vec3), so the sweep vectorises across voxels.
#include "common.h"
#include "medium.h"
#include "phase.h"

// Light record: pos.w = 0: directional, pos.xyz = direction of travel (unit);
// pos.w = 1: point light at pos.xyz. power.xyz = irradiance (directional) or intensity;
// power.w = a point light's radius squared (irradiance intensity / (d^2 + radius^2)).
// Returns the irradiance at x (unshadowed) and the direction light travels there.
INLINE vec3 light_at(float4 pos, float4 power, vec3 x, vec3 *travel) {
    vec3 r = vsub(x, vxyz(pos));
    float d2 = vdot(r, r);
    d2 = d2 > 1e-12f ? d2 : 1e-12f;  // not fmax, and rsqrt as PoCL's: calls (common.h, sqrt_inline)
    float inv = 1.0f / sqrt_inline(d2);
    int point = pos.w != 0.0f;
    *travel = vsel(point, vmul(r, inv), vxyz(pos));
    float falloff = power.w > 0.0f ? 1.0f / (d2 + power.w) : inv * inv;
    return vmul(vxyz(power), point ? falloff : 1.0f);
}

// d rho / d world = (d index / d world)^T d rho / d index
INLINE vec3 world_gradient(__global const Volume *v, float gx, float gy, float gz) {
    __global const float *m = v->w2i;
    return v3(m[0] * gx + m[4] * gy + m[8] * gz, m[1] * gx + m[5] * gy + m[9] * gz,
              m[2] * gx + m[6] * gy + m[10] * gz);
}

// The world-space density gradient by central differences half a voxel apart
// (render/reference.py, density_gradient) at the centre p (whole numbers) of voxel i of
// the volume: there each of its six trilinear lookups is the mean of the voxel and a
// neighbour (the voxel itself past a face): six loads instead of 48, few enough for PoCL
// to vectorise the sweep's surface kernels.
INLINE vec3 voxel_gradient(__global const Volume *v, __global const float *rho, int i, vec3 p) {
    int x = (int)p.x, y = (int)p.y, z = (int)p.z;
    int nx = v->dims[0], ny = v->dims[1], nz = v->dims[2], sz = nx * ny;
    __global const float *r = rho + v->offset + i;
    float c = r[0];
    float xp = x < nx - 1 ? 0.5f * (c + r[1]) : c, xm = x > 0 ? 0.5f * (c + r[-1]) : c;
    float yp = y < ny - 1 ? 0.5f * (c + r[nx]) : c, ym = y > 0 ? 0.5f * (c + r[-nx]) : c;
    float zp = z < nz - 1 ? 0.5f * (c + r[sz]) : c, zm = z > 0 ? 0.5f * (c + r[-sz]) : c;
    return world_gradient(v, xp - xm, yp - ym, zp - zm);
}

// Weight of the paper's surface terms (eq. 4-6) for normals from the density gradient:
// Kd max(n . L, 0) + Ks max(r . V, 0)^Shi, with n pointing toward lower density, 0 where
// the gradient vanishes. Fields read first, no early return, pow_pos for the builtin pow
// (a call): what PoCL needs to vectorise the sweep's shading kernels with surface terms.
INLINE float surface_terms(__global const Volume *v, vec3 grad, vec3 travel, vec3 to_eye) {
    float kd = v->Kd, ks = v->Ks, shi = v->Shi;
    float gl = vlen(grad);
    int has_normal = gl > 1e-20f;
    vec3 n = vmul(grad, has_normal ? -1.0f / gl : 0.0f);
    float ndl = -vdot(n, travel);
    vec3 r = vmad(travel, n, -2.0f * vdot(travel, n));   // mirror of the incoming light
    float rv = vdot(r, to_eye);
    float spec = rv > 0.0f ? pow_pos(rv, shi) : (shi == 0.0f ? 1.0f : 0.0f);  // pow(0, Shi)
    float w = ndl > 0.0f ? kd * ndl + ks * spec : 0.0f;
    return has_normal ? w : 0.0f;
}

INLINE int has_surface_terms(__global const Volume *v) {
    return v->Kd > 0.0f || v->Ks > 0.0f;
}

// Multiple scattering by octaves (render/multiscatter.py; RenderSettings.multiple_scattering,
// ms = (octaves, a, b, c, d, 0, 0, 0)): octave n scatters a^n as much as single scattering
// (octave 0), sees T^(c^n) toward the light and its phase's lobes have g b^n; the octaves
// beyond the first are weighted by octave_buildup. Their sum comes from a table the host
// makes once a frame (MultipleScattering.sum_table: per volume, SUM_TABLE floats), so a
// point pays one square root and four loads for all octaves together.
// The slice compositor's shading per ray sums them itself (higher_octaves8), from each
// ray's ratios (MultipleScattering.octave_table: per volume, OCTAVE_ROW floats per octave
// n from 1: a^n, c^n, 0, 0, then each lobe's A, C, E, F). Transmittance below MIN_OCTAVE_T
// is taken as it (a finite log).
#define MAX_OCTAVES 8        // render/multiscatter.py
#define MIN_OCTAVE_T 1e-37f  // render/multiscatter.py
#define OCTAVE_ROW (4 + 4 * MAX_LOBES)              // render/multiscatter.py
#define OCTAVE_TABLE ((MAX_OCTAVES - 1) * OCTAVE_ROW)  // floats per volume
#define SUM_MU_CELLS 64  // render/multiscatter.py
#define SUM_SHIFT 21
#define SUM_KEY_MIN 16   // MIN_OCTAVE_T's bits >> SUM_SHIFT
#define SUM_T_NODES 494
#define SUM_TABLE ((SUM_MU_CELLS + 1) * SUM_T_NODES)  // floats per volume

// Octave row's phase at mu from its first `lobes` lobes: A (1 + C mu^2) / (E + F mu)^1.5 each
// (render/phase.py, Phase.coefficients; an unused lobe is 0 / 1).
INLINE float octave_phase(__global const float *row, float mu, int lobes) {
    float p = 0.0f;
#pragma unroll
    for (int k = 0; k < MAX_LOBES; ++k) {
        __global const float *l = row + 4 + 4 * k;
        float d = l[2] + l[3] * mu;
        if (k < lobes) p += l[0] * (1.0f + l[1] * mu * mu) / (d * sqrt_inline(d));
    }
    return p;
}

// The sum over octaves 1 .. octaves - 1 of a^n T^(c^n) p_n(mu) from volume table `sums`
// (render/multiscatter.py, sum_table and its twin tabulated_sum): bilinear in t = sign(mu)
// (1 - sqrt(1 - |mu|)) and in T within the cell its float bits >> SUM_SHIFT pick (T clamped
// to [MIN_OCTAVE_T, 1]). Ternaries, not fabs, min or clamp: calls (common.h, sqrt_inline).
INLINE float octave_sum(__global const float *sums, float mu, float T) {
    float am = mu < 0.0f ? -mu : mu;
    am = am < 1.0f ? am : 1.0f;
    float h = 1.0f - sqrt_inline(1.0f - am);
    float t = ((mu < 0.0f ? -h : h) + 1.0f) * (0.5f * SUM_MU_CELLS);
    int i = (int)t;
    i = i < SUM_MU_CELLS - 1 ? i : SUM_MU_CELLS - 1;
    T = T > MIN_OCTAVE_T ? T : MIN_OCTAVE_T;  // not fmax: a call
    int bits = as_int(T < 1.0f ? T : 1.0f);
    int j = (bits >> SUM_SHIFT) - SUM_KEY_MIN;
    float ft = t - (float)i, fx = (float)(bits & ((1 << SUM_SHIFT) - 1)) * (1.0f / (1 << SUM_SHIFT));
    __global const float *g = sums + i * SUM_T_NODES + j;
    float l0 = g[0] + (g[1] - g[0]) * fx, l1 = g[SUM_T_NODES] + (g[SUM_T_NODES + 1] - g[SUM_T_NODES]) * fx;
    return l0 + (l1 - l0) * ft;
}

// The same sum at 8 lanes of transmittance T for a fixed direction per lane: ratio[(n - 1)
// stride ..] holds a^n p(mu; g b^n) / p(mu) of each lane's ray (the slice compositor's light
// per ray, composite.cl), so the sum is over ratio T^(c^n), times single scattering's light.
INLINE float8 higher_octaves8(float8 T, __global const float *ratio, int stride, float8 ms) {
    float8 lt = log2_pos8(fmax(T, MIN_OCTAVE_T)), sum = 0.0f;
    float cn = 1.0f;
    for (int n = 1; n < (int)ms.s0; ++n) {
        cn *= ms.s3;
        sum += vload8(0, ratio + (n - 1) * stride) * exp2_fast8(cn * lt);
    }
    return sum;
}

// Multiple scattering builds up only where the medium is optically thick around a point:
// the octaves beyond the first are weighted by 1 - exp(-extinction d), the chance that light
// is scattered within d (world units, ms's fifth value) of it; d = 0: no weight (1).
INLINE float octave_buildup(float extinction, float d) { return d > 0.0f ? 1.0f - exp_neg(extinction * d) : 1.0f; }
INLINE float8 octave_buildup8(float8 extinction, float d) {
    return d > 0.0f ? 1.0f - exp_neg8(extinction * d) : (float8)1.0f;
}

// shade_light with the phase's first `lobes` lobes, the surface terms when `surface` (on
// octave 0 alone) and `octaves` of multiple scattering (their sum from the volume's table
// `sums`; `extinction`: the medium's at x, sigma_t density, for octave_buildup; ext may be
// per unit of it): the light sweep passes constants (the material's lobe count,
// has_surface_terms(v), the settings' octaves), because a vectorised branch costs both of
// its paths.
INLINE vec3 shade_light_n(__global const Volume *v, float ext, vec3 x, vec3 to_eye, float4 lpos,
                          float4 lpow, float T, vec3 grad, int lobes, int surface, float8 ms,
                          __global const float *sums, int octaves, float extinction) {
    vec3 travel;
    vec3 E = light_at(lpos, lpow, x, &travel);
    float mu = vdot(travel, to_eye);
    float w = phase_eval_n(v, mu, lobes);
    if (surface) w += surface_terms(v, grad, travel, to_eye);
    float k = ext * T * w;
    if (octaves > 1) k += ext * octave_buildup(extinction, ms.s4) * octave_sum(sums, mu, T);
    return v3(k * v->albedo[0] * E.x, k * v->albedo[1] * E.y, k * v->albedo[2] * E.z);
}

// Radiance source per world unit scattered toward the eye from one light, for extinction
// ext (= sigma_t * density) at world point x, transmittance T from the light, unit
// direction toward the eye `to_eye`, the density gradient (used only with Kd, Ks) and
// multiple scattering ms with the volume's table of their sum `sums` (its octaves at run time).
INLINE vec3 shade_light(__global const Volume *v, float ext, vec3 x, vec3 to_eye,
                        float4 lpos, float4 lpow, float T, vec3 grad, float8 ms, __global const float *sums) {
    return shade_light_n(v, ext, x, to_eye, lpos, lpow, T, grad, MAX_LOBES, has_surface_terms(v), ms, sums,
                         (int)ms.s0, ext);
}

// Voxels optically thick along the light or the eye (issue 20): the transmittance T of
// the light at a voxel's centre (tgrid, the sweep's) stands for all of the voxel the eye
// sees, but where a voxel's optical depth is >> 1 the eye sees only a skin behind the
// voxel's open faces (those toward the eye whose neighbour is thin or outside the box),
// and the light lights only a skin near its own. Along the eye ray the light's optical
// depth is taken linear (its gradient from the neighbours' log T, one-sided at the grid's
// faces: kappa per world unit away from the eye), the ray entering d_e before the centre
// (the open faces' planes, weighted by the flux through each) and leaving half a chord
// after it; the light's T is integrated over that chord of length L against the eye's
// attenuation exactly: T exp(kappa d_e) g(a + b) / g(a), g(x) = (1 - exp(-x)) / x, a = ext
// L, b = kappa L: on a thick face the skin's T_face a / (a + b), single scattering off a
// thick medium, mu_l / (mu_l + mu_v).
// The correction (and the entry at the open faces rather than the centre chord's) is
// weighted by w = 1 - exp(-(a0 - THICK_FROM)) for a centre chord of optical depth a0 above
// THICK_FROM, 0 below (T as it is): the compositor's steps already resolve what a thin
// voxel holds, and an entry off the centre would move a thin voxel's T to first order in
// the light's gradient. |kappa| is at most THICK_KAPPA_PER_EXT ext: a face lit at a cosine
// down to 1 / THICK_KAPPA_PER_EXT, and no more than the voxel's own density can make.
// NumPy twin: render/reference.py, eye_weighted_transmittance.
#define THICK_FROM 0.25f          // a0 below which a voxel keeps T
#define THICK_MIN_T 1e-37f        // T below is taken as it: finite logs (render/reference.py)
#define THICK_KAPPA_PER_EXT 4.0f  // |kappa| <= THICK_KAPPA_PER_EXT ext
#define THICK_MAX_B 60.0f         // |kappa| L <= THICK_MAX_B: the exponentials stay floats
#define THICK_CLOSED 1e-6f        // the weight of the centre's chord where no face is open

// g(x) = (1 - exp(-x)) / x for x >= 0, stable near 0
INLINE float segment_weight1(float x) { return x > 1e-3f ? (1.0f - exp_neg(x)) / x : 1.0f - 0.5f * x; }

// The eye-weighted light transmittance of voxel i (centre p, whole numbers) of volume v
// (density rho, from the channel buffer's start), unit direction toward the eye to_eye
// (world). The neighbours' offsets are 0 past the grid's faces.
INLINE float eye_weighted_transmittance(__global const Volume *v, __global const float *tgrid,
                                        __global const float *rho, int i, vec3 p, vec3 to_eye) {
    __global const float *t = tgrid + i, *r = rho + v->offset + i;
    float T = t[0], ext = eye_extinction(v, r[0]);
    vec3 te = lin3(v->w2i, to_eye);  // index units per world unit toward the eye
    float ax = fabs(te.x), ay = fabs(te.y), az = fabs(te.z);
    float m = fmax(fmax(ax, ay), fmax(az, 1e-30f));  // the centre's chord is 1 / m world units
    if (ext <= THICK_FROM * m) return T;
    int x = (int)p.x, y = (int)p.y, z = (int)p.z;
    int nx = v->dims[0], ny = v->dims[1], sz = nx * ny;
    int xp = x < nx - 1, xm = x > 0, yp = y < ny - 1, ym = y > 0, zp = z < v->dims[2] - 1, zm = z > 0;
    // log2 T's differences as logs of ratios (no overflow: both in [THICK_MIN_T, 1])
#define RATIO(a, b) log2_pos(fmax(t[a], THICK_MIN_T) / fmax(t[b], THICK_MIN_T))
    float gx = RATIO(xp, -xm) / (float)max(xp + xm, 1), gy = RATIO(yp * nx, -ym * nx) / (float)max(yp + ym, 1),
          gz = RATIO(zp * sz, -zm * sz) / (float)max(zp + zm, 1);
#undef RATIO
    // the neighbour toward the eye along each axis: open by its own optical depth, or past the box
    int nbx = te.x > 0.0f ? xp : -xm, nby = te.y > 0.0f ? yp : -ym, nbz = te.z > 0.0f ? zp : -zm;
    float ox = nbx != 0 ? exp_neg(eye_extinction(v, r[nbx]) / m) : 1.0f;
    float oy = nby != 0 ? exp_neg(eye_extinction(v, r[nby * nx]) / m) : 1.0f;
    float oz = nbz != 0 ? exp_neg(eye_extinction(v, r[nbz * sz]) / m) : 1.0f;
    // entry before the centre: face k's plane is 0.5 / |te_k| away, its flux |te_k| open_k
    float open = 0.5f * (ox + oy + oz + THICK_CLOSED) / (ax * ox + ay * oy + az * oz + THICK_CLOSED * m);
    float w = 1.0f - exp_neg(ext / m - THICK_FROM);
    float de = mix(0.5f / m, open, w), len = de + 0.5f / m;
    float kmax = fmin(THICK_KAPPA_PER_EXT * ext, THICK_MAX_B / len);
    float kappa = clamp((gx * te.x + gy * te.y + gz * te.z) / LOG2E, -kmax, kmax);
    float a = ext * len, b = kappa * len;
    // g(a + b) / g(a), with g(x) = exp(-x) g(-x) for a + b < 0
    float l = LOG2E * (kappa * de + fmax(-(a + b), 0.0f)) + log2_pos(segment_weight1(fabs(a + b)) / segment_weight1(a));
    return fmin(fmax(T, THICK_MIN_T) * exp2_fast(w * l), 1.0f);
}

// Unshadowed ambient light scattered per unit extinction.
INLINE vec3 ambient_scatter(__global const Volume *v, float4 ambient) {
    return v3(v->albedo[0] * ambient.x, v->albedo[1] * ambient.y, v->albedo[2] * ambient.z);
}
