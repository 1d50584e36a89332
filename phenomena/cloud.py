"""Clouds as metaball particles (the paper's section 3.1 and figure 6).

A cloud is a set of particles, (N, 5) float32 columns x, y, z, radius, weight (world
units; weight = peak density), each a soft sphere whose radius is perturbed by 3D noise.
The density they make (``skyfire.render.metaballs``)::

    rho(x) = sum_i w_i * F(|x - c_i|^2 / (r_i * (1 + a * n(x)))^2),  F(q) = (1 - q)^3 on q < 1

so F is 1 at a centre and reaches 0 at the noisy radius with zero slope (C2), and
overlapping particles add. a = ``noise_amplitude``; n(x) in [-1, 1] is one fBm noise field
for the whole cloud (below), so every particle reaches at most r_i * (1 + a): its support.
Scaling the radius (not the density) displaces each particle's edge by a * r_i * n: big
particles get big lumps and small ones small lumps, and together with the hierarchical
placement that gives the cauliflower edges of cumulus.

Noise field: a periodic fBm tile (:func:`skyfire.phenomena.noise.fbm_tile`, 2**octaves
tile cells per coarse lattice cell) looked up in the cloud's own frame::

    u(x, t) = 2**octaves * noise_frequency * M (x - bbox_min - (wind + noise_speed) t) + u0

with M a random rotation and u0 a random offset (both from the seed). Evaluating one field
in world space, rather than a noise per particle, keeps the cost one lookup per voxel (a
per-particle lookup would cost one per voxel *and* particle: 75,290 particles overlap many
times) and makes the edges of overlapping particles move together. Repetition of the
tile is hidden by the rotation (the tile's period lattice is oblique to the box and the
grid) and by the frequency being a free real number, not a divisor of the box. With the
default frequency (one coarse cell per largest radius) a 64^3, 4-octave tile repeats every
4 largest radii: 0.8 world units in the default box, two to three periods across the
default cumulus, along oblique directions and under the particles' own structure;
``noise_size = 128`` doubles the period.

Animation (frame = pure function of the parameters and time t in seconds): particles drift
by ``wind * t`` (world units per second), radii scale by ``exp(growth * t)``, and the noise
pattern moves through the cloud at ``noise_speed`` (world units per second; a number means
rising, (0, s, 0)), so edges boil while the cloud drifts. The volume's box drifts with the
wind, so the cloud stays inside its grid.

Placements (``placement``), each seeded and reproducible, looked up in :data:`PLACEMENTS`:
"cumulus" (hierarchical heap with a flat base), "mesh" (a closed mesh filled with large
particles, smaller levels grown on their surfaces), "file" (an explicit particle array). Generated particles keep their support inside the box and come
in Z order (:func:`morton_order`), which the splat is fastest on; a file's particles are
used in the file's order.
"""
from __future__ import annotations

import warnings
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Callable

import numpy as np

from .data import Metaballs, grid_cells, vec3
from .noise import fbm_tile

DEFAULT_COUNT = 75290  # the paper's figure 6 cloud
DEFAULT_RESOLUTION = 128
MESH_VOXELS = 96  # cells along the longest axis of the mesh's depth map

# name -> function(cloud, rng) -> (N, 5) float64 particles at time 0
PLACEMENTS: dict[str, Callable[["Cloud", np.random.Generator], np.ndarray]] = {}


def placement(name: str):
    """Register a placement method under ``name``."""
    def register(fn):
        PLACEMENTS[name] = fn
        return fn
    return register


@dataclass
class Cloud:
    """Metaball cloud; the field names are the keys of a ``[[volumes]] type = "cloud"`` table.

    placement : "cumulus", "mesh" or "file" (see the module doc).
    count : number of particles; None = 75,290 (generated) or the file's count (for "file"
        it must match when given).
    seed : seeds the placement, the noise tile and the noise frame.
    bbox_min, bbox_max : world corners of the cloud's box (its volume's box at t = 0).
    mesh : path of a closed mesh (any format trimesh reads) for "mesh".
    file : path of a .npy / .npz (N, 5) particle array for "file".
    radius : world radius of the largest particles; None = 0.2 * the smallest box extent.
    levels : particle sizes, radius * radius_ratio**l for l < levels ("cumulus", "mesh").
    radius_ratio : radius of one level over the one before, in (0, 1).
    weight : peak density of each generated particle (>= 0).
    noise_octaves, noise_size : fBm octaves and tile cells per side (power of two).
    noise_frequency : coarse noise cells per world unit; None = 1 / the largest radius
        ("file": 1 / its largest radius).
    noise_amplitude : a in [0, 1), relative radius change at noise +-1.
    wind : world units per second, 3 numbers. noise_speed : world units per second, a
        number (rising) or 3 numbers. growth : radius growth rate per second.

    "file" uses none of radius, levels, radius_ratio, weight (the file has them). The box
    is axis-aligned. Tile and particles are made once per Cloud: keep one Cloud for all
    frames of an animation.
    """

    placement: str = "cumulus"
    count: int | None = None
    seed: int = 1
    bbox_min: tuple = (-1.0, 0.0, -1.0)
    bbox_max: tuple = (1.0, 1.0, 1.0)
    mesh: str | None = None
    file: str | None = None
    radius: float | None = None
    levels: int = 5
    radius_ratio: float = 0.5
    weight: float = 1.0
    noise_octaves: int = 4
    noise_size: int = 64
    noise_frequency: float | None = None
    noise_amplitude: float = 0.35
    wind: tuple = (0.0, 0.0, 0.0)
    noise_speed: float | tuple = 0.0
    growth: float = 0.0

    def __post_init__(self):
        if self.placement not in PLACEMENTS:
            raise ValueError(f"cloud 'placement' must be one of {sorted(PLACEMENTS)}, got {self.placement!r}")
        self.bbox_min, self.bbox_max = vec3(self.bbox_min, "bbox_min"), vec3(self.bbox_max, "bbox_max")
        if np.any(self.bbox_max <= self.bbox_min):
            raise ValueError(f"cloud box has zero or negative size: bbox_min {self.bbox_min.tolist()}, "
                             f"bbox_max {self.bbox_max.tolist()}")
        if int(self.seed) != self.seed or self.seed < 0:
            raise ValueError(f"cloud 'seed' must be an integer >= 0, got {self.seed!r}")
        if self.count is not None and (int(self.count) != self.count or self.count < 1):
            raise ValueError(f"cloud 'count' must be a positive integer, got {self.count!r}")
        if int(self.levels) != self.levels or self.levels < 1:
            raise ValueError(f"cloud 'levels' must be a positive integer, got {self.levels!r}")
        if not 0.0 < self.radius_ratio < 1.0:
            raise ValueError(f"cloud 'radius_ratio' must be in (0, 1), got {self.radius_ratio}")
        for name in ("radius", "noise_frequency"):
            v = getattr(self, name)
            if v is not None and not (np.isfinite(v) and v > 0):
                raise ValueError(f"cloud '{name}' must be a number > 0, got {v!r}")
        if not (np.isfinite(self.weight) and self.weight >= 0):
            raise ValueError(f"cloud 'weight' must be a number >= 0, got {self.weight!r}")
        if not 0.0 <= self.noise_amplitude < 1.0:
            raise ValueError(f"cloud 'noise_amplitude' must be in [0, 1), got {self.noise_amplitude}")
        if not np.isfinite(self.growth):
            raise ValueError(f"cloud 'growth' must be a finite number, got {self.growth!r}")
        self.wind = vec3(self.wind, "wind")
        speed = self.noise_speed
        self.noise_speed = vec3((0.0, speed, 0.0) if np.isscalar(speed) else speed, "noise_speed")
        for key in ("mesh", "file"):
            if (getattr(self, key) is not None) != (self.placement == key):
                raise ValueError(f"cloud '{key}' is given exactly when placement = {key!r} "
                                 f"(placement {self.placement!r}, {key} {getattr(self, key)!r})")
        # validates octaves and size now, not at the first frame
        self._tile = fbm_tile([self.seed, 1], self.noise_size, self.noise_octaves)
        self._tile.flags.writeable = False  # one tile for every frame: renderers may keep what they made of it
        self._base = None
        self._still = None  # base_particles' centres (float64), radius and weight (float32): _columns

    @classmethod
    def keys(cls) -> tuple[str, ...]:
        """The config keys a Cloud takes."""
        return tuple(f.name for f in fields(cls))

    # -- sizes --------------------------------------------------------------------------
    @property
    def largest_radius(self) -> float:
        if self.radius is not None:
            return float(self.radius)
        return 0.2 * float(np.min(self.bbox_max - self.bbox_min))

    def level_radii(self) -> np.ndarray:
        """(levels,) float64 world radii, largest first."""
        return self.largest_radius * self.radius_ratio ** np.arange(self.levels)

    @property
    def support_scale(self) -> float:
        """Largest radius reached by a particle, as a multiple of its radius: 1 + a."""
        return 1.0 + self.noise_amplitude

    def fitted_mesh(self) -> "trimesh.Trimesh":
        """The "mesh" placement's closed mesh in world units: scaled uniformly and centred
        into the box less :func:`mesh_margin` (how far its particles reach beyond it)."""
        import trimesh

        if self.placement != "mesh":
            raise ValueError(f"cloud 'mesh' is only used by placement 'mesh', not {self.placement!r}")
        mesh = load_closed_mesh(self.mesh)
        margin = mesh_margin(self)
        lo, hi = self.bbox_min + margin, self.bbox_max - margin
        if np.any(hi <= lo):
            raise ValueError(f"cloud box {self.bbox_min.tolist()} - {self.bbox_max.tolist()} is smaller than "
                             f"twice the reach of its particles beyond the mesh ({margin:g})")
        vmin, vmax = mesh.bounds
        scale = np.min((hi - lo) / np.maximum(vmax - vmin, 1e-300))
        v = (mesh.vertices - 0.5 * (vmin + vmax)) * scale + 0.5 * (lo + hi)
        return trimesh.Trimesh(v, mesh.faces, process=False)

    # -- data ---------------------------------------------------------------------------
    def base_particles(self) -> np.ndarray:
        """(N, 5) float64 particles at t = 0 (computed once per Cloud)."""
        if self._base is None:
            p = PLACEMENTS[self.placement](self, np.random.default_rng([self.seed, 0]))
            self._base = np.ascontiguousarray(p, np.float64)
        return self._base

    def particles(self, time: float = 0.0) -> np.ndarray:
        """(N, 5) float32 x, y, z, radius, weight at ``time`` seconds."""
        return np.column_stack(self._columns(time))

    def _columns(self, time: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(N, 3) centres, (N,) radius, (N,) weight, float32 (each rounded from float64) at
        ``time``: only what moves is computed per frame; a radius that does not grow and the
        weights are rounded once and shared, read-only, by every frame."""
        base = self.base_particles()
        if self._still is None:
            still = [np.ascontiguousarray(base[:, :3])] + [np.ascontiguousarray(base[:, k], np.float32) for k in (3, 4)]
            for a in still:
                a.flags.writeable = False
            self._still = tuple(still)
        centres64, radius, weight = self._still
        centres = np.empty(centres64.shape, np.float32)
        np.add(centres64, self.wind * time, out=centres, casting="same_kind")  # added in float64, then rounded
        factor = np.exp(self.growth * time)
        return centres, radius if factor == 1.0 else (base[:, 3] * factor).astype(np.float32), weight

    def noise_tile(self) -> np.ndarray:
        """(n, n, n) float32 periodic fBm tile in [-1, 1], n = noise_size."""
        return self._tile

    def noise_to_tile(self, time: float = 0.0) -> np.ndarray:
        """(3, 4) float64 affine: world point -> tile cells at ``time`` (see module doc)."""
        rng = np.random.default_rng([self.seed, 2])
        q, r = np.linalg.qr(rng.normal(size=(3, 3)))
        rot = q * np.sign(np.diag(r))
        if np.linalg.det(rot) < 0:
            rot[:, 0] = -rot[:, 0]
        u0 = rng.uniform(0.0, self.noise_size, 3)
        freq = self.noise_frequency
        if freq is None:
            freq = 1.0 / float(self.base_particles()[:, 3].max() if self.placement == "file"
                               else self.largest_radius)
        lin = 2.0 ** self.noise_octaves * freq * rot
        origin = self.bbox_min + (self.wind + self.noise_speed) * time
        return np.hstack([lin, (u0 - lin @ origin)[:, None]])

    def grid_shape(self, resolution=DEFAULT_RESOLUTION) -> tuple[int, int, int]:
        """(nz, ny, nx) from ``resolution``: [nx, ny, nz] voxel counts, or one count for the
        longest box axis (the others in proportion, near-cubic voxels)."""
        r = grid_cells(resolution, "cloud")
        ext = self.bbox_max - self.bbox_min
        dims = (np.maximum(np.rint(r[0] * ext / ext.max()), 1) if r.size == 1 else r).astype(int)
        return int(dims[2]), int(dims[1]), int(dims[0])

    def metaballs(self, time: float = 0.0, resolution=DEFAULT_RESOLUTION) -> Metaballs:
        """The cloud at ``time`` as plain data for the renderer
        (:class:`skyfire.phenomena.data.Metaballs`): its particles (channel "density": each
        one's peak density), the noise, and a grid of :meth:`grid_shape` (resolution)
        voxels over the cloud's box, which drifts with the wind (bbox + wind * time) so the
        cloud stays in its grid. ``skyfire.render.Volume(cloud.metaballs(t), material=...)``
        renders it."""
        centres, radius, weight = self._columns(time)
        shift = self.wind * time
        return Metaballs(centres, radius, {"density": weight}, self._tile, self.noise_to_tile(time),
                         self.noise_amplitude, self.grid_shape(resolution), self.bbox_min + shift,
                         self.bbox_max + shift)


def _split(total: int, weights) -> np.ndarray:
    """Non-negative integers proportional to ``weights`` summing exactly to ``total``
    (largest remainders)."""
    w = np.asarray(weights, np.float64)
    share = total * w / w.sum()
    n = np.floor(share).astype(np.int64)
    n[np.argsort(-(share - n), kind="stable")[:total - n.sum()]] += 1
    return n


def _unit_vectors(rng: np.random.Generator, m: int) -> np.ndarray:
    v = rng.normal(size=(m, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


MORTON_BITS = 10  # cells per axis 2**10 over the particles' bounds


def _spread_bits(v: np.ndarray) -> np.ndarray:
    """(n,) int64 of MORTON_BITS bits -> the bits 3 places apart (bit k to bit 3k)."""
    out = np.zeros_like(v)
    for k in range(MORTON_BITS):
        out |= ((v >> k) & 1) << (3 * k)
    return out


def morton_order(centres: np.ndarray) -> np.ndarray:
    """(n,) int64 indices that put (n, 3) centres in Z order (Morton code of their cell in a
    2**MORTON_BITS lattice over their bounds, ties by index): particles near each other in
    space are near each other in the array, so the splat reads a brick's particles from a
    few cache lines (docs/pocl-notes.md, section 1). The order is not otherwise meaningful:
    overlapping particles add."""
    lo, hi = centres.min(axis=0), centres.max(axis=0)
    cells = (centres - lo) / np.maximum(hi - lo, 1e-300) * (2 ** MORTON_BITS - 1)
    q = np.rint(cells).astype(np.int64)
    code = _spread_bits(q[:, 0]) | (_spread_bits(q[:, 1]) << 1) | (_spread_bits(q[:, 2]) << 2)
    return np.argsort(code, kind="stable")


def _pack(centres: np.ndarray, radii: np.ndarray, weight: float) -> np.ndarray:
    """Generated particles as (N, 5) rows, in morton_order."""
    p = np.column_stack([centres, radii, np.full(len(radii), weight)])
    return p[morton_order(centres)] if len(p) else p


# -- cumulus ------------------------------------------------------------------------------
BURIED = 0.5              # a child centre deeper than this fraction of an earlier radius is hidden
CHILD_DEPTH = (0.6, 1.0)  # child centre distance from its parent's centre, in parent radii
UPWARD = 0.5              # fraction of children flipped to the upper hemisphere (cumulus grow up)
BASE_CUT = 0.2            # the heap grows this fraction of the box height below its floor
MAX_ROUNDS = 64           # sampling rounds per level before giving up on the preferred sites


def _children(parents: np.ndarray, n: int, parent_radius: float, earlier: list, rng: np.random.Generator,
              upward: float, allowed: Callable[[np.ndarray], np.ndarray]) -> np.ndarray:
    """(<= n, 3) centres on the surfaces of random ``parents`` (between CHILD_DEPTH parent
    radii from a parent's centre, a fraction ``upward`` of them flipped to the upper
    hemisphere), each kept where ``allowed(centres)`` ((m,) bool; it may move them in
    place) and not buried: no deeper than BURIED radii inside an earlier particle
    (``earlier``: (cKDTree of a level's centres, its radius), most crowded last). Sites
    that are allowed but buried make up the count where the visible ones run out (a crowded
    level); fewer than n only where even those do."""
    kept, spare = [], []
    need = n
    accept = 0.5  # expected fraction kept; updated from each round
    for _ in range(MAX_ROUNDS):
        m = int(1.2 * need / accept) + 64
        parent = parents[rng.integers(0, len(parents), m)]
        u = _unit_vectors(rng, m)
        up = rng.random(m) < upward
        u[up, 1] = np.abs(u[up, 1])
        c = parent + u * (parent_radius * rng.uniform(*CHILD_DEPTH, m))[:, None]
        ok = allowed(c)
        visible = ok.copy()
        for tree, r in reversed(earlier):  # the most crowded level first: fewer queries after
            d, _ = tree.query(c[visible], distance_upper_bound=BURIED * r, workers=-1)
            visible[np.flatnonzero(visible)[np.isfinite(d)]] = False
        kept.append(c[visible])
        spare.append(c[ok & ~visible])
        accept = max(visible.mean(), 0.05)
        need -= len(kept[-1])
        if need <= 0:
            break
    c = np.vstack(kept)
    if len(c) < n:  # crowded: fill with hidden ones rather than miss the count
        c = np.vstack([c, np.vstack(spare)])
    return c[:n]


@placement("cumulus")
def _cumulus(cloud: Cloud, rng: np.random.Generator) -> np.ndarray:
    """A flat-based heap grown hierarchically.

    Level 0: a few particles of the largest radius, half on the floor across the dome's
    footprint, half uniform in a half-ellipsoid dome. Level l: particles of radius
    radius * ratio**l on the surfaces of random level l-1 particles (between 0.6 and 1
    parent radii out, three quarters pointing up), not buried deeper than half a radius
    inside any earlier particle. Counts per level grow as ratio**-3 (each level has the
    same total particle volume, spread over ever thinner shells: small particles crowd the
    surface). The heap grows on a floor BASE_CUT of the box height below bbox_min.y; then
    every particle whose support crosses bbox_min.y is lifted to rest on it, so the bottom
    slice of the heap, particles of every size, lines one plane: the flat base. The dome
    is shrunk by the farthest a descendant can reach, so every support stays in the box.
    """
    from scipy.spatial import cKDTree  # scipy imports slowly: only when a heap is grown

    count = DEFAULT_COUNT if cloud.count is None else int(cloud.count)
    radii = cloud.level_radii()
    k = cloud.support_scale
    if count < cloud.levels:
        raise ValueError(f"cumulus 'count' ({count}) must be at least 'levels' ({cloud.levels})")
    counts = 1 + _split(count - cloud.levels, cloud.radius_ratio ** (-3.0 * np.arange(cloud.levels)))
    lo, hi = cloud.bbox_min, cloud.bbox_max
    reach = CHILD_DEPTH[1] * radii[:-1].sum() + k * radii[-1]  # descendant support beyond a level-0 centre
    floor = lo[1]
    grow_floor = floor - BASE_CUT * (hi[1] - lo[1])
    base_y = grow_floor + k * radii[0]
    centre = 0.5 * (lo + hi)
    semi = np.array([0.5 * (hi[0] - lo[0]) - reach, hi[1] - reach - base_y, 0.5 * (hi[2] - lo[2]) - reach])
    if np.any(semi <= 0) or hi[1] - lo[1] < 2 * k * radii[0]:
        raise ValueError(f"cumulus 'radius' {radii[0]:g} is too large for the box {lo.tolist()} - {hi.tolist()}: "
                         f"descendants reach {reach:g} beyond a level-0 centre, and a particle on the floor "
                         f"needs a height of {2 * k * radii[0]:g}")
    # level 0: half on the growth floor, uniform in the dome's footprint; the rest uniform
    # in the half-ellipsoid (a unit half-ball by rejection, then scaled)
    pts = np.zeros((0, 3))
    while len(pts) < counts[0]:
        v = rng.uniform(-1.0, 1.0, (4 * counts[0], 3))
        v[:, 1] = np.abs(v[:, 1])
        pts = np.vstack([pts, v[np.einsum("ij,ij->i", v, v) <= 1.0]])
    pts = pts[:counts[0]]
    pts[: counts[0] // 2, 1] = 0.0
    level = centre * [1, 0, 1] + [0, base_y, 0] + semi * pts
    levels = [level]
    trees = [cKDTree(level)]
    for l in range(1, cloud.levels):
        def lift(c, lowest=grow_floor + k * radii[l]):  # none sinks through the floor
            c[:, 1] = np.maximum(c[:, 1], lowest)
            return np.ones(len(c), bool)
        level = _children(levels[-1], int(counts[l]), radii[l - 1], list(zip(trees, radii[:l])), rng, UPWARD, lift)
        levels.append(level)
        trees.append(cKDTree(level))
    radius = np.concatenate([np.full(n, r) for n, r in zip(counts, radii)])
    centres = np.vstack(levels)
    centres[:, 1] = np.maximum(centres[:, 1], floor + k * radius)  # the cut: a flat base
    return _pack(centres, radius, cloud.weight)


# -- mesh ---------------------------------------------------------------------------------
class MeshRays:
    """Crossings of rays parallel to +x with a closed triangle mesh, NumPy only (trimesh's
    ``contains`` needs the optional rtree).

    Watertight: each edge's side test is computed from its two vertices in index order,
    so both triangles of an edge get the same number (with opposite signs), and exact zeros
    are broken as a fixed tiny shift of the ray would break them; a ray through an edge or
    a vertex therefore crosses a closed surface consistently. Triangles are binned into a
    (y, z) cell grid so a ray tests only the triangles of its cell.
    """

    def __init__(self, vertices: np.ndarray, faces: np.ndarray):
        v = np.asarray(vertices, np.float64)
        f = np.asarray(faces, np.int64)
        self.x = v[f, 0]  # (F, 3) x of the corners
        # edge k is the one opposite corner k: corners (k+1, k+2)
        ia, ib = f[:, [1, 2, 0]], f[:, [2, 0, 1]]
        self.sign = np.where(ia < ib, 1.0, -1.0)  # (F, 3) canonical -> triangle orientation
        lo, hi = np.minimum(ia, ib), np.maximum(ia, ib)
        self.a = v[lo][..., 1:]          # (F, 3, 2) canonical edge start (y, z)
        self.d = v[hi][..., 1:] - self.a  # (F, 3, 2) canonical edge vector
        self.tie = np.where(self.d[..., 1] != 0, -np.sign(self.d[..., 1]), np.sign(self.d[..., 0]))
        yz = v[:, 1:]
        tri = yz[f]
        g = int(np.clip(2 * np.sqrt(len(f)), 1, 1024))
        self.g, self.lo = g, yz.min(axis=0)
        self.scale = g / np.maximum(np.ptp(yz, axis=0), 1e-300)
        c0, c1 = self._cell(tri.min(axis=1)), self._cell(tri.max(axis=1))
        span = c1 - c0 + 1
        n = span.prod(axis=1)
        tid = np.repeat(np.arange(len(f)), n)
        k = np.arange(tid.size) - np.repeat(np.cumsum(n) - n, n)
        key = (c0[tid, 1] + k // span[tid, 0]) * g + c0[tid, 0] + k % span[tid, 0]
        self.tri = tid[np.argsort(key, kind="stable")]
        self.start = np.concatenate([[0], np.cumsum(np.bincount(key, minlength=g * g))])

    def _cell(self, yz):
        return np.clip(((yz - self.lo) * self.scale).astype(np.int64), 0, self.g - 1)

    def crossings(self, rays: np.ndarray):
        """rays : (R, 2) (y, z) points. Returns (ray index (C,), crossing x (C,))."""
        c = self._cell(rays)
        key = c[:, 1] * self.g + c[:, 0]
        n = self.start[key + 1] - self.start[key]
        rid = np.repeat(np.arange(len(rays)), n)
        t = self.tri[np.repeat(self.start[key], n) + np.arange(rid.size) - np.repeat(np.cumsum(n) - n, n)]
        p = rays[rid][:, None, :]
        a, d = self.a[t], self.d[t]
        e = d[..., 0] * (p[..., 1] - a[..., 1]) - d[..., 1] * (p[..., 0] - a[..., 0])
        e = np.where(e == 0, self.tie[t] * np.finfo(np.float64).tiny, e) * self.sign[t]
        hit = np.all(e > 0, axis=1) | np.all(e < 0, axis=1)
        e, t = e[hit], t[hit]
        # barycentric weights are the edge values: x on the triangle's plane at the ray
        return rid[hit], np.einsum("ij,ij->i", e, self.x[t]) / e.sum(axis=1)

    def contains(self, points: np.ndarray) -> np.ndarray:
        """(P,) bool: points (P, 3) inside the mesh (odd number of crossings beyond them)."""
        rid, x = self.crossings(points[:, 1:])
        beyond = x > points[rid, 0]
        return np.bincount(rid[beyond], minlength=len(points)) % 2 == 1

    def inside_grid(self, origin: np.ndarray, h: float, shape) -> np.ndarray:
        """(nz, ny, nx) bool: voxel centres origin + (i + 0.5) h inside, one ray per x row."""
        nz, ny, nx = shape
        zz, yy = np.meshgrid(origin[2] + (np.arange(nz) + 0.5) * h, origin[1] + (np.arange(ny) + 0.5) * h,
                             indexing="ij")
        rid, x = self.crossings(np.column_stack([yy.ravel(), zz.ravel()]))
        # a crossing flips inside/outside for every centre beyond it
        first = np.clip(np.ceil((x - origin[0]) / h - 0.5), 0, nx).astype(np.int64)
        flips = np.zeros((nz * ny, nx + 1), np.int64)
        np.add.at(flips, (rid, first), 1)
        return (np.cumsum(flips[:, :nx], axis=1) % 2 == 1).reshape(shape)


def load_closed_mesh(path) -> "trimesh.Trimesh":
    """A watertight trimesh from ``path``. A mesh with holes is repaired with trimesh's
    ``fill_holes`` (a warning names the file) or rejected (ValueError naming the file).
    Errors are ValueErrors starting with the key, "cloud 'mesh' ..."."""
    import trimesh

    path = Path(path)
    if not path.is_file():
        raise ValueError(f"cloud 'mesh' no such file: {path}")
    try:
        mesh = trimesh.load(path, force="mesh")
    except Exception as exc:  # trimesh raises many kinds for unreadable files
        raise ValueError(f"cloud 'mesh' {path}: trimesh cannot read it ({exc})") from exc
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise ValueError(f"cloud 'mesh' {path}: no triangles in it")
    if not mesh.is_watertight:
        before = len(mesh.faces)
        trimesh.repair.fill_holes(mesh)
        if not mesh.is_watertight:
            raise ValueError(f"cloud 'mesh' {path} is not watertight (open edges) and trimesh.repair.fill_holes "
                             f"could not close it; a cloud needs a closed surface to fill")
        warnings.warn(f"cloud 'mesh' {path} was not watertight; repaired with trimesh.repair.fill_holes "
                      f"({len(mesh.faces) - before} faces added)", stacklevel=2)
    return mesh


# the mesh placement (see _mesh)
FILL_SPACING = 1.0  # one fill particle per cubic cell of this many of its radii
FILL_DEPTH = 1.0    # fill centres at least this many of their radii inside the mesh
SKIN = 1.0          # child centres at most this many parent radii inside the mesh


def mesh_margin(cloud: Cloud) -> float:
    """How far (world units) the "mesh" placement's supports reach beyond its mesh: a fill
    particle's support less FILL_DEPTH radii, or a child's whole support (its centre is
    inside), the largest of them."""
    radii, k = cloud.level_radii(), cloud.support_scale
    return max((k - FILL_DEPTH) * radii[0], k * radii[min(1, len(radii) - 1)])


class DepthMap:
    """Signed distance to a closed mesh on a voxel grid (positive inside), from the
    inside/outside grid (MeshRays.inside_grid) and scipy's Euclidean distance transform:
    accurate to about half a voxel, trilinear between voxel centres."""

    def __init__(self, rays: "MeshRays", vmin: np.ndarray, vmax: np.ndarray, voxels: int = MESH_VOXELS):
        from scipy.ndimage import distance_transform_edt

        self.h = float(np.max(vmax - vmin)) / voxels
        self.origin = vmin - 2 * self.h
        self.shape = tuple(int(s) for s in (np.ceil((vmax - vmin) / self.h).astype(int) + 4)[::-1])
        self.inside = rays.inside_grid(self.origin, self.h, self.shape)
        self.depth = ((distance_transform_edt(self.inside) - distance_transform_edt(~self.inside))
                      * self.h).astype(np.float64)
        # the surface lies between an inside and an outside centre: half a voxel off each
        self.depth -= np.sign(self.depth) * 0.5 * self.h

    def centres(self, cells: np.ndarray) -> np.ndarray:
        """(n, 3) world centres of the voxels with flat indices ``cells``."""
        zyx = np.column_stack(np.unravel_index(cells, self.shape))
        return self.origin + (zyx[:, ::-1] + 0.5) * self.h

    def __call__(self, points: np.ndarray) -> np.ndarray:
        """(n,) signed depth at (n, 3) world points (outside the grid: its edge values)."""
        from scipy.ndimage import map_coordinates

        ijk = ((points - self.origin) / self.h - 0.5)[:, ::-1].T
        return map_coordinates(self.depth, ijk, order=1, mode="nearest")


def _fill(depth: DepthMap, deep: float, spacing: float, earlier: list, rng: np.random.Generator) -> np.ndarray:
    """(n, 3) centres of a level where it fits (``deep`` inside the mesh) and no earlier
    particle's descendants reach (earlier: (cKDTree of a level's centres, how far its
    descendants of this level may lie from them) per level): one random point per cubic
    cell of ``spacing`` world units holding such voxels (a jittered grid: even cover, no
    lattice)."""
    cells = np.flatnonzero(depth.depth.ravel() >= deep)
    c = depth.centres(cells) + (rng.random((len(cells), 3)) - 0.5) * depth.h
    free = np.ones(len(c), bool)
    for tree, reach in earlier:
        d, _ = tree.query(c[free], distance_upper_bound=reach, workers=-1)
        free[np.flatnonzero(free)[np.isfinite(d)]] = False
    c = c[free]
    c = c[depth(c) >= deep]
    cell = np.floor((c - depth.origin) / spacing).astype(np.int64)
    cells = cell.max(axis=0, initial=0) + 1
    key = (cell[:, 2] * cells[1] + cell[:, 1]) * cells[0] + cell[:, 0]
    pick = rng.permutation(len(c))  # a random voxel of each cell, not its first
    _, first = np.unique(key[pick], return_index=True)
    return c[np.sort(pick[first])]


@placement("mesh")
def _mesh(cloud: Cloud, rng: np.random.Generator) -> np.ndarray:
    """Fill a closed mesh the way cumulus grows: large particles inside, then levels of
    smaller ones on their surfaces.

    The mesh is :meth:`Cloud.fitted_mesh`; depths are a :class:`DepthMap` of it
    (MESH_VOXELS cells along its longest axis). Level l (radius r_l = radius *
    radius_ratio**l) is made of
    - fill: particles on a jittered grid of FILL_SPACING radii wherever the level fits
      (centre FILL_DEPTH radii inside the mesh) and no earlier level's descendants can
      reach (CHILD_DEPTH of each generation's radius, then this one's): the largest level
      that fits fills the body, touching the surface from inside, and smaller levels only
      the parts too thin for the bigger ones;
    - children (l >= 1): on the surfaces of random particles of the level before (0.6 to
      1 parent radii from their centres), not buried deeper than half a radius in an
      earlier particle (what :func:`_children` grows for the cumulus too), centre inside
      the mesh (exact crossing parity) but no deeper than SKIN parent radii (inside the
      body they would be hidden), support inside the box.
    So the body's particles are the biggest billows, each level grows smaller bumps on the
    one before (a cauliflower, not a layer of grains: a child grows only where a parent
    is), and the silhouette follows the mesh at the scale of the largest particles,
    poking out by at most :func:`mesh_margin` (which fitted_mesh leaves inside the box).
    Counts: the body's fill first (all but one particle for each smaller level at most),
    then the rest over the smaller levels growing as radius_ratio**-3 like the cumulus;
    a level that cannot place its share (crowded) hands the rest to the next.
    """
    from scipy.spatial import cKDTree

    mesh = cloud.fitted_mesh()
    count = DEFAULT_COUNT if cloud.count is None else int(cloud.count)
    if count < cloud.levels:
        raise ValueError(f"cloud 'count' ({count}) must be at least 'levels' ({cloud.levels})")
    radii, k = cloud.level_radii(), cloud.support_scale
    v = np.asarray(mesh.vertices, np.float64)
    rays = MeshRays(v, np.asarray(mesh.faces, np.int64))
    depth = DepthMap(rays, v.min(axis=0), v.max(axis=0))
    if not depth.inside.any():
        raise ValueError(f"cloud 'mesh' {cloud.mesh} is thinner than its depth map's voxels ({depth.h:g} world units)")
    lo, hi = cloud.bbox_min, cloud.bbox_max
    placed = []  # (centres, cKDTree of them, radius) of each level placed so far
    centres, sizes, want, owed = [], [], None, 0
    for l, r in enumerate(radii):
        # a level-l descendant of a centre of radius r_j lies within CHILD_DEPTH[1] of each
        # generation's radius from it, then within r
        reach = [(tree, CHILD_DEPTH[1] * radii[(radii <= rj) & (radii > r)].sum() + r) for _, tree, rj in placed]
        fill = _fill(depth, FILL_DEPTH * r, FILL_SPACING * r, reach, rng)
        smaller = cloud.levels - 1 - l
        if want is None:  # the largest level that fits: its fill is the body
            if not len(fill):
                continue
            share = min(len(fill), count - smaller)
            want = 1 + _split(count - share - smaller, cloud.radius_ratio ** (-3.0 * np.arange(1, smaller + 1)))
        else:
            share = int(want[l - cloud.levels + len(want)]) + owed
        level = fill[rng.permutation(len(fill))[:share]]
        if placed and share > len(level):
            parents, _, rp = placed[-1]

            def allowed(c, r=r):
                d = depth(c)
                ok = np.all((c - k * r >= lo) & (c + k * r <= hi), axis=1) & (d >= 0.0) & (d <= SKIN * rp)
                ok[ok] = rays.contains(c[ok])
                return ok
            level = np.vstack([level, _children(parents, share - len(level), rp,
                                                [(tree, rj) for _, tree, rj in placed], rng, 0.0, allowed)])
        owed = share - len(level)  # what this level could not place goes to the next
        if len(level):
            placed.append((level, cKDTree(level), r))
            centres.append(level)
            sizes.append(len(level))
    if not placed:
        raise ValueError(f"cloud 'mesh' {cloud.mesh} is too thin for particles of radius {radii[-1]:g} "
                         f"(its depth map's voxels are {depth.h:g} world units)")
    if owed:
        raise ValueError(f"cloud 'mesh' {cloud.mesh}: could not place {owed} particles of radius {radii[-1]:g} "
                         f"on it")
    return _pack(np.vstack(centres), np.repeat([rj for _, _, rj in placed], sizes), cloud.weight)


# -- file ---------------------------------------------------------------------------------
@placement("file")
def _file(cloud: Cloud, rng: np.random.Generator) -> np.ndarray:
    """Particles from a .npy (N, 5) array or a .npz holding one (key "particles", or its
    only array); columns x, y, z, radius, weight in world units."""
    path = Path(cloud.file)
    if not path.is_file():
        raise ValueError(f"cloud 'file' no such file: {path}")
    try:
        data = np.load(path, allow_pickle=False)
    except Exception as exc:
        raise ValueError(f"cloud 'file' {path}: not a NumPy .npy/.npz file ({exc})") from exc
    if isinstance(data, np.lib.npyio.NpzFile):
        with data:
            names = data.files
            if "particles" in names:
                data = data["particles"]
            elif len(names) == 1:
                data = data[names[0]]
            else:
                raise ValueError(f"cloud 'file' {path}: holds {names}; name the array 'particles'")
    p = np.asarray(data)
    if p.ndim != 2 or p.shape[1] != 5 or len(p) == 0:
        raise ValueError(f"cloud 'file' {path}: need an (N, 5) array x, y, z, radius, weight "
                         f"with N >= 1, got shape {p.shape}")
    if not np.issubdtype(p.dtype, np.number):
        raise ValueError(f"cloud 'file' {path}: numbers needed, got dtype {p.dtype}")
    p = p.astype(np.float64)
    if not np.all(np.isfinite(p)):
        raise ValueError(f"cloud 'file' {path}: rows {np.flatnonzero(~np.isfinite(p).all(1))[:5].tolist()} "
                         f"hold NaN or infinity")
    for col, name, bad in ((3, "radius", p[:, 3] <= 0), (4, "weight", p[:, 4] < 0)):
        if bad.any():
            raise ValueError(f"cloud 'file' {path}: {name} must be {'> 0' if col == 3 else '>= 0'}; "
                             f"rows {np.flatnonzero(bad)[:5].tolist()} are not")
    if cloud.count is not None and cloud.count != len(p):
        raise ValueError(f"cloud 'file' {path} holds {len(p)} particles, but 'count' is {cloud.count}")
    return p
