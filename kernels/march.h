#pragma once
// Eye rays: shared by compositing (composite.cl) and the reference (raytrace.cl).
#include "common.h"

// Ray through continuous output pixel (px, py): origin cam0, dir = cam1 + px cam2 + py cam3.
INLINE vec3 camera_dir(float4 cam1, float4 cam2, float4 cam3, float px, float py) {
    return vnorm(v3(cam1.x + px * cam2.x + py * cam3.x, cam1.y + px * cam2.y + py * cam3.y,
                    cam1.z + px * cam2.z + py * cam3.z));
}

// First and last occupied brick along o + t d (index space) within [t0, t1]: a DDA over
// the volume's occupancy grid. Returns (t_first, t_last), empty (x > y) if none.
INLINE float2 occupied_span(__global const Volume *v, __global const uchar *occ, vec3 o,
                            vec3 d, float t0, float t1) {
    int nbx = v->occ[0], nby = v->occ[1], nbz = v->occ[2];
    // brick coordinates at entry
    float gx = (o.x + d.x * t0 + 0.5f) / OCC_BRICK, gy = (o.y + d.y * t0 + 0.5f) / OCC_BRICK,
          gz = (o.z + d.z * t0 + 0.5f) / OCC_BRICK;
    int cx = clamp((int)floor(gx), 0, nbx - 1), cy = clamp((int)floor(gy), 0, nby - 1),
        cz = clamp((int)floor(gz), 0, nbz - 1);
    int sx = d.x > 0.0f ? 1 : -1, sy = d.y > 0.0f ? 1 : -1, sz = d.z > 0.0f ? 1 : -1;
    float ix = OCC_BRICK / d.x, iy = OCC_BRICK / d.y, iz = OCC_BRICK / d.z;
    float tx = d.x == 0.0f ? INFINITY : t0 + (cx + (d.x > 0.0f) - gx) * ix;
    float ty = d.y == 0.0f ? INFINITY : t0 + (cy + (d.y > 0.0f) - gy) * iy;
    float tz = d.z == 0.0f ? INFINITY : t0 + (cz + (d.z > 0.0f) - gz) * iz;
    float dx = fabs(ix), dy = fabs(iy), dz = fabs(iz);
    float first = INFINITY, last = -INFINITY, tc = t0;
    __global const uchar *o0 = occ + v->occ_offset;
    while (tc < t1 && cx >= 0 && cy >= 0 && cz >= 0 && cx < nbx && cy < nby && cz < nbz) {
        float texit = fmin(fmin(fmin(tx, ty), tz), t1);
        if (o0[(cz * nby + cy) * nbx + cx]) {
            first = fmin(first, tc);
            last = texit;
        }
        tc = texit;
        if (tx <= ty && tx <= tz) { cx += sx; tx += dx; }
        else if (ty <= tz) { cy += sy; ty += dy; }
        else { cz += sz; tz += dz; }
    }
    return (float2)(first, last);
}

// The ray's samples: the union of its box intervals split into steps of `step` times the
// smallest voxel size of the boxes it crosses, sample s at t0 + (s + 0.5) dt. Only samples
// s0 <= s < s1 can meet density (occupancy), so only those are taken: skipping changes no
// sample position, hence no result. Returns (t0, dt, s0, s1).
INLINE float4 ray_span(__global const Volume *vols, int nvol, __global const uchar *occ,
                       vec3 o, vec3 d, float step) {
    float t0 = INFINITY, t1 = 0.0f, h = INFINITY, c0 = INFINITY, c1 = -INFINITY;
    for (int i = 0; i < nvol; ++i) {
        __global const Volume *v = vols + i;
        vec3 oi = affine(v->w2i, o), di = lin3(v->w2i, d);
        float2 t = box_hit(oi, di, grid_of(v));
        t.x = fmax(t.x, 0.0f);
        if (t.x < t.y) {
            t0 = fmin(t0, t.x);
            t1 = fmax(t1, t.y);
            h = fmin(h, v->voxel);
            float2 c = occupied_span(v, occ, oi, di, t.x, t.y);
            c0 = fmin(c0, c.x);
            c1 = fmax(c1, c.y);
        }
    }
    if (!(t0 < t1) || !(c0 <= c1)) return (float4)(0.0f);
    float n = ceil((t1 - t0) / (step * h));
    float dt = (t1 - t0) / n;
    return (float4)(t0, dt, fmax(floor((c0 - t0) / dt - 0.5f), 0.0f), fmin(ceil((c1 - t0) / dt + 0.5f), n));
}
