#pragma once
// Eye rays: shared by compositing (composite.cl) and the reference (raytrace.cl).
#include "common.h"

// Ray through continuous output pixel (px, py): cam[0] origin, dir = cam[1] + px cam[2] + py cam[3].
inline float3 camera_dir(const float4 *cam, float px, float py) {
    return normalize(cam[1].xyz + px * cam[2].xyz + py * cam[3].xyz);
}

// Union of the ray's box intervals and the step: `step` times the smallest voxel size of
// the boxes it crosses. Returns (t_enter, t_exit, dt, n) with n = 0 if it meets nothing.
inline float4 ray_span(__global const Volume *vols, int nvol, float3 o, float3 d, float step) {
    float t0 = INFINITY, t1 = 0.0f, h = INFINITY;
    for (int i = 0; i < nvol; ++i) {
        float2 t = box_hit(affine(vols[i].w2i, o), lin3(vols[i].w2i, d), vols[i].dims);
        t.x = fmax(t.x, 0.0f);
        if (t.x < t.y) {
            t0 = fmin(t0, t.x);
            t1 = fmax(t1, t.y);
            h = fmin(h, vols[i].wmin.w);
        }
    }
    if (!(t0 < t1)) return (float4)(0.0f);
    float n = ceil((t1 - t0) / (step * h));
    return (float4)(t0, t1, (t1 - t0) / n, n);
}
