// The brute-force reference the paper compared against: at every sample along the eye
// ray, march a shadow ray to each light through every volume. Same shading (shade.h) and
// the same eye-ray quadrature as composite.cl; only the transmittance toward the light is
// found by ray marching instead of the light sweep.
#include "march.h"
#include "shade.h"

// Transmittance from the world points (x, y, z) of 8 lanes toward the light: midpoint rule
// with steps of shadow_step times each volume's voxel size, over each box the shadow ray
// crosses; the lanes' shadow rays are marched in step (explicit float8), a lane outside
// its own steps masked. Lanes not `live` get 1.
INLINE float8 shadow_rays(__global const Volume *vols, int nvol, __global const float *rho, float8 x,
                          float8 y, float8 z, int8 live, float4 lpos, float shadow_step) {
    float8 dx = -lpos.x, dy = -lpos.y, dz = -lpos.z, tmax = INFINITY;
    if (lpos.w != 0.0f) {
        float8 rx = lpos.x - x, ry = lpos.y - y, rz = lpos.z - z;
        tmax = sqrt(rx * rx + ry * ry + rz * rz);
        dx = rx / tmax;
        dy = ry / tmax;
        dz = rz / tmax;
    }
    float8 tau = 0.0f;
    for (int i = 0; i < nvol; ++i) {
        __global const Volume *v = vols + i;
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
            float8 r = sample_grid8(rho, ox + ex * t, oy + ey * t, oz + ez * t, g);
            sum += select((float8)0.0f, shadow_extinction8(v, r, v->atten_exponent != 1.0f), (float8)s < vn);
        }
        tau += sum * vdt;
    }
    return exp_neg8(tau);
}

// Rays through the listed continuous pixel coordinates (npix of them), 8 consecutive ones
// per work-item marched in step (as composite.cl's ray compositor); out: radiance and alpha
// per ray. The shading of a sample (shade.h) is scalar per lane: the shadow rays, one per
// light per sample shared by the volumes that overlap there, are the cost.
__kernel void raytrace(__global const Volume *vols, int nvol, __global const uchar *occ,
                       __global const float *rho,
                       __global const float4 *lights, int nlights, float4 ambient,
                       float4 cam0, float4 cam1, float4 cam2, float4 cam3,
                       __global const float2 *pixels, int npix,
                       float step, float shadow_step, float min_t, float4 background,
                       __global float4 *out) {
    int g0 = 8 * get_global_id(0);
    vec3 o = vxyz(cam0);
    float px[8], py[8];
    for (int l = 0; l < 8; ++l) {
        float2 p = pixels[min(g0 + l, npix - 1)];
        px[l] = p.x;
        py[l] = p.y;
    }
    Packet k = packet(vols, nvol, occ, o, cam1, cam2, cam3, px, py, min(npix - g0, 8), step);
    float8 T = 1.0f, Lr = 0.0f, Lg = 0.0f, Lb = 0.0f;
    for (int s = k.first; s < k.last; ++s) {
        PacketSample q = packet_sample(&k, o, s, T, min_t);
        if (q.go < 0) break;
        if (q.go == 0) continue;
        float8 ext = 0.0f, sr = 0.0f, sg = 0.0f, sb = 0.0f;
        int8 lit = 0;  // some volume here scatters: trace the shadow rays
        for (int i = 0; i < nvol; ++i) {
            __global const Volume *v = vols + i;
            Grid g = grid_of(v);
            float8 qx, qy, qz;
            affine8(v->w2i, q.x, q.y, q.z, &qx, &qy, &qz);
            int8 in = q.live && inside_box8(qx, qy, qz, g);
            if (!any(in)) continue;
            float8 r = select((float8)0.0f, sample_grid8(rho, qx, qy, qz, g), in);
            ext += eye_extinction(v, 1.0f) * r;  // linear in density
            vec3 a = ambient_scatter(v, ambient);
            sr += r * (v->emission[0] + v->sigma_t * a.x);
            sg += r * (v->emission[1] + v->sigma_t * a.y);
            sb += r * (v->emission[2] + v->sigma_t * a.z);
            lit |= in && r > 0.0f && (v->sigma_t > 0.0f);
        }
        for (int li = 0; li < nlights && any(lit); ++li) {
            float8 Tl = shadow_rays(vols, nvol, rho, q.x, q.y, q.z, lit, lights[2 * li], shadow_step);
            for (int l = 0; l < 8; ++l) {
                if (!lit[l]) continue;
                vec3 x = v3(q.x[l], q.y[l], q.z[l]), to_eye = v3(-k.dx[l], -k.dy[l], -k.dz[l]);
                vec3 src = v3(0.0f, 0.0f, 0.0f);
                for (int i = 0; i < nvol; ++i) {
                    __global const Volume *v = vols + i;
                    vec3 p = affine(v->w2i, x);
                    if (!inside_box(p, grid_of(v))) continue;
                    float r = sample_grid(rho, p, grid_of(v));
                    vec3 grad = v3(0.0f, 0.0f, 0.0f);
                    if (has_surface_terms(v)) grad = density_gradient(v, rho, p);
                    src = vadd(src, shade_light(v, v->sigma_t * r, x, to_eye, lights[2 * li], lights[2 * li + 1],
                                                Tl[l], grad));
                }
                sr[l] += src.x;
                sg[l] += src.y;
                sb[l] += src.z;
            }
        }
        packet_composite(&k, q.live, ext, sr, sg, sb, &T, &Lr, &Lg, &Lb);
    }
    for (int l = 0; l < 8 && g0 + l < npix; ++l)
        out[g0 + l] = (float4)(Lr[l] + T[l] * background.x, Lg[l] + T[l] * background.y,
                               Lb[l] + T[l] * background.z, 1.0f - T[l]);
}
