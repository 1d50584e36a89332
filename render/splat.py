"""Metaball particles splatted into a density grid: NumPy reference and OpenCL kernel.

Density at a world point x (dimensionless, >= 0)::

    rho(x) = sum_i  w_i * F( |x - c_i|^2 / (r_i * (1 + a * n(x)))^2 )
    F(q)   = (1 - q)^3 for q < 1, else 0

c_i, r_i, w_i : particle centre, radius (world units) and peak density; n(x) in [-1, 1]:
the periodic noise tile looked up trilinearly (:func:`skyfire.phenomena.noise.sample_tile`)
at ``noise_to_tile @ [x, 1]``; a = amplitude in [0, 1). The noise scales every particle's
radius by 1 + a*n(x), so a particle's support reaches at most r_i * (1 + a). F is 1 at the
centre, falls smoothly to 0 at the (noisy) radius and is C2 there (F = F' = F'' = 0);
overlapping particles add. F is a polynomial in q = d^2 / R^2: no sqrt, no exp.

The kernel (kernels/splat.cl) gathers: the grid is cut into bricks of ROW x BRICK_Y x
BRICK_Z voxels; per particle, the device finds the box of bricks its support reaches
(widened by a thousandth of a voxel against float32 rounding: a brick too many costs
nothing, the rows are clipped to the support again) and lists per brick the particles
whose box holds it, in particle order (a count per chunk of particles, a prefix sum and a
fill; no atomics, and the same lists every run); one work-item owns a brick, accumulates
its rows of ROW voxels in private memory while looping over its list (visiting only the
rows of each particle's support box, and in each row the window of 4 voxels its support
fits in or the 8-voxel windows it reaches), and writes every voxel once: the same floats
added in the same order every run.
The noise factor 1 / (1 + a n)^2 is computed once per voxel, and only in rows that some
particle reaches.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..phenomena.noise import sample_tile
from .context import round_up
from .gpu_scene import OCC_BRICK
from .scene import DensityProvider

ROW = 16          # voxels per work-item along x: one float16 (kernels/splat.cl)
# rows per brick along y and z (multiples of OCC_BRICK), one work-item per brick: the
# fastest shape on the cumulus (docs/pocl-notes.md, section 1)
BRICK_Y = 32
BRICK_Z = 16
# voxels a side of the particle field's bins (ParticleField): the fastest raytrace of the
# cumulus (docs/pocl-notes.md, section 3)
FIELD_BIN = 4
SPLAT_FILE = "splat.cl"
SPLAT_KERNELS = ("splat_pad_tile", "splat_count", "splat_offsets", "splat_scan", "splat_fill", "splat_metaballs")
# chunks of particles binned apart per compute unit: enough for PoCL to balance its
# threads, few enough that the per-brick sum over chunks stays small
CHUNKS_PER_UNIT = 8


def falloff(q):
    """F(q) = (1 - q)^3 for q < 1, else 0, with q = (distance / radius)^2: 1 at the centre,
    0 with zero slope at the radius."""
    return np.maximum(1.0 - np.asarray(q, np.float64), 0.0) ** 3


def padded_tile(tile: np.ndarray) -> np.ndarray:
    """(n + 1, n + 1, n + 1) float32: the periodic (n, n, n) tile with its first layer
    repeated after its last along each axis, the layout the kernels read (kernels/noise.h:
    a lookup's 8 corners at fixed offsets from the first, with no wrap)."""
    return np.pad(np.asarray(tile, np.float32), 1, mode="wrap")[1:, 1:, 1:]


def _split_affine(world_to_index: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    w2i = np.asarray(world_to_index, np.float64)
    if w2i.shape != (3, 4):
        raise ValueError(f"world_to_index must be a (3, 4) affine, got shape {w2i.shape}")
    return w2i[:, :3], w2i[:, 3]


@dataclass(frozen=True)
class ParticleField:
    """Metaball particles binned for point queries: the density of the module doc at any
    point, not only at voxel centres (what ``raytrace`` samples: kernels/raytrace.cl).

    A bin is a cube of `bin` voxels a side; a point at continuous voxel index p lies in bin
    floor((p + 0.5) / bin) per axis (clamped to the grid), and a bin lists every particle
    whose support reaches into it, in increasing particle order. So a bin with an empty
    list has density 0 throughout: the occupancy bricks (OCC_BRICK, kernels/common.h) are
    whole numbers of bins, and a brick is occupied when one of its bins is.

    records : (N, 8) float32 per particle: centre in continuous voxel index x, y, z; 0; 1/r^2
        (world units^-2); weight; 0, 0.
    start : (nbins + 1,) int32, items : (pairs,) int32: bin b's particles are
        items[start[b]:start[b + 1]], bins x fastest.
    bins : (3,) int32 bins along x, y, z. voxel : (3,) float32 world size of a voxel along
        x, y, z (the grid's axes are orthogonal).
    tile : (n, n, n) float32 noise tile; noise : (3, 4) float32 continuous voxel index ->
        tile cells (the constant wrapped into [0, n)); amplitude : as MetaballGrid's.
    provider, world_to_index : where it came from (the NumPy evaluation, density()).
    """
    records: np.ndarray
    start: np.ndarray
    items: np.ndarray
    bin: int
    bins: np.ndarray
    voxel: np.ndarray
    tile: np.ndarray
    noise: np.ndarray
    amplitude: float
    provider: "MetaballGrid"
    world_to_index: np.ndarray

    def occupancy(self) -> np.ndarray:
        """(nbz, nby, nbx) bool over the occupancy bricks: those with a particle's support
        in one of their bins."""
        per = OCC_BRICK // self.bin
        full = (np.diff(self.start) > 0).reshape(tuple(int(b) for b in self.bins[::-1]))
        nb = -(-self.bins // per)
        pad = np.zeros(tuple(int(n * per) for n in nb[::-1]), bool)
        pad[:full.shape[0], :full.shape[1], :full.shape[2]] = full
        return pad.reshape(nb[2], per, nb[1], per, nb[0], per).any(axis=(1, 3, 5))

    def density(self, p: np.ndarray) -> np.ndarray:
        """The density at continuous voxel index points p (..., 3) (x, y, z), float64: the
        NumPy twin of the kernel's lookup (by MetaballGrid.density_at, not by the bins)."""
        lin, off = _split_affine(self.world_to_index)
        world = np.einsum("...j,kj->...k", np.asarray(p, np.float64) - off, np.linalg.inv(lin))
        return self.provider.density_at(world)


class MetaballGrid(DensityProvider):
    """Metaball particles to be splatted into a (nz, ny, nx) grid (see the module doc).

    particles : (N, 5) float32 world x, y, z, radius (> 0), weight (>= 0).
    shape : (nz, ny, nx) grid cells.
    tile : (n, n, n) float32 periodic noise tile, n a power of two, values in [-1, 1].
    noise_to_tile : (3, 4) float64 affine, world point -> tile cells (x, y, z).
    amplitude : a in [0, 1), the relative radius change at n = +-1.
    """

    has_field = True
    writes_occupancy = True

    def __init__(self, particles, shape, tile, noise_to_tile, amplitude: float):
        p = np.asarray(particles, np.float32)
        if p.ndim != 2 or p.shape[1] != 5:
            raise ValueError(f"particles must be (N, 5) x, y, z, radius, weight; got shape {p.shape}")
        self.particles = np.ascontiguousarray(p)
        shape = tuple(int(s) for s in shape)
        if len(shape) != 3 or min(shape) < 1:
            raise ValueError(f"grid shape must be 3 positive counts (nz, ny, nx), got {shape}")
        self.shape = shape
        t = np.ascontiguousarray(tile, np.float32)
        n = t.shape[0]
        if t.shape != (n, n, n) or n & (n - 1):
            raise ValueError(f"noise tile must be (n, n, n) with n a power of two, got {t.shape}")
        self.tile = t
        self.noise_to_tile = np.asarray(noise_to_tile, np.float64).reshape(3, 4)
        if not 0.0 <= amplitude < 1.0:
            raise ValueError(f"noise amplitude must be in [0, 1), got {amplitude}")
        self.amplitude = float(amplitude)

    def key(self) -> tuple:
        """Every input of the grid, by value (a copy: arrays changed in place make a new key)."""
        return (self.shape, self.particles.tobytes(), self.tile.tobytes(), self.noise_to_tile.tobytes(),
                self.amplitude)

    @property
    def support(self) -> np.ndarray:
        """(N,) float64: the largest radius a particle's density reaches, r * (1 + a)."""
        return self.particles[:, 3].astype(np.float64) * (1.0 + self.amplitude)

    @staticmethod
    def _voxel_sizes(lin: np.ndarray) -> np.ndarray:
        """(3,) world size of a voxel along x, y, z; the index axes must be orthogonal."""
        i2w_lin = np.linalg.inv(lin)
        metric = i2w_lin.T @ i2w_lin  # squared world length of index steps
        if np.abs(metric - np.diag(np.diag(metric))).max() > 1e-9 * metric.max():
            raise ValueError("MetaballGrid needs a grid whose index axes are orthogonal in world "
                             "space (a rotated box of voxels); got a sheared world_to_index")
        return np.sqrt(np.diag(metric))

    def _index_to_tile(self, world_to_index) -> np.ndarray:
        """(3, 4) float32 affine, continuous voxel index -> tile cells; the constant wraps
        (the tile is periodic), keeping float32 coordinates small inside the kernels."""
        lin, off = _split_affine(world_to_index)
        i2w_lin = np.linalg.inv(lin)
        t_lin = self.noise_to_tile[:, :3] @ i2w_lin
        t_off = np.mod(self.noise_to_tile[:, :3] @ (-i2w_lin @ off) + self.noise_to_tile[:, 3], self.tile.shape[0])
        return np.hstack([t_lin, t_off[:, None]]).astype(np.float32)

    def _index_extents(self, world_to_index):
        """Per particle: centre in voxel index space and the support's half extent along
        each index axis, (N, 3) float64 each (x, y, z)."""
        lin, off = _split_affine(world_to_index)
        # einsum: numpy's matmul of (N, 3) by (3, 3) is ten times slower
        c = np.einsum("ij,kj->ik", self.particles[:, :3].astype(np.float64), lin) + off
        # a sphere of radius R spans R * |row k of the linear part| along index axis k
        return c, self.support[:, None] * np.linalg.norm(lin, axis=1)[None, :]

    def _voxel_ranges(self, world_to_index):
        """Per particle: centre in voxel index space (N, 3) float64 and the inclusive voxel
        ranges lo, hi : (N, 3) int32 (x, y, z) holding every voxel centre within its
        support, clipped to the grid (empty where hi < lo)."""
        c, e = self._index_extents(world_to_index)
        dims = np.array(self.shape[::-1])
        lo = np.maximum(np.ceil(c - e), 0).astype(np.int32)
        hi = np.minimum(np.floor(c + e), dims - 1).astype(np.int32)
        return c, lo, hi

    def noise_factor(self, world: np.ndarray) -> np.ndarray:
        """1 / (1 + a n(x))^2 at world points (..., 3), float64 (the q multiplier)."""
        u = np.einsum("...j,kj->...k", world, self.noise_to_tile[:, :3]) + self.noise_to_tile[:, 3]
        return 1.0 / (1.0 + self.amplitude * sample_tile(self.tile, u)) ** 2

    def density_at(self, world: np.ndarray) -> np.ndarray:
        """The density (module doc) at world points (..., 3), float64, summed over every
        particle: the definition, for tests (points times particles in work)."""
        x = np.asarray(world, np.float64)
        flat = x.reshape(-1, 3)
        g = self.noise_factor(flat)
        p = self.particles.astype(np.float64)
        out = np.zeros(len(flat))
        chunk = max(1, 2**21 // max(len(p), 1))  # points per block: bounded memory
        for a in range(0, len(flat), chunk):
            d2 = ((flat[a:a + chunk, None, :] - p[None, :, :3]) ** 2).sum(-1)
            out[a:a + chunk] = (p[:, 4] * falloff(d2 / p[:, 3] ** 2 * g[a:a + chunk, None])).sum(-1)
        return out.reshape(x.shape[:-1])

    def field(self, world_to_index: np.ndarray) -> ParticleField:
        """The particles binned (:class:`ParticleField`) on the host, in bins of FIELD_BIN
        voxels."""
        voxel = self._voxel_sizes(_split_affine(world_to_index)[0])
        c, e = self._index_extents(world_to_index)
        e += 1e-3  # float32 slack
        nb = -(-np.array(self.shape[::-1]) // FIELD_BIN)
        lo = np.clip(np.floor((c - e + 0.5) / FIELD_BIN), 0, nb - 1).astype(np.int64)
        hi = np.clip(np.floor((c + e + 0.5) / FIELD_BIN), 0, nb - 1).astype(np.int64)
        # a support wholly outside the grid (clipped to an edge brick) is dropped
        miss = np.any((c + e < -0.5) | (c - e > np.array(self.shape[::-1]) - 0.5), axis=1)
        ext = np.where(miss[:, None], 0, hi - lo + 1).astype(np.int32)
        count = ext.prod(1)
        # the pairs (particle, bin) in particle order; int32 (its divisions are the cost)
        owner = np.repeat(np.arange(len(c), dtype=np.int32), count)
        k = np.arange(len(owner), dtype=np.int32) - np.repeat((np.cumsum(count) - count).astype(np.int32), count)
        first = ((lo[:, 2] * nb[1] + lo[:, 1]) * nb[0] + lo[:, 0]).astype(np.int32)
        ex, exy = ext[:, 0][owner], (ext[:, 0] * ext[:, 1])[owner]
        dz = k // exy
        k -= dz * exy
        dy = k // ex
        b = first[owner] + (dz * int(nb[1]) + dy) * int(nb[0]) + (k - dy * ex)
        order = np.argsort(b, kind="stable")  # stable: each list in particle order
        start = np.concatenate([[0], np.cumsum(np.bincount(b, minlength=int(nb.prod())))]).astype(np.int32)
        records = np.zeros((len(c), 8), np.float32)
        records[:, :3] = c
        records[:, 4] = 1.0 / self.particles[:, 3].astype(np.float64) ** 2
        records[:, 5] = self.particles[:, 4]
        return ParticleField(records, start, owner[order], FIELD_BIN, nb.astype(np.int32),
                             voxel.astype(np.float32), self.tile, self._index_to_tile(world_to_index),
                             self.amplitude, self, np.asarray(world_to_index, np.float64))

    def to_array(self, world_to_index: np.ndarray) -> np.ndarray:
        """(nz, ny, nx) float32: the density at voxel centres, in float64 then rounded.
        Loops over particles in Python (each over its own support box): a test oracle
        and host fallback, seconds for tens of thousands of particles."""
        lin, off = _split_affine(world_to_index)
        i2w = np.linalg.inv(lin)
        nz, ny, nx = self.shape
        out = np.zeros(self.shape)
        _, lo, hi = self._voxel_ranges(world_to_index)
        live = np.flatnonzero(np.all(hi >= lo, axis=1))
        if live.size == 0:
            return out.astype(np.float32)
        ix, iy, iz = np.arange(nx), np.arange(ny), np.arange(nz)

        def world_of(kz, jy, ix_):
            idx = np.stack(np.broadcast_arrays(ix_[None, None, :], jy[None, :, None],
                                               kz[:, None, None]), axis=-1).astype(np.float64)
            return np.einsum("...j,kj->...k", idx - off, i2w)

        # noise factor per voxel, a z-slab at a time to bound memory
        g = np.empty(self.shape)
        for k0 in range(0, nz, 8):
            kz = iz[k0:k0 + 8]
            g[k0:k0 + 8] = self.noise_factor(world_of(kz, iy, ix))
        for i in live:
            x0, y0, z0 = lo[i]
            x1, y1, z1 = hi[i] + 1
            pos = world_of(iz[z0:z1], iy[y0:y1], ix[x0:x1])
            cx, cy, cz, r, w = self.particles[i].astype(np.float64)
            d2 = (pos[..., 0] - cx) ** 2 + (pos[..., 1] - cy) ** 2 + (pos[..., 2] - cz) ** 2
            out[z0:z1, y0:y1, x0:x1] += w * falloff(d2 / (r * r) * g[z0:z1, y0:y1, x0:x1])
        return out.astype(np.float32)

    def upload(self, gpu, world_to_index: np.ndarray, out=None, offset: int = 0, occupancy=None, state=None):
        """Splat on the device. Returns a cl.Buffer of nz*ny*nx float32 (x fastest): ``out``
        if given (written from float index ``offset`` on, e.g. a scene's concatenated
        grids), else a new buffer. occupancy : None, or (buffer, byte offset) where the
        grid's occupancy goes, (nbz, nby, nbx) uint8 over bricks of OCC_BRICK voxels
        (DensityProvider.writes_occupancy). state : None, or the dict of this place of
        ``out`` (DensityProvider.upload): it keeps which bricks the last splat there left
        without particles, all zeros, and those still without any are not written again.
        Enqueued, but for one wait on the binning's pair count (the size of the brick
        lists)."""
        import pyopencl as cl

        lin, off = _split_affine(world_to_index)
        voxel = np.array([*self._voxel_sizes(lin), 0], np.float32)
        nz, ny, nx = self.shape
        n = self.tile.shape[0]
        rows = self._index_to_tile(world_to_index)
        w2i = np.asarray(world_to_index, np.float32)
        # a sphere of radius R spans R * |row k of the linear part| voxels along index axis k
        reach = np.array([*np.linalg.norm(lin, axis=1), 0], np.float32)
        dims = np.array([nx, ny, nz, 0], np.int32)
        nb = -(-dims[:3] // [ROW, BRICK_Y, BRICK_Z])
        nb4 = np.array([*nb, 0], np.int32)
        bricks, m = int(nb.prod()), len(self.particles)
        if out is None:
            out = gpu.empty(4 * nz * ny * nx)
        defines = {"BRICK_Y": BRICK_Y, "BRICK_Z": BRICK_Z}
        k_pad, k_count, k_offsets, k_scan, k_fill, k_splat = (gpu.kernel(SPLAT_FILE, name, defines)
                                                              for name in SPLAT_KERNELS)
        chunks = CHUNKS_PER_UNIT * gpu.device.max_compute_units
        chunk = np.int32(-(-m // chunks))
        hist, count = gpu.kept("splat.hist", 4 * chunks * bricks), gpu.kept("splat.count", 4 * bricks)
        start = gpu.kept("splat.start", 4 * (bricks + 1))
        records, boxes = gpu.kept("splat.records", 32 * max(m, 1)), gpu.kept("splat.boxes", 32 * max(m, 1))
        # the input buffers must stay referenced until enqueued: set_args does not keep them
        d_particles = gpu.wrap(self.particles if m else np.zeros((1, 5), np.float32))
        q = gpu.queue
        # the tile as the kernels read it, padded on the device (faster than NumPy's pad);
        # kept in the place's state for a tile that cannot change (read-only, its own
        # memory: a Cloud's, the same array every frame)
        shift, side = np.int32(n.bit_length() - 1), n + 1
        fixed = not self.tile.flags.writeable and self.tile.base is None
        keep = fixed and state is not None
        held = state.get("tile") if keep else None
        if held is not None and held[0] is self.tile:
            d_padded = held[1]
        else:
            d_padded = gpu.empty(4 * side ** 3) if keep else gpu.kept("splat.tile", 4 * side ** 3)
            d_tile = gpu.wrap(self.tile)
            k_pad(q, (side,) * 3, gpu.rows((side,) * 3), d_tile, shift, d_padded)
            if keep:
                state["tile"] = (self.tile, d_padded)
        cl.enqueue_fill_buffer(q, hist, np.int32(0), 0, 4 * chunks * bricks)
        if m:
            k_count(q, (chunks,), (1,), d_particles, np.int32(m), chunk, w2i[0], w2i[1], w2i[2], reach, voxel,
                    np.float32(self.amplitude), dims, nb4, records, boxes, hist)
        k_offsets(q, (round_up(bricks, 64),), (64,), hist, np.int32(chunks), np.int32(bricks), count)
        k_scan(q, (1,), (1,), count, np.int32(bricks), start)
        pairs = np.zeros(1, np.int32)
        cl.enqueue_copy(q, pairs, start, src_offset=4 * bricks)  # waits
        items = gpu.kept("splat.items", 4 * max(int(pairs[0]), 1))
        if m:
            k_fill(q, (chunks,), (1,), boxes, np.int32(m), chunk, hist, start, items, nb4)
        if occupancy is None:
            d_occ, occ_offset, nocc = gpu.kept("splat.no_occupancy", 4), 0, np.zeros(4, np.int32)
        else:
            (d_occ, occ_offset), nocc = occupancy, np.array([*-(-dims[:3] // OCC_BRICK), 0], np.int32)
            cl.enqueue_fill_buffer(q, d_occ, np.uint8(0), occ_offset, int(nocc[:3].prod()))
        # which bricks the last splat at this place (a grid of this shape) left empty
        held = None if state is None else state.get("zero_bricks")
        known = held is not None and held[0] == self.shape
        d_zeros = held[1] if known else gpu.empty(bricks) if state is not None else gpu.kept("splat.zeros", bricks)
        if state is not None:
            state["zero_bricks"] = (self.shape, d_zeros)  # true once this splat has run
        k_splat.set_args(out, np.int32(offset), records, start, items, d_padded, shift,
                         rows[0], rows[1], rows[2], np.float32(self.amplitude), voxel,
                         dims, nb4[:2].copy(), d_occ, np.int32(occ_offset), nocc, d_zeros, np.int32(known))
        # one work-item per brick, no local cooperation; a fixed local size means one JIT
        # for every grid size
        cl.enqueue_nd_range_kernel(q, k_splat, tuple(int(b) for b in nb), (1, 1, 1))
        return out
