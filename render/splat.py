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
whose box holds it (a count, a prefix sum and a fill, with atomics); one work-item owns a
brick, sorts its list (so the sum's order, and the result, is the same every run),
accumulates its rows of ROW voxels in private memory while looping over the list
(visiting only the rows of each particle's support box, and in each row the 8-voxel
windows its support reaches), and writes every voxel once.
The noise factor 1 / (1 + a n)^2 is computed once per voxel, and only in rows that some
particle reaches.
"""
from __future__ import annotations

import numpy as np

from ..phenomena.noise import sample_tile
from .context import round_up
from .scene import DensityProvider

ROW = 16          # voxels per work-item along x: one float16 (kernels/splat.cl)
BRICK_Y = 8       # rows per brick along y and z (powers of two): one work-item per brick
BRICK_Z = 8
SPLAT_FILE = "splat.cl"
SPLAT_KERNELS = ("splat_count", "splat_scan", "splat_fill", "splat_metaballs")


def falloff(q):
    """F(q) = (1 - q)^3 for q < 1, else 0, with q = (distance / radius)^2: 1 at the centre,
    0 with zero slope at the radius."""
    return np.maximum(1.0 - np.asarray(q, np.float64), 0.0) ** 3


def _split_affine(world_to_index: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    w2i = np.asarray(world_to_index, np.float64)
    if w2i.shape != (3, 4):
        raise ValueError(f"world_to_index must be a (3, 4) affine, got shape {w2i.shape}")
    return w2i[:, :3], w2i[:, 3]


class MetaballGrid(DensityProvider):
    """Metaball particles to be splatted into a (nz, ny, nx) grid (see the module doc).

    particles : (N, 5) float32 world x, y, z, radius (> 0), weight (>= 0).
    shape : (nz, ny, nx) grid cells.
    tile : (n, n, n) float32 periodic noise tile, n a power of two, values in [-1, 1].
    noise_to_tile : (3, 4) float64 affine, world point -> tile cells (x, y, z).
    amplitude : a in [0, 1), the relative radius change at n = +-1.
    """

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

    def _voxel_ranges(self, world_to_index):
        """Per particle: centre in voxel index space (N, 3) float64 and the inclusive voxel
        ranges lo, hi : (N, 3) int32 (x, y, z) holding every voxel centre within its
        support, clipped to the grid (empty where hi < lo)."""
        lin, off = _split_affine(world_to_index)
        # einsum: numpy's matmul of (N, 3) by (3, 3) is ten times slower
        c = np.einsum("ij,kj->ik", self.particles[:, :3].astype(np.float64), lin) + off
        # a sphere of radius R spans R * |row k of the linear part| along index axis k
        e = self.support[:, None] * np.linalg.norm(lin, axis=1)[None, :]
        dims = np.array(self.shape[::-1])
        lo = np.maximum(np.ceil(c - e), 0).astype(np.int32)
        hi = np.minimum(np.floor(c + e), dims - 1).astype(np.int32)
        return c, lo, hi

    def noise_factor(self, world: np.ndarray) -> np.ndarray:
        """1 / (1 + a n(x))^2 at world points (..., 3), float64 (the q multiplier)."""
        u = np.einsum("...j,kj->...k", world, self.noise_to_tile[:, :3]) + self.noise_to_tile[:, 3]
        return 1.0 / (1.0 + self.amplitude * sample_tile(self.tile, u)) ** 2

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

    def upload(self, gpu, world_to_index: np.ndarray, out=None, offset: int = 0):
        """Splat on the device. Returns a cl.Buffer of nz*ny*nx float32 (x fastest): ``out``
        if given (written from float index ``offset`` on, e.g. a scene's concatenated
        grids), else a new buffer. Enqueued, but for one wait on the binning's pair count
        (the size of the brick lists)."""
        import pyopencl as cl

        lin, off = _split_affine(world_to_index)
        i2w_lin = np.linalg.inv(lin)
        metric = i2w_lin.T @ i2w_lin  # squared world length of index steps
        voxel = np.sqrt(np.diag(metric))
        if np.abs(metric - np.diag(np.diag(metric))).max() > 1e-9 * metric.max():
            raise ValueError("MetaballGrid needs a grid whose index axes are orthogonal in world "
                             "space (a rotated box of voxels); got a sheared world_to_index")
        nz, ny, nx = self.shape
        n = self.tile.shape[0]
        # index -> tile cells; the constant wraps (the tile is periodic), keeping float32
        # coordinates small inside the kernel
        t_lin = self.noise_to_tile[:, :3] @ i2w_lin
        t_off = np.mod(self.noise_to_tile[:, :3] @ (-i2w_lin @ off) + self.noise_to_tile[:, 3], n)
        rows = np.hstack([t_lin, t_off[:, None]]).astype(np.float32)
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
        k_count, k_scan, k_fill, k_splat = (gpu.kernel(SPLAT_FILE, name, defines) for name in SPLAT_KERNELS)
        count, fill = gpu.kept("splat.count", 4 * bricks), gpu.kept("splat.fill", 4 * bricks)
        start = gpu.kept("splat.start", 4 * (bricks + 1))
        records, boxes = gpu.kept("splat.records", 32 * max(m, 1)), gpu.kept("splat.boxes", 32 * max(m, 1))
        # the input buffers must stay referenced until enqueued: set_args does not keep them
        d_particles = gpu.to_device(self.particles if m else np.zeros((1, 5), np.float32))
        d_tile = gpu.to_device(self.tile)
        q = gpu.queue
        cl.enqueue_fill_buffer(q, count, np.int32(0), 0, 4 * bricks)
        if m:
            k_count(q, (round_up(m, 64),), (64,), d_particles, np.int32(m), w2i[0], w2i[1], w2i[2], reach,
                    np.float32(self.amplitude), dims, nb4, records, boxes, count)
        k_scan(q, (1,), (1,), count, np.int32(bricks), start, fill)
        pairs = np.zeros(1, np.int32)
        cl.enqueue_copy(q, pairs, start, src_offset=4 * bricks)  # waits
        items = gpu.kept("splat.items", 4 * max(int(pairs[0]), 1))
        if m:
            k_fill(q, (round_up(m, 64),), (64,), boxes, np.int32(m), fill, items, nb4)
        k_splat.set_args(out, np.int32(offset), records, start, items, d_tile, np.int32(n.bit_length() - 1),
                         rows[0], rows[1], rows[2], np.float32(self.amplitude), np.array([*voxel, 0], np.float32),
                         dims, nb4[:2].copy())
        # one work-item per brick, no local cooperation; a fixed local size means one JIT
        # for every grid size
        cl.enqueue_nd_range_kernel(q, k_splat, tuple(int(b) for b in nb), (1, 1, 1))
        return out
