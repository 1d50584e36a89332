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
    float n = step_count((t1 - t0) / (step * h));
    float dt = (t1 - t0) / n;
    return (float4)(t0, dt, fmax(floor((c0 - t0) / dt - 0.5f), 0.0f), fmin(ceil((c1 - t0) / dt + 0.5f), n));
}

// 8 eye rays from o marched in step (the ray compositor and the raytrace reference): per
// lane its ray_span (t0, dt, s0, s1) and direction; lanes past `lanes` have no samples.
// Samples first <= s < last cover every lane's.
typedef struct { float8 t0, dt, s0, s1, dx, dy, dz; int first, last; } Packet;

INLINE Packet packet(__global const Volume *vols, int nvol, __global const uchar *occ, vec3 o, float4 cam1,
                     float4 cam2, float4 cam3, const float *px, const float *py, int lanes, float step) {
    float t0[8], dt[8], s0[8], s1[8], dx[8], dy[8], dz[8];
    Packet k;
    k.first = INT_MAX;
    k.last = 0;
    for (int l = 0; l < 8; ++l) {
        vec3 d = camera_dir(cam1, cam2, cam3, px[l], py[l]);
        float4 span = ray_span(vols, nvol, occ, o, d, step);
        t0[l] = span.x; dt[l] = span.y; s0[l] = span.z; s1[l] = l < lanes ? span.w : 0.0f;
        dx[l] = d.x; dy[l] = d.y; dz[l] = d.z;
        if (s1[l] > s0[l]) {
            k.first = min(k.first, (int)span.z);
            k.last = max(k.last, (int)s1[l]);
        }
    }
    k.t0 = vload8(0, t0); k.dt = vload8(0, dt); k.s0 = vload8(0, s0); k.s1 = vload8(0, s1);
    k.dx = vload8(0, dx); k.dy = vload8(0, dy); k.dz = vload8(0, dz);
    return k;
}

// Sample s of the packet: `live` = the lanes that take it (inside their span, transmittance
// T still above min_t) and their world points (x, y, z); go = 0 when none does, -1 when no
// lane has samples left (the march is over).
typedef struct { int8 live; float8 x, y, z; int go; } PacketSample;

INLINE PacketSample packet_sample(const Packet *k, vec3 o, int s, float8 T, float min_t) {
    PacketSample p;
    float fs = (float)s;
    p.live = fs >= k->s0 && fs < k->s1 && T > min_t;
    p.go = any(p.live) ? 1 : (all(fs >= k->s1 || T <= min_t) ? -1 : 0);
    float8 t = k->t0 + (fs + 0.5f) * k->dt;
    p.x = o.x + k->dx * t;
    p.y = o.y + k->dy * t;
    p.z = o.z + k->dz * t;
    return p;
}

// What a packet's rays gather front to back: the light scattered (L) and emitted (E)
// toward the eye, their transmittance T, and (with AOVS) the distance along each ray
// where its opacity first passes 0.5, INFINITY where it never does.
typedef struct { float8 Lr, Lg, Lb, Er, Eg, Eb, T, depth; } Gathered;

INLINE Gathered nothing_gathered(void) {
    Gathered g = {0.0f, 0.0f, 0.0f, 0.0f, 0.0f, 0.0f, 1.0f, INFINITY};
    return g;
}

// AOVS (-D, render/composite.py, render/raytrace.py): whether the kernel keeps emission,
// scattering and depth apart for the frame's AOV layers
#ifndef AOVS
#error "AOVS: -D from the kernel's owner"
#endif

// Sample s of the packet's rays composited under what they gathered: extinction ext,
// scattered (sr, sg, sb) and emitted (er, eg, eb) radiance per world unit over a segment
// of k->dt, with the exact weight of a homogeneous segment; only `live` lanes change.
INLINE void packet_composite(const Packet *k, int8 live, int s, float8 ext, float8 sr, float8 sg, float8 sb,
                             float8 er, float8 eg, float8 eb, Gathered *g) {
    float8 tau = ext * k->dt, tr = exp_neg8(tau);
    float8 tw = select((float8)0.0f, g->T * k->dt * segment_weight8(tau, tr), live);
    g->Lr += tw * sr;
    g->Lg += tw * sg;
    g->Lb += tw * sb;
    g->Er += tw * er;
    g->Eg += tw * eg;
    g->Eb += tw * eb;
    float8 T = select(g->T, g->T * tr, live);
    if (AOVS) {
        // T falls as exp(-ext t) across the segment: it passes 0.5 ln(2 T) / ext into it
        int8 passes = g->T > 0.5f && T <= 0.5f;
        if (any(passes))
            g->depth = select(g->depth, k->t0 + (float)s * k->dt + log2_pos8(2.0f * g->T) / (LOG2E * ext), passes);
    }
    g->T = T;
}

// The packet's results for its first `lanes` rays, into out[at + l] (premultiplied RGBA
// over the background: L + E + T background, 1 - T) and with AOVS into aov[2 (at + l)
// ..] (L, T and E, depth: render/composite.py, aov_layers).
INLINE void store_gathered(__global float4 *out, __global float4 *aov, int at, int lanes, const Gathered *g,
                           float4 background) {
    for (int l = 0; l < lanes; ++l) {
        float T = g->T[l];
        out[at + l] = (float4)(g->Lr[l] + g->Er[l] + T * background.x, g->Lg[l] + g->Eg[l] + T * background.y,
                               g->Lb[l] + g->Eb[l] + T * background.z, 1.0f - T);
        if (AOVS) {
            aov[2 * (at + l)] = (float4)(g->Lr[l], g->Lg[l], g->Lb[l], T);
            aov[2 * (at + l) + 1] = (float4)(g->Er[l], g->Eg[l], g->Eb[l], g->depth[l]);
        }
    }
}
