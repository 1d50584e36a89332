#pragma once
// Point queries of primitives binned on the host for raytrace (render/particle_field.py,
// bin_boxes): bins of `size` voxels a side, bins (nbx, nby, nbz) along x, y, z; a point at
// continuous voxel index p lies in bin floor((p + 0.5) / size) per axis, clamped, whose
// list items[start[b] .. start[b + 1]) holds every primitive reaching into it.
#include "common.h"

// For 8 lanes at continuous voxel indices (qx, qy, qz), the lanes `in`: runs the body (the
// last argument) for every item k of a bin with int8 `mine` the lanes in that bin, each
// bin once for all its lanes (neighbouring rays mostly share one).
#define FOR_BIN_ITEMS(qx, qy, qz, in, size, nbx, nby, nbz, start, mine, k, ...)                    \
    {                                                                                              \
        float inv_ = 1.0f / (size);                                                                \
        int8 bx_ = clamp(convert_int8(floor(((qx) + 0.5f) * inv_)), (int8)(0), (int8)((nbx) - 1));                 \
        int8 by_ = clamp(convert_int8(floor(((qy) + 0.5f) * inv_)), (int8)(0), (int8)((nby) - 1));                 \
        int8 bz_ = clamp(convert_int8(floor(((qz) + 0.5f) * inv_)), (int8)(0), (int8)((nbz) - 1));                 \
        int8 b_ = (bz_ * (nby) + by_) * (nbx) + bx_;                                               \
        int8 todo_ = (in);                                                                         \
        while (any(todo_)) {                                                                       \
            int lanes_[8], bins_[8], bin_ = 0;                                                     \
            vstore8(todo_, 0, lanes_);                                                             \
            vstore8(b_, 0, bins_);                                                                 \
            for (int l_ = 7; l_ >= 0; --l_)                                                        \
                if (lanes_[l_]) bin_ = bins_[l_];                                                  \
            int8 mine = todo_ && b_ == bin_;                                                       \
            todo_ = todo_ && !mine;                                                                \
            for (int k = (start)[bin_]; k < (start)[bin_ + 1]; ++k) __VA_ARGS__                    \
        }                                                                                          \
    }
