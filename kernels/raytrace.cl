// The brute-force reference the paper compared against: at every sample along the eye
// ray, march a shadow ray to each light through every volume. Same shading (shade.h) and
// the same eye-ray quadrature as composite.cl; only the transmittance toward the light is
// found by ray marching instead of the light sweep.
#include "march.h"
#include "shade.h"

// Transmittance from world point x toward the light: midpoint rule with steps of
// shadow_step times each volume's voxel size, over each box the shadow ray crosses.
INLINE float shadow_ray(__global const Volume *vols, int nvol, __global const float *rho,
                        vec3 x, float4 lpos, float shadow_step) {
    vec3 d;
    float tmax;
    if (lpos.w == 0.0f) { d = vmul(vxyz(lpos), -1.0f); tmax = INFINITY; }
    else { vec3 r = vsub(vxyz(lpos), x); tmax = vlen(r); d = vmul(r, 1.0f / tmax); }
    float tau = 0.0f;
    for (int i = 0; i < nvol; ++i) {
        __global const Volume *v = vols + i;
        if (v->blend != 0.0f || v->sigma_t == 0.0f) continue;
        vec3 o = affine(v->w2i, x), di = lin3(v->w2i, d);
        float2 t = box_hit(o, di, grid_of(v));
        t.x = fmax(t.x, 0.0f);
        t.y = fmin(t.y, tmax);
        if (!(t.x < t.y)) continue;
        int n = (int)ceil((t.y - t.x) / (shadow_step * v->voxel));
        float dt = (t.y - t.x) / n;
        float sum = 0.0f;
        for (int s = 0; s < n; ++s)
            sum += shadow_extinction(v, sample_grid(rho, vmad(o, di, t.x + (s + 0.5f) * dt), grid_of(v)));
        tau += sum * dt;
    }
    return exp_neg(tau);
}

// Rays through the listed continuous pixel coordinates (npix of them); out: radiance and
// alpha per ray.
__kernel void raytrace(__global const Volume *vols, int nvol, __global const uchar *occ,
                       __global const float *rho,
                       __global const float4 *lights, int nlights, float4 ambient,
                       float4 cam0, float4 cam1, float4 cam2, float4 cam3,
                       __global const float2 *pixels, int npix,
                       float step, float shadow_step, float min_t, float4 background,
                       __global float4 *out) {
    int gid = get_global_id(0);
    if (gid >= npix) return;
    vec3 o = vxyz(cam0), d = camera_dir(cam1, cam2, cam3, pixels[gid].x, pixels[gid].y);

    float4 span = ray_span(vols, nvol, occ, o, d, step);
    vec3 L = v3(0.0f, 0.0f, 0.0f);
    float T = 1.0f;
    float t0 = span.x, dt = span.y;
    for (int s = (int)span.z; s < (int)span.w && T > min_t; ++s) {
        vec3 x = vmad(o, d, t0 + (s + 0.5f) * dt);
        vec3 src = v3(0.0f, 0.0f, 0.0f);
        float ext = 0.0f;
        int lit = 0;  // some volume here scatters: trace the shadow rays
        for (int i = 0; i < nvol; ++i) {
            __global const Volume *v = vols + i;
            vec3 p = affine(v->w2i, x);
            if (!inside_box(p, grid_of(v))) continue;
            float r = sample_grid(rho, p, grid_of(v));
            ext += eye_extinction(v, r);
            src = vadd(src, shade_base(v, r, ambient));
            lit |= r > 0.0f && v->sigma_t > 0.0f;
        }
        // one shadow ray per light per sample, shared by the volumes that overlap here
        for (int l = 0; l < nlights && lit; ++l) {
            float Tl = shadow_ray(vols, nvol, rho, x, lights[2 * l], shadow_step);
            for (int i = 0; i < nvol; ++i) {
                __global const Volume *v = vols + i;
                vec3 p = affine(v->w2i, x);
                if (!inside_box(p, grid_of(v))) continue;
                float r = sample_grid(rho, p, grid_of(v));
                vec3 grad = v3(0.0f, 0.0f, 0.0f);
                if (has_surface_terms(v)) grad = density_gradient(v, rho, p);
                src = vadd(src, shade_light(v, v->sigma_t * r, x, vmul(d, -1.0f), lights[2 * l],
                                            lights[2 * l + 1], Tl, grad));
            }
        }
        float tau = ext * dt;
        float tr = exp_neg(tau);
        L = vmad(L, src, T * dt * segment_weight(tau, tr));
        T *= tr;
    }
    out[gid] = (float4)(L.x + T * background.x, L.y + T * background.y, L.z + T * background.z, 1.0f - T);
}
