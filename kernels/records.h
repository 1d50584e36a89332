#pragma once
// The shaded records the light sweeps write (sweep.cl, point_sweep.cl) and the
// compositor reads, and the voxels of a launch over a volume's occupied bricks.
#include "common.h"

// A voxel's record in the shaded grid at float g: (r, g, b) radiance scattered toward the
// eye per unit extinction, and the density. The compositor multiplies the two after
// interpolating each (kernels/composite.cl), which stays right in optically thick voxels
// where interpolating their product does not. Channels are g + k * channel_stride()
// (common.h).
INLINE void write_record(__global float *shaded, int g, vec3 src, float rho) {
    int c = channel_stride();
    shaded[g] = src.x;
    shaded[g + c] = src.y;
    shaded[g + 2 * c] = src.z;
    shaded[g + 3 * c] = rho;
}

INLINE void add_record(__global float *shaded, int g, vec3 src) {
    int c = channel_stride();
    shaded[g] += src.x;
    shaded[g + c] += src.y;
    shaded[g + 2 * c] += src.z;
}

// The voxel of this work-item in a launch over a volume's occupied bricks, global size
// (8, 8, 8 * count): bricks[get_global_id(2) / 8] is the brick's index (bz * nby + by) *
// nbx + bx. A brick cut short by the grid's edge has work-items past it: they read the
// edge voxel, so that only their store is masked (*store -1; one shared scratch record they
// all wrote was a write-write race to Oclgrind: docs/pocl-notes.md). Returns the voxel's
// index in its volume; *store: its record's float index.
INLINE int brick_voxel(__global const Volume *v, __global const int *bricks, vec3 *p, int *store) {
    int gz = get_global_id(2), b = bricks[gz / OCC_BRICK];
    int nbx = v->occ[0], nby = v->occ[1], nx = v->dims[0], ny = v->dims[1], nz = v->dims[2];
    int x = (b % nbx) * OCC_BRICK + get_global_id(0), y = ((b / nbx) % nby) * OCC_BRICK + get_global_id(1);
    int z = (b / (nbx * nby)) * OCC_BRICK + gz % OCC_BRICK;
    int inside = x < nx && y < ny && z < nz;
    x = x < nx ? x : nx - 1;  // not min: a call (common.h, sqrt_inline)
    y = y < ny ? y : ny - 1;
    z = z < nz ? z : nz - 1;
    *p = v3((float)x, (float)y, (float)z);
    int i = (z * ny + y) * nx + x;
    *store = inside ? 4 * (v->offset + i) : -1;
    return i;
}
