#pragma once
// Shading of one sample by one light: the same function serves the light sweep (zbuffer)
// and the shadow-ray reference (raytrace), so the two differ only in how T is found.
// Scalar code throughout (vec3), so the sweep vectorises across voxels.
#include "common.h"
#include "phase.h"

// Light record: pos.w = 0: directional, pos.xyz = direction of travel (unit);
// pos.w = 1: point light at pos.xyz. power.xyz = irradiance (directional) or intensity.
// Returns the irradiance at x (unshadowed) and the direction light travels there.
INLINE vec3 light_at(float4 pos, float4 power, vec3 x, vec3 *travel) {
    vec3 r = vsub(x, vxyz(pos));
    float d2 = fmax(vdot(r, r), 1e-12f);
    float inv = rsqrt(d2);
    int point = pos.w != 0.0f;
    *travel = point ? vmul(r, inv) : vxyz(pos);
    return vmul(vxyz(power), point ? inv * inv : 1.0f);
}

// World-space density gradient at continuous index p (central differences, one voxel).
INLINE vec3 density_gradient(__global const Volume *v, __global const float *rho, vec3 p) {
    Grid d = grid_of(v);
    float gx = sample_grid(rho, v3(p.x + 0.5f, p.y, p.z), d) - sample_grid(rho, v3(p.x - 0.5f, p.y, p.z), d);
    float gy = sample_grid(rho, v3(p.x, p.y + 0.5f, p.z), d) - sample_grid(rho, v3(p.x, p.y - 0.5f, p.z), d);
    float gz = sample_grid(rho, v3(p.x, p.y, p.z + 0.5f), d) - sample_grid(rho, v3(p.x, p.y, p.z - 0.5f), d);
    // d rho / d world = (d index / d world)^T d rho / d index
    __global const float *m = v->w2i;
    return v3(m[0] * gx + m[4] * gy + m[8] * gz, m[1] * gx + m[5] * gy + m[9] * gz,
              m[2] * gx + m[6] * gy + m[10] * gz);
}

// Weight of the paper's surface terms (eq. 4-6) for normals from the density gradient:
// Kd max(n . L, 0) + Ks max(r . V, 0)^Shi, with n pointing toward lower density.
INLINE float surface_terms(__global const Volume *v, vec3 grad, vec3 travel, vec3 to_eye) {
    float gl = vlen(grad);
    if (!(gl > 1e-20f)) return 0.0f;
    vec3 n = vmul(grad, -1.0f / gl);
    float ndl = -vdot(n, travel);
    vec3 r = vmad(travel, n, -2.0f * vdot(travel, n));   // mirror of the incoming light
    float rv = fmax(vdot(r, to_eye), 0.0f);
    return v->Kd * fmax(ndl, 0.0f) + (ndl > 0.0f ? v->Ks * pow(rv, v->Shi) : 0.0f);
}

INLINE int has_surface_terms(__global const Volume *v) {
    return v->Kd > 0.0f || v->Ks > 0.0f;
}

// Radiance source per world unit scattered toward the eye from one light, for extinction
// ext (= sigma_t * density) at world point x, transmittance T from the light, unit
// direction toward the eye `to_eye`, and the density gradient (used only with Kd, Ks).
INLINE vec3 shade_light(__global const Volume *v, float ext, vec3 x, vec3 to_eye,
                        float4 lpos, float4 lpow, float T, vec3 grad) {
    vec3 travel;
    vec3 E = light_at(lpos, lpow, x, &travel);
    float w = phase_eval(v, vdot(travel, to_eye));
    if (has_surface_terms(v)) w += surface_terms(v, grad, travel, to_eye);
    float k = ext * T * w;
    return v3(k * v->albedo[0] * E.x, k * v->albedo[1] * E.y, k * v->albedo[2] * E.z);
}

// Emission plus unshadowed ambient scattering, per world unit.
INLINE vec3 shade_base(__global const Volume *v, float rho, float4 ambient) {
    float s = v->sigma_t * rho;
    return v3(rho * v->emission[0] + s * v->albedo[0] * ambient.x,
              rho * v->emission[1] + s * v->albedo[1] * ambient.y,
              rho * v->emission[2] + s * v->albedo[2] * ambient.z);
}
