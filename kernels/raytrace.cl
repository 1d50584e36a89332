// The brute-force reference the paper compared against: at every sample along the eye
// ray, march a shadow ray to each light through every volume. Same shading (shade.h) and
// the same eye-ray quadrature as composite.cl; only the transmittance toward the light is
// found by ray marching instead of the light sweep.
#include "field_bins.h"
#include "march.h"
#include "noise.h"
#include "segments.h"
#include "shade.h"

// How a volume's density is sampled; layout matches render/raytrace.py (FIELD_DTYPE).
typedef struct {
    float noise[12];     // continuous voxel index -> noise tile cells, 3x4 row-major
    float voxel[3];      // world size of a voxel along x, y, z
    float amplitude;     // noise amplitude a
    int bins[3];         // particle bins along x, y, z
    int particles;       // 0: the grid, trilinear; FIELD_PARTICLES, FIELD_SEGMENTS: binned primitives
    int records, start, items, tile;  // offsets into the concatenated particle arrays
    int tile_shift, bin, pad[2];      // bin: voxels a side of a bin
} Field;

// Field.particles (render/particle_field.py ParticleField.kind, render/segments.py SegmentField.kind)
#define FIELD_PARTICLES 1  // metaball particles (render/metaballs.py)
#define FIELD_SEGMENTS 2   // line segments (render/segments.py): records of two float8 each

// What the shadow rays and eye samples read: the volumes, their grids, and for particle
// volumes the binned particles (render/splat.py, ParticleField): records (float8 each),
// bins (start, items) and noise tiles, concatenated over the volumes.
typedef struct {
    __global const Volume *vols;
    int nvol;
    __global const float *rho;
    __global const Field *fields;
    __global const float8 *records;
    __global const int *start, *items;
    __global const float *tiles;
    __global const float4 *tables;
} Media;

// Sums over the metaballs (render/metaballs.py) at 8 lanes' continuous voxel indices (qx,
// qy, qz) of a particle volume, lanes not `in` 0: of weight * F, the density, or with
// `temperature` of kelvin * F, and *cover the sum of F (the temperature is their ratio).
INLINE float8 particle_sum8(const Media *m, __global const Field *f, float8 qx, float8 qy, float8 qz, int8 in,
                            int temperature, float8 *cover) {
    float vx = f->voxel[0], vy = f->voxel[1], vz = f->voxel[2], a = f->amplitude;
    __global const float *u = f->noise;
    float8 g = a == 0.0f ? (float8)1.0f
                         : noise_factor8(m->tiles + f->tile, f->tile_shift, u[0] * qx + u[1] * qy + u[2] * qz + u[3],
                                         u[4] * qx + u[5] * qy + u[6] * qz + u[7],
                                         u[8] * qx + u[9] * qy + u[10] * qz + u[11], a);
    __global const float8 *rec = m->records + f->records;
    __global const int *start = m->start + f->start, *items = m->items + f->items;
    float8 sum = 0.0f, cov = 0.0f;
    FOR_BIN_ITEMS(qx, qy, qz, in, f->bin, f->bins[0], f->bins[1], f->bins[2], start, mine, k, {
        float8 p = rec[items[k]];
        float8 dx = (qx - p.s0) * vx, dy = (qy - p.s1) * vy, dz = (qz - p.s2) * vz;
        float8 t = fmax(1.0f - (dx * dx + dy * dy + dz * dz) * p.s4 * g, 0.0f), f3 = t * t * t;
        sum += select((float8)0.0f, (temperature ? p.s3 : p.s5) * f3, mine);
        if (temperature) cov += select((float8)0.0f, f3, mine);
    })
    if (temperature) *cover = cov;
    return sum;
}

// The emission (r, g, b) of a segment volume (render/segments.py) at 8 lanes' continuous
// voxel indices, lanes not `in` 0: its records (segments.h) summed over the lanes' bins.
INLINE void segment_sum8(const Media *m, __global const Field *f, float8 qx, float8 qy, float8 qz, int8 in,
                         float8 *r, float8 *g, float8 *b) {
    float vx = f->voxel[0], vy = f->voxel[1], vz = f->voxel[2];
    __global const float *rec = (__global const float *)(m->records + f->records);  // vload16: float-aligned
    __global const int *start = m->start + f->start, *items = m->items + f->items;
    float8 sr = 0.0f, sg = 0.0f, sb = 0.0f;
    FOR_BIN_ITEMS(qx, qy, qz, in, f->bin, f->bins[0], f->bins[1], f->bins[2], start, mine, k, {
        float16 p = vload16(items[k], rec);
        float8 w = select((float8)0.0f, segment_profile8(p, qx * vx - p.s0, qy * vy - p.s1, qz * vz - p.s2), mine);
        sr += p.sd * w;
        sg += p.se * w;
        sb += p.sf * w;
    })
    *r = sr;
    *g = sg;
    *b = sb;
}

// Volume i's density at 8 lanes' continuous voxel indices; lanes not `in` are
// undefined (particles: 0, grids: clamped to the grid). PARTICLES (-D, render/raytrace.py):
// whether any volume has particles; without, the particle code is left out: a branch the
// grids never take still slowed them (docs/pocl-notes.md, section 3).
INLINE float8 density8(const Media *m, int i, float8 qx, float8 qy, float8 qz, int8 in) {
    if (PARTICLES && m->fields[i].particles == FIELD_PARTICLES)
        return particle_sum8(m, m->fields + i, qx, qy, qz, in, 0, 0);
    return grid_density8(m->vols + i, m->rho, qx, qy, qz);
}

// Emitted radiance per world unit (r, g, b) of volume i at 8 lanes, rho its density there:
// from the segments' emission, the particles' temperature (their falloff-weighted mean,
// fading where they cover less than once: render/metaballs.py), or the grids as the
// compositors take them (medium.h, volume_emission8: a colour table at the voxels, then
// reconstructed by the volume's filter).
INLINE void emission8(const Media *m, int i, float8 qx, float8 qy, float8 qz, int8 in, float8 rho, float8 *jr,
                      float8 *jg, float8 *jb) {
    __global const Volume *v = m->vols + i;
    Channels8 ch = {rho, 0.0f, 0.0f, 0.0f, 0.0f};
    if (PARTICLES && m->fields[i].particles == FIELD_SEGMENTS) {
        segment_sum8(m, m->fields + i, qx, qy, qz, in, &ch.r, &ch.g, &ch.b);
    } else if (PARTICLES && m->fields[i].particles == FIELD_PARTICLES) {
        if (v->emit_source == EMIT_TABLE) {
            float8 cover;
            float8 heat = particle_sum8(m, m->fields + i, qx, qy, qz, in, 1, &cover);
            ch.temperature = heat / fmax(cover, 1.0f);
        }
    } else {
        volume_emission8(v, m->tables, m->rho, qx, qy, qz, rho, jr, jg, jb);
        return;
    }
    medium_emission8(v, m->tables, ch, jr, jg, jb);
}

// The world-space density gradient of volume i at continuous voxel index p by central
// differences half a voxel apart (render/reference.py, density_gradient): its six lookups
// as lanes of one density8
INLINE vec3 gradient_at(const Media *m, int i, vec3 p) {
    const float8 h = (float8)(0.5f, -0.5f, 0.0f, 0.0f, 0.0f, 0.0f, 0.0f, 0.0f);
    float8 r = density8(m, i, p.x + h, p.y + h.s23014567, p.z + h.s45670123, (int8)(-1, -1, -1, -1, -1, -1, 0, 0));
    return world_gradient(m->vols + i, r.s0 - r.s1, r.s2 - r.s3, r.s4 - r.s5);
}

// Transmittance from the world points (x, y, z) of 8 lanes toward the light: midpoint rule
// with steps of shadow_step times each volume's voxel size, over each box the shadow ray
// crosses; the lanes' shadow rays are marched in step (explicit float8), a lane outside
// its own steps masked. Lanes not `live` get 1.
INLINE float8 shadow_rays(const Media *m, float8 x, float8 y, float8 z, int8 live, float4 lpos, float shadow_step) {
    float8 dx = -lpos.x, dy = -lpos.y, dz = -lpos.z, tmax = INFINITY;
    if (lpos.w != 0.0f) {
        float8 rx = lpos.x - x, ry = lpos.y - y, rz = lpos.z - z;
        tmax = sqrt(rx * rx + ry * ry + rz * rz);
        dx = rx / tmax;
        dy = ry / tmax;
        dz = rz / tmax;
    }
    float8 tau = 0.0f;
    for (int i = 0; i < m->nvol; ++i) {
        __global const Volume *v = m->vols + i;
        if (v->blend != 0.0f || v->sigma_t == 0.0f) continue;
        Grid g = grid_of(v);
        float8 ox, oy, oz, ex, ey, ez;
        affine8(v->w2i, x, y, z, &ox, &oy, &oz);
        lin8(v->w2i, dx, dy, dz, &ex, &ey, &ez);
        float t0[8], dt[8], count[8];
        int steps = 0;
        for (int l = 0; l < 8; ++l) {
            float2 t = box_hit(v3(ox[l], oy[l], oz[l]), v3(ex[l], ey[l], ez[l]), g);
            t.x = fmax(t.x, 0.0f);
            t.y = fmin(t.y, tmax[l]);
            int n = live[l] && t.x < t.y ? (int)step_count((t.y - t.x) / (shadow_step * v->voxel)) : 0;
            t0[l] = t.x;
            dt[l] = n ? (t.y - t.x) / n : 0.0f;
            count[l] = n;
            steps = max(steps, n);
        }
        float8 vt0 = vload8(0, t0), vdt = vload8(0, dt), vn = vload8(0, count), sum = 0.0f;
        for (int s = 0; s < steps; ++s) {
            float8 t = vt0 + (s + 0.5f) * vdt;
            int8 on = (float8)s < vn;
            float8 r = density8(m, i, ox + ex * t, oy + ey * t, oz + ez * t, on);
            sum += select((float8)0.0f, shadow_extinction8(v, r, v->atten_exponent != 1.0f), on);
        }
        tau += sum * vdt;
    }
    return exp_neg8(tau);
}

// Rays through the listed continuous pixel coordinates (npix of them), 8 consecutive ones
// per work-item marched in step (as composite.cl's ray compositor); out: radiance and alpha
// per ray. The shading of a sample (shade.h) is scalar per lane: the shadow rays, one per
// light per sample shared by the volumes that overlap there, are the cost. ms: multiple
// scattering's octaves on the shadow rays' transmittance (shade.h, as the light sweep's),
// with every volume's table of the octaves' sum (shade.h, SUM_TABLE floats each).
__kernel void raytrace(__global const Volume *vols, int nvol, __global const uchar *occ,
                       __global const float *rho, __global const Field *fields,
                       __global const float8 *records, __global const int *start,
                       __global const int *items, __global const float *tiles,
                       __global const float4 *tables, __global const float4 *lights, int nlights, float4 ambient,
                       float4 cam0, float4 cam1, float4 cam2, float4 cam3,
                       __global const float2 *pixels, int npix,
                       float step, float shadow_step, float min_t, float4 background, float8 ms,
                       __global const float *sums, __global float4 *out, __global float4 *aov) {
    Media m = {vols, nvol, rho, fields, records, start, items, tiles, tables};
    int g0 = 8 * get_global_id(0);
    vec3 o = vxyz(cam0);
    float px[8], py[8];
    for (int l = 0; l < 8; ++l) {
        float2 p = pixels[min(g0 + l, npix - 1)];
        px[l] = p.x;
        py[l] = p.y;
    }
    Packet k = packet(vols, nvol, occ, o, cam1, cam2, cam3, px, py, min(npix - g0, 8), step);
    Gathered got = nothing_gathered();
    for (int s = k.first; s < k.last; ++s) {
        PacketSample q = packet_sample(&k, o, s, got.T, min_t);
        if (q.go < 0) break;
        if (q.go == 0) continue;
        float8 ext = 0.0f, sr = 0.0f, sg = 0.0f, sb = 0.0f, er = 0.0f, eg = 0.0f, eb = 0.0f;
        int8 lit = 0;  // some volume here scatters: trace the shadow rays
        for (int i = 0; i < nvol; ++i) {
            __global const Volume *v = vols + i;
            float8 qx, qy, qz;
            affine8(v->w2i, q.x, q.y, q.z, &qx, &qy, &qz);
            int8 in = q.live && inside_box8(qx, qy, qz, grid_of(v));
            if (!any(in)) continue;
            float8 r = select((float8)0.0f, density8(&m, i, qx, qy, qz, in), in);
            ext += eye_extinction(v, 1.0f) * r;  // linear in density
            vec3 a = ambient_scatter(v, ambient);
            sr += r * (v->sigma_t * a.x);
            sg += r * (v->sigma_t * a.y);
            sb += r * (v->sigma_t * a.z);
            if (emits(v)) {
                float8 jr, jg, jb;
                emission8(&m, i, qx, qy, qz, in, r, &jr, &jg, &jb);
                er += select((float8)0.0f, jr, in);
                eg += select((float8)0.0f, jg, in);
                eb += select((float8)0.0f, jb, in);
            }
            lit |= in && r > 0.0f && (v->sigma_t > 0.0f);
        }
        for (int li = 0; li < nlights && any(lit); ++li) {
            float8 Tl = shadow_rays(&m, q.x, q.y, q.z, lit, lights[2 * li], shadow_step);
            for (int i = 0; i < nvol; ++i) {
                __global const Volume *v = vols + i;
                float8 qx, qy, qz;
                affine8(v->w2i, q.x, q.y, q.z, &qx, &qy, &qz);
                int8 in = lit && inside_box8(qx, qy, qz, grid_of(v));
                if (!any(in)) continue;
                float r[8];
                vstore8(density8(&m, i, qx, qy, qz, in), 0, r);
                for (int l = 0; l < 8; ++l) {
                    if (!in[l]) continue;
                    vec3 x = v3(q.x[l], q.y[l], q.z[l]), to_eye = v3(-k.dx[l], -k.dy[l], -k.dz[l]);
                    vec3 grad = v3(0.0f, 0.0f, 0.0f);
                    if (has_surface_terms(v)) grad = gradient_at(&m, i, v3(qx[l], qy[l], qz[l]));
                    vec3 src = shade_light(v, v->sigma_t * r[l], x, to_eye, lights[2 * li], lights[2 * li + 1], Tl[l],
                                           grad, ms, sums + i * SUM_TABLE);
                    sr[l] += src.x;
                    sg[l] += src.y;
                    sb[l] += src.z;
                }
            }
        }
        packet_composite(&k, q.live, s, ext, sr, sg, sb, er, eg, eb, &got);
    }
    store_gathered(out, aov, g0, min(npix - g0, 8), &got, background);
}
