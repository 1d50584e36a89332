"""Metaball particles as a volume's channels: the density (and temperature) they make,
and the channel provider that builds them (from skyfire.phenomena.data.Metaballs).

Density at a world point x (dimensionless, >= 0)::

    rho(x) = sum_i  w_i * F( |x - c_i|^2 / (r_i * (1 + a * n(x)))^2 )
    F(q)   = (1 - q)^3 for q < 1, else 0

c_i, r_i, w_i : particle centre, radius (world units) and peak density; n(x) in [-1, 1]:
the periodic noise tile looked up trilinearly, wrapping, at ``noise_to_tile @ [x, 1]``
(kernels/noise.h); a = amplitude in [0, 1). The noise scales every particle's radius by
1 + a*n(x), so a particle's support reaches at most r_i * (1 + a). F is 1 at the centre,
falls smoothly to 0 at the (noisy) radius and is C2 there (F = F' = F'' = 0); overlapping
particles add. F is a polynomial in q = d^2 / R^2: no sqrt, no exp.

Particles that carry a temperature T_i (kelvin) make the temperature channel::

    T(x) = sum_i T_i F_i(x) / max(sum_i F_i(x), 1)

the falloff-weighted mean of the particles covering x where they cover it at least once,
fading toward 0 K toward the edge of the last one (a hot particle alone has its own
temperature at its centre and cools to nothing at its radius): overlaps never add up to
more than the hottest particle, and the edges of a fireball cool smoothly.

render/splat.py builds these on the device; render/particle_field.py bins the particles
so that ``raytrace`` samples them at any point.
"""
from __future__ import annotations

import numpy as np

from .scene import ChannelProvider, provider

MAX_CHUNK = 2**21  # points times particles of one block of the NumPy definition (bounded memory)


def falloff(q):
    """F(q) = (1 - q)^3 for q < 1, else 0, with q = (distance / radius)^2: 1 at the centre,
    0 with zero slope at the radius."""
    return np.maximum(1.0 - np.asarray(q, np.float64), 0.0) ** 3


def split_affine(world_to_index: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    w2i = np.asarray(world_to_index, np.float64)
    if w2i.shape != (3, 4):
        raise ValueError(f"world_to_index must be a (3, 4) affine, got shape {w2i.shape}")
    return w2i[:, :3], w2i[:, 3]


def voxel_sizes(lin: np.ndarray) -> np.ndarray:
    """(3,) world size of a voxel along x, y, z of the linear part `lin` of a world -> index
    affine; the index axes must be orthogonal."""
    i2w_lin = np.linalg.inv(lin)
    metric = i2w_lin.T @ i2w_lin  # squared world length of index steps
    if np.abs(metric - np.diag(np.diag(metric))).max() > 1e-9 * metric.max():
        raise ValueError("metaballs need a grid whose index axes are orthogonal in world "
                         "space (a rotated box of voxels); got a sheared world_to_index")
    return np.sqrt(np.diag(metric))


def padded_tile(tile: np.ndarray) -> np.ndarray:
    """(n + 1, n + 1, n + 1) float32: the periodic (n, n, n) tile with its first layer
    repeated after its last along each axis, the layout the kernels read (kernels/noise.h:
    a lookup's 8 corners at fixed offsets from the first, with no wrap)."""
    return np.pad(np.asarray(tile, np.float32), 1, mode="wrap")[1:, 1:, 1:]


@provider("metaballs")
class MetaballSplat(ChannelProvider):
    """The channels of metaball particles (module doc), built on a grid.

    data : :class:`skyfire.phenomena.data.Metaballs`: centres, radius, channels "density"
        (each particle's peak density, required) and "temperature" (kelvin, optional),
        the noise tile and its affine, the grid's shape and box.
    particles : (N, 5) float32 world x, y, z, radius, weight: what the kernels read.
    temperature : (N,) float32 kelvin, or None.
    """

    has_field = True
    writes_occupancy = True

    def __init__(self, data):
        unknown = sorted(set(data.channels) - {"density", "temperature"})
        if unknown or "density" not in data.channels:
            raise ValueError(f"metaballs carry 'density' and optionally 'temperature', got {sorted(data.channels)}")
        # column_stack's result is a new C-ordered array: cast only if it is not float32 already
        self.particles = np.column_stack([data.centres, data.radius, data.channels["density"]]).astype(
            np.float32, copy=False)
        t = data.channels.get("temperature")
        self.temperature = None if t is None else np.ascontiguousarray(t, np.float32)
        self.channels = ("density",) if t is None else ("density", "temperature")
        self.shape = tuple(data.shape)
        tile = np.asarray(data.noise_tile)
        n = tile.shape[0]
        if tile.shape != (n, n, n) or n & (n - 1) or tile.dtype != np.float32:
            raise ValueError(f"noise tile must be (n, n, n) float32 with n a power of two, got "
                             f"{tile.shape} {tile.dtype}")
        self.tile = tile  # as given: a read-only tile's padded copy is kept across frames
        self.noise_to_tile = np.asarray(data.noise_to_tile, np.float64).reshape(3, 4)
        self.amplitude = float(data.noise_amplitude)
        self.bbox_min, self.bbox_max = data.bbox_min, data.bbox_max

    def key(self) -> tuple:
        """Every input of the channels, by value (a copy: arrays changed in place make a new key)."""
        hot = b"" if self.temperature is None else self.temperature.tobytes()
        return (self.shape, self.particles.tobytes(), hot, self.tile.tobytes(), self.noise_to_tile.tobytes(),
                self.amplitude)

    @property
    def support(self) -> np.ndarray:
        """(N,) float64: the largest radius a particle's density reaches, r * (1 + a)."""
        return self.particles[:, 3].astype(np.float64) * (1.0 + self.amplitude)

    def index_to_tile(self, world_to_index) -> np.ndarray:
        """(3, 4) float32 affine, continuous voxel index -> tile cells; the constant wraps
        (the tile is periodic), keeping float32 coordinates small inside the kernels."""
        lin, off = split_affine(world_to_index)
        i2w_lin = np.linalg.inv(lin)
        t_lin = self.noise_to_tile[:, :3] @ i2w_lin
        t_off = np.mod(self.noise_to_tile[:, :3] @ (-i2w_lin @ off) + self.noise_to_tile[:, 3], self.tile.shape[0])
        return np.hstack([t_lin, t_off[:, None]]).astype(np.float32)

    def index_extents(self, world_to_index):
        """Per particle: centre in voxel index space and the support's half extent along
        each index axis, (N, 3) float64 each (x, y, z)."""
        lin, off = split_affine(world_to_index)
        # einsum: numpy's matmul of (N, 3) by (3, 3) is ten times slower
        c = np.einsum("ij,kj->ik", self.particles[:, :3].astype(np.float64), lin) + off
        # a sphere of radius R spans R * |row k of the linear part| along index axis k
        return c, self.support[:, None] * np.linalg.norm(lin, axis=1)[None, :]

    def voxel_ranges(self, world_to_index):
        """Per particle: the inclusive voxel ranges lo, hi : (N, 3) int64 (x, y, z) holding
        every voxel centre within its support, clipped to the grid (empty where hi < lo)."""
        c, e = self.index_extents(world_to_index)
        lo = np.maximum(np.ceil(c - e), 0).astype(np.int64)
        hi = np.minimum(np.floor(c + e), np.array(self.shape[::-1]) - 1).astype(np.int64)
        return lo, hi

    def noise_factor(self, world: np.ndarray) -> np.ndarray:
        """1 / (1 + a n(x))^2 at world points (..., 3), float64 (the q multiplier): the tile
        looked up as kernels/noise.h does, trilinear in the padded tile after the wrap."""
        from .reference import sample_grid
        n = self.tile.shape[0]
        if getattr(self, "_padded", None) is None:
            self._padded = padded_tile(self.tile).astype(np.float64)
        u = np.einsum("...j,kj->...k", world, self.noise_to_tile[:, :3]) + self.noise_to_tile[:, 3]
        noise = sample_grid(self._padded, np.mod(u, n))
        return 1.0 / (1.0 + self.amplitude * noise) ** 2

    def sums_at(self, world: np.ndarray) -> dict:
        """The channels (module doc) at world points (..., 3), float64, summed over every
        particle: the definition, for tests and the NumPy twins (points times particles in
        work). {"density": ..., "temperature": ...} (the latter where particles carry it)."""
        x = np.asarray(world, np.float64)
        flat = x.reshape(-1, 3)
        g = self.noise_factor(flat)
        p = self.particles.astype(np.float64)
        hot = self.temperature is not None
        rho, heat, cover = (np.zeros(len(flat)) for _ in range(3))
        chunk = max(1, MAX_CHUNK // max(len(p), 1))
        for a in range(0, len(flat), chunk):
            d2 = ((flat[a:a + chunk, None, :] - p[None, :, :3]) ** 2).sum(-1)
            f = falloff(d2 / p[:, 3] ** 2 * g[a:a + chunk, None])
            rho[a:a + chunk] = f @ p[:, 4]
            if hot:
                heat[a:a + chunk] = f @ self.temperature.astype(np.float64)
                cover[a:a + chunk] = f.sum(-1)
        out = {"density": rho.reshape(x.shape[:-1])}
        if hot:
            out["temperature"] = (heat / np.maximum(cover, 1.0)).reshape(x.shape[:-1])
        return out

    def density_at(self, world: np.ndarray) -> np.ndarray:
        """The density at world points (..., 3), float64 (sums_at's)."""
        return self.sums_at(world)["density"]

    def field(self, world_to_index: np.ndarray):
        """The particles binned for raytrace (render/particle_field.py, ParticleField)."""
        from .particle_field import bin_particles
        return bin_particles(self, world_to_index)

    def to_arrays(self, world_to_index: np.ndarray) -> dict:
        """{channel: (nz, ny, nx) float32} at the voxel centres, in float64 then rounded.
        Loops over particles in Python (each over its own support box): a test oracle,
        seconds for tens of thousands of particles."""
        lin, off = split_affine(world_to_index)
        i2w = np.linalg.inv(lin)
        nz, ny, nx = self.shape
        rho, heat, cover = (np.zeros(self.shape) for _ in range(3))
        lo, hi = self.voxel_ranges(world_to_index)
        ix, iy, iz = np.arange(nx), np.arange(ny), np.arange(nz)

        def world_of(kz, jy, ix_):
            idx = np.stack(np.broadcast_arrays(ix_[None, None, :], jy[None, :, None],
                                               kz[:, None, None]), axis=-1).astype(np.float64)
            return np.einsum("...j,kj->...k", idx - off, i2w)

        live = np.flatnonzero(np.all(hi >= lo, axis=1))
        if live.size:
            # noise factor per voxel, a z-slab at a time to bound memory
            g = np.empty(self.shape)
            for k0 in range(0, nz, 8):
                g[k0:k0 + 8] = self.noise_factor(world_of(iz[k0:k0 + 8], iy, ix))
        for i in live:
            (x0, y0, z0), (x1, y1, z1) = lo[i], hi[i] + 1
            pos = world_of(iz[z0:z1], iy[y0:y1], ix[x0:x1])
            cx, cy, cz, r, w = self.particles[i].astype(np.float64)
            d2 = (pos[..., 0] - cx) ** 2 + (pos[..., 1] - cy) ** 2 + (pos[..., 2] - cz) ** 2
            f = falloff(d2 / (r * r) * g[z0:z1, y0:y1, x0:x1])
            rho[z0:z1, y0:y1, x0:x1] += w * f
            if self.temperature is not None:
                heat[z0:z1, y0:y1, x0:x1] += float(self.temperature[i]) * f
                cover[z0:z1, y0:y1, x0:x1] += f
        out = {"density": rho.astype(np.float32)}
        if self.temperature is not None:
            out["temperature"] = (heat / np.maximum(cover, 1.0)).astype(np.float32)
        return out

    def upload(self, gpu, world_to_index, out, offsets, occupancy=None, state=None):
        """Splat on the device (render/splat.py, splat)."""
        from .splat import splat
        splat(gpu, self, world_to_index, out, offsets, occupancy, state)
