"""A grid's channels at another resolution (quality "auto" on grid volumes, render/lod.py).

Down-sampling, each new voxel holds the mean over its cell of the old grid's field as
render/scene.py defines it (trilinear between the old cell centres, clamped to the
outermost centres within half a voxel of a face): a box filter of the field, no aliasing
of detail finer than the new voxel. Up-sampling, it holds the field at its centre (no
detail there to alias; a mean over the small new cell would blur the old voxels' detail
once more: on configs/grid.toml's density up-sampled 1.4 times that was 4.7 % off the
converged raytrace of the file's grid at `pixels_per_voxel` 2, against 2.2 % at its own
voxels). The operator is separable: one sparse (n_new, n_old) matrix per axis.
"""
from __future__ import annotations

import numpy as np

SAMPLES_PER_OLD_VOXEL = 4  # down-sampling: midpoint-rule samples of the field per old voxel a new cell spans


def axis_matrix(n_old: int, n_new: int):
    """(n_new, n_old) float32 sparse (CSR) matrix: new cell i's value from the 1D field of
    the old centres: its mean over the cell down-sampling, its value at the centre
    up-sampling (module doc)."""
    from scipy import sparse  # scipy imports slowly (0.2 s): only when a grid is resampled
    s = n_old / n_new  # new cell width in old voxels
    k = int(np.ceil(SAMPLES_PER_OLD_VOXEL * s)) if s > 1 else 1
    # sample points (old index space, centre of old voxel j at j) across each new cell
    x = (np.arange(n_new)[:, None] + (np.arange(k)[None, :] + 0.5) / k) * s - 0.5
    x = np.clip(x, 0.0, n_old - 1.0)
    j0 = np.minimum(np.floor(x).astype(np.int64), max(n_old - 2, 0))
    f = x - j0 if n_old > 1 else np.zeros_like(x)
    rows = np.repeat(np.arange(n_new), k)
    m = sparse.coo_matrix(((1.0 - f).ravel() / k, (rows, j0.ravel())), shape=(n_new, n_old)) + \
        sparse.coo_matrix((f.ravel() / k, (rows, np.minimum(j0 + 1, n_old - 1).ravel())), shape=(n_new, n_old))
    return m.tocsr().astype(np.float32)


def resample(grid: np.ndarray, shape: tuple[int, int, int]) -> np.ndarray:
    """grid : (nz, ny, nx) or (nz, ny, nx, c) float32 -> the same at `shape` (nz', ny', nx')
    float32 (module doc); non-negative where grid is."""
    out = np.asarray(grid, np.float32)
    for axis, n in enumerate(shape):
        if out.shape[axis] != n:
            moved = np.moveaxis(out, axis, 0)
            flat = axis_matrix(moved.shape[0], int(n)) @ moved.reshape(moved.shape[0], -1)
            out = np.moveaxis(flat.reshape((int(n),) + moved.shape[1:]), 0, axis)
    return np.ascontiguousarray(out, np.float32)
