"""Metaball particles binned on the host for point queries: what ``raytrace`` samples of
a metaball volume (kernels/raytrace.cl, particle_sum8), the channels of
render/metaballs.py at any point, not only at voxel centres."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .gpu_scene import OCC_BRICK
from .metaballs import split_affine, voxel_sizes

# voxels a side of a bin: the fastest raytrace of the cumulus (docs/pocl-notes.md, section 3)
FIELD_BIN = 4


@dataclass(frozen=True)
class BinnedField:
    """Primitives binned for point queries by ``raytrace``: bins are cubes of `bin` voxels a
    side; a point at continuous voxel index p lies in bin floor((p + 0.5) / bin) per axis
    (clamped to the grid), and a bin lists every primitive whose support reaches into it,
    in increasing order (bin_boxes). So a bin with an empty list holds nothing: the
    occupancy bricks (OCC_BRICK, kernels/common.h) are whole numbers of bins, and a brick is
    occupied when one of its bins is.

    records : (N, k) float32, what the kernel reads of each primitive (k a multiple of 8).
    start : (nbins + 1,) int32, items : (pairs,) int32: bin b's primitives are
        items[start[b]:start[b + 1]], bins x fastest.
    bins : (3,) int32 bins along x, y, z. voxel : (3,) float32 world size of a voxel along
        x, y, z (the grid's axes are orthogonal).
    """
    records: np.ndarray
    start: np.ndarray
    items: np.ndarray
    bin: int
    bins: np.ndarray
    voxel: np.ndarray

    def occupancy(self) -> np.ndarray:
        """(nbz, nby, nbx) bool over the occupancy bricks: those with a primitive's support
        in one of their bins."""
        return bin_occupancy(self.start, self.bin, self.bins)


@dataclass(frozen=True)
class ParticleField(BinnedField):
    """Metaball particles binned for point queries (BinnedField).

    records : (N, 8) float32 per particle: centre in continuous voxel index x, y, z;
        temperature (kelvin, 0 where particles carry none); 1/r^2 (world units^-2); weight;
        0, 0.
    tile : (n, n, n) float32 noise tile; noise : (3, 4) float32 continuous voxel index ->
        tile cells (the constant wrapped into [0, n)); amplitude : as MetaballSplat's.
    provider, world_to_index : where it came from (the NumPy evaluation, channels()).
    """
    tile: np.ndarray
    noise: np.ndarray
    amplitude: float
    provider: object
    world_to_index: np.ndarray
    kind = 1  # raytrace.py FIELD_DTYPE "particles": metaball particles

    def channels(self, p: np.ndarray) -> dict:
        """The channels at continuous voxel index points p (..., 3) (x, y, z), float64: the
        NumPy twin of the kernel's lookup (by MetaballSplat.sums_at, not by the bins)."""
        lin, off = split_affine(self.world_to_index)
        world = np.einsum("...j,kj->...k", np.asarray(p, np.float64) - off, np.linalg.inv(lin))
        return self.provider.sums_at(world)

    def density(self, p: np.ndarray) -> np.ndarray:
        return self.channels(p)["density"]


def bin_occupancy(start: np.ndarray, bin: int, bins: np.ndarray) -> np.ndarray:
    """(nbz, nby, nbx) bool over the occupancy bricks of a grid binned in `bins` (3,) bins
    of `bin` voxels a side (bin_boxes' start): the bricks with a non-empty bin."""
    per = OCC_BRICK // bin
    full = (np.diff(start) > 0).reshape(tuple(int(b) for b in bins[::-1]))
    nb = -(-bins // per)
    pad = np.zeros(tuple(int(n * per) for n in nb[::-1]), bool)
    pad[:full.shape[0], :full.shape[1], :full.shape[2]] = full
    return pad.reshape(nb[2], per, nb[1], per, nb[0], per).any(axis=(1, 3, 5))


def bin_boxes(c: np.ndarray, e: np.ndarray, dims: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Primitives binned in bins of FIELD_BIN voxels by their boxes: centre c and half
    extent e, (N, 3) float64 each, in continuous voxel index (x, y, z) of a grid of dims
    (nx, ny, nz) voxels. Returns start ((nbins + 1,) int32) and items ((pairs,) int32):
    bin b lists items[start[b]:start[b + 1]], every primitive whose box reaches into it,
    in increasing order; and bins (3,) int64 along x, y, z. A box wholly outside the grid
    is dropped."""
    nb = -(-dims // FIELD_BIN)
    lo = np.clip(np.floor((c - e + 0.5) / FIELD_BIN), 0, nb - 1).astype(np.int64)
    hi = np.clip(np.floor((c + e + 0.5) / FIELD_BIN), 0, nb - 1).astype(np.int64)
    # a box wholly outside the grid (clipped to an edge brick) is dropped
    miss = np.any((c + e < -0.5) | (c - e > dims - 0.5), axis=1)
    ext = np.where(miss[:, None], 0, hi - lo + 1).astype(np.int32)
    count = ext.prod(1)
    # the pairs (primitive, bin) in order; int32 (its divisions are the cost)
    owner = np.repeat(np.arange(len(c), dtype=np.int32), count)
    k = np.arange(len(owner), dtype=np.int32) - np.repeat((np.cumsum(count) - count).astype(np.int32), count)
    first = ((lo[:, 2] * nb[1] + lo[:, 1]) * nb[0] + lo[:, 0]).astype(np.int32)
    ex, exy = ext[:, 0][owner], (ext[:, 0] * ext[:, 1])[owner]
    dz = k // exy
    k -= dz * exy
    dy = k // ex
    b = first[owner] + (dz * int(nb[1]) + dy) * int(nb[0]) + (k - dy * ex)
    order = np.argsort(b, kind="stable")  # stable: each list in order
    start = np.concatenate([[0], np.cumsum(np.bincount(b, minlength=int(nb.prod())))]).astype(np.int32)
    return start, owner[order], nb


def bin_particles(balls, world_to_index: np.ndarray) -> ParticleField:
    """The particles of a MetaballSplat binned (:class:`ParticleField`) in bins of
    FIELD_BIN voxels."""
    voxel = voxel_sizes(split_affine(world_to_index)[0])
    c, e = balls.index_extents(world_to_index)
    e += 1e-3  # float32 slack
    start, items, nb = bin_boxes(c, e, np.array(balls.shape[::-1]))
    records = np.zeros((len(c), 8), np.float32)
    records[:, :3] = c
    if balls.temperature is not None:
        records[:, 3] = balls.temperature
    records[:, 4] = 1.0 / balls.particles[:, 3].astype(np.float64) ** 2
    records[:, 5] = balls.particles[:, 4]
    return ParticleField(records, start, items, FIELD_BIN, nb.astype(np.int32),
                         voxel.astype(np.float32), balls.tile, balls.index_to_tile(world_to_index),
                         balls.amplitude, balls, np.asarray(world_to_index, np.float64))
