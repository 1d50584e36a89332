#pragma once
// Shading of one sample by one light: the same function serves the light sweep (zbuffer)
// and the shadow-ray reference (raytrace), so the two differ only in how T is found.
#include "common.h"
#include "phase.h"

// Light record: pos.w = 0: directional, pos.xyz = direction of travel (unit);
// pos.w = 1: point light at pos.xyz. power.xyz = irradiance (directional) or intensity.
// Returns the direction light travels at x and the irradiance there (unshadowed).
inline float3 light_at(float4 pos, float4 power, float3 x, float3 *travel) {
    if (pos.w == 0.0f) { *travel = pos.xyz; return power.xyz; }
    float3 r = x - pos.xyz;
    float d2 = fmax(dot(r, r), 1e-12f);
    *travel = r * rsqrt(d2);
    return power.xyz / d2;
}

// World-space density gradient at continuous index p (central differences, one voxel).
inline float3 density_gradient(__global const Volume *v, __global const float *rho, float3 p) {
    float3 g = (float3)(
        sample_grid(rho, p + (float3)(0.5f, 0, 0), v->dims) - sample_grid(rho, p - (float3)(0.5f, 0, 0), v->dims),
        sample_grid(rho, p + (float3)(0, 0.5f, 0), v->dims) - sample_grid(rho, p - (float3)(0, 0.5f, 0), v->dims),
        sample_grid(rho, p + (float3)(0, 0, 0.5f), v->dims) - sample_grid(rho, p - (float3)(0, 0, 0.5f), v->dims));
    // d rho / d world = (d index / d world)^T d rho / d index
    return (float3)(v->w2i[0].x * g.x + v->w2i[1].x * g.y + v->w2i[2].x * g.z,
                    v->w2i[0].y * g.x + v->w2i[1].y * g.y + v->w2i[2].y * g.z,
                    v->w2i[0].z * g.x + v->w2i[1].z * g.y + v->w2i[2].z * g.z);
}

// Radiance source per world unit scattered toward the eye from one light, for extinction
// ext (= sigma_t * density) at world point x, transmittance T from the light, unit
// direction toward the eye `to_eye`, and (if Kd or Ks) the density gradient `grad`.
inline float3 shade_light(__global const Volume *v, float ext, float3 x, float3 to_eye,
                          float4 lpos, float4 lpow, float T, float3 grad) {
    float3 travel;
    float3 E = light_at(lpos, lpow, x, &travel);
    float w = phase_eval(v, dot(travel, to_eye));
    float Kd = v->emission.w, Ks = v->surf.x;
    if (Kd > 0.0f || Ks > 0.0f) {
        float gl = length(grad);
        if (gl > 1e-20f) {
            float3 n = -grad / gl;                       // outward: toward lower density
            float ndl = dot(n, -travel);
            float3 r = travel - 2.0f * dot(travel, n) * n;  // mirror of the incoming light
            float rv = fmax(dot(r, to_eye), 0.0f);
            w += Kd * fmax(ndl, 0.0f) + (ndl > 0.0f ? Ks * pow(rv, v->surf.y) : 0.0f);
        }
    }
    return ext * v->albedo.xyz * E * (T * w);
}

// Emission plus unshadowed ambient scattering, per world unit.
inline float3 shade_base(__global const Volume *v, float rho, float3 ambient) {
    return rho * (v->emission.xyz + v->albedo.w * v->albedo.xyz * ambient);
}
