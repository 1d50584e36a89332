// Front-to-back compositing of the shaded voxels toward the camera (the paper's Z-sorted
// blending, done as "under" with early termination), then the warp to the output image.
// Every volume a ray crosses is sampled at each step, so overlapping boxes sum their
// extinction and source exactly and the result does not depend on volume order.
#include "march.h"

// Integrate one eye ray through the shaded grids: L = sum T * source * w(segment), with
// the exact weight of a homogeneous segment, then the background behind.
INLINE float4 march_shaded(__global const Volume *vols, int nvol, __global const uchar *occ,
                           __global const float4 *shaded, vec3 o, vec3 d, float step,
                           float min_t, float4 background) {
    float4 span = ray_span(vols, nvol, occ, o, d, step);
    float4 L = (float4)(0.0f);
    float T = 1.0f;
    for (int s = (int)span.z; s < (int)span.w && T > min_t; ++s) {
        vec3 x = vmad(o, d, span.x + (s + 0.5f) * span.y);
        float4 acc = (float4)(0.0f);  // source rgb, extinction
        for (int i = 0; i < nvol; ++i) {
            __global const Volume *v = vols + i;
            vec3 p = affine(v->w2i, x);
            if (inside_box(p, grid_of(v))) {
                // scattered radiance per extinction and density, each interpolated: their
                // product stays right where a voxel is optically thick
                float4 g = sample_grid4(shaded, p, grid_of(v));
                float k = v->sigma_t * g.w;
                acc += (float4)(k * g.x + g.w * v->emission[0], k * g.y + g.w * v->emission[1],
                                k * g.z + g.w * v->emission[2], eye_extinction(v, g.w));
            }
        }
        float tau = acc.w * span.y;
        float tr = exp_neg(tau);
        L += T * acc * (span.y * segment_weight(tau, tr));
        T *= tr;
    }
    return (float4)(L.xyz + T * background.xyz, 1.0f - T);
}

// Composite at (w, h) samples spread over the output's (out_w, out_h) pixels.
__kernel void composite(__global const Volume *vols, int nvol, __global const uchar *occ,
                        __global const float4 *shaded,
                        float4 cam0, float4 cam1, float4 cam2, float4 cam3,
                        int w, int h, int out_w, int out_h, float step, float min_t,
                        float4 background, __global float4 *image) {
    int x = get_global_id(0), y = get_global_id(1);
    if (x >= w || y >= h) return;
    float px = (x + 0.5f) * ((float)out_w / w), py = (y + 0.5f) * ((float)out_h / h);
    image[y * w + x] = march_shaded(vols, nvol, occ, shaded, vxyz(cam0), camera_dir(cam1, cam2, cam3, px, py),
                                    step, min_t, background);
}

// One work-item per brick of volume vi: is there any density a sample in it can see?
__kernel void occupancy(__global const Volume *vols, int vi, __global const float *rho,
                        __global uchar *occ) {
    __global const Volume *v = vols + vi;
    int3 b = (int3)(get_global_id(0), get_global_id(1), get_global_id(2));
    int3 nd = (int3)(v->dims[0], v->dims[1], v->dims[2]);
    if (any(b >= (int3)(v->occ[0], v->occ[1], v->occ[2]))) return;
    int3 lo = max(b * OCC_BRICK - 1, (int3)(0));
    int3 hi = min(b * OCC_BRICK + OCC_BRICK, nd - 1);
    float m = 0.0f;
    for (int z = lo.z; z <= hi.z; ++z)
        for (int y = lo.y; y <= hi.y; ++y) {
            __global const float *row = rho + v->offset + (z * v->dims[1] + y) * v->dims[0];
            for (int x = lo.x; x <= hi.x; ++x) m = fmax(m, row[x]);
        }
    occ[v->occ_offset + (b.z * v->occ[1] + b.y) * v->occ[0] + b.x] = m > 0.0f;
}

// Warp the (w, h) composite to (out_w, out_h) pixels: both sample the same camera, so the
// map is a scale; bilinear between the composite's sample centres.
__kernel void warp(__global const float4 *src, int w, int h, __global float4 *dst, int out_w, int out_h) {
    int x = get_global_id(0), y = get_global_id(1);
    if (x >= out_w || y >= out_h) return;
    float2 uv = ((float2)(x, y) + 0.5f) * (float2)((float)w / out_w, (float)h / out_h) - 0.5f;
    uv = clamp(uv, (float2)(0.0f), (float2)(w - 1, h - 1));
    float2 fl = fmin(floor(uv), fmax((float2)(w - 2, h - 2), (float2)(0.0f)));
    float2 f = uv - fl;
    int i = (int)fl.y * w + (int)fl.x;
    int sx = w > 1 ? 1 : 0, sy = h > 1 ? w : 0;
    dst[y * out_w + x] = mix(mix(src[i], src[i + sx], f.x), mix(src[i + sy], src[i + sy + sx], f.x), f.y);
}
