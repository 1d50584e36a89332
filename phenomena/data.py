"""Plain data that phenomena hand to the renderer: NumPy arrays with documented shapes,
dtypes and units, and no behaviour. Nothing here knows the renderer: ``skyfire.render``
turns each kind into named channels on a volume's grid through a provider registered
under the kind's name (``kind``), so data flows one way, phenomena -> scene -> render.

Channel names are the VFX ones (Houdini, Blender, OpenVDB): ``density`` (what absorbs and
scatters: cloud, soot, smoke; dimensionless, it scales the material's sigma_t),
``temperature`` (kelvin), ``emission`` (RGB, what a self-luminous medium emits).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


def vec3(value, name: str, owner: str = "") -> np.ndarray:
    """(3,) float64 from 3 finite numbers; a ValueError naming ``owner``'s key ``name``
    otherwise ("explosion 'centre' must be ...")."""
    try:
        v = np.asarray(value, np.float64).reshape(-1)
    except (TypeError, ValueError):
        v = np.zeros(0)
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        raise ValueError(f"{owner} '{name}' must be 3 finite numbers, got {value!r}".lstrip())
    return v


def grid_cells(resolution, owner: str) -> np.ndarray:
    """(1,) or (3,) float64 voxel counts from ``resolution``: one positive whole number, or
    3 of them [nx, ny, nz]; a ValueError naming ``owner``'s 'resolution' otherwise."""
    try:
        r = np.asarray(resolution, np.float64).reshape(-1)
    except (TypeError, ValueError):
        r = np.zeros(0)
    if r.size not in (1, 3) or not np.all(np.isfinite(r) & (r >= 1) & (r == np.round(r))):
        raise ValueError(f"{owner} 'resolution' must be a positive integer or 3 of them [nx, ny, nz], "
                         f"got {resolution!r}")
    return r


def _box(bbox_min, bbox_max) -> tuple[np.ndarray, np.ndarray]:
    lo, hi = (np.asarray(b, np.float64).reshape(-1) for b in (bbox_min, bbox_max))
    if lo.shape != (3,) or hi.shape != (3,) or not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
        raise ValueError(f"a box needs 3 finite numbers per corner, got {bbox_min!r}, {bbox_max!r}")
    if np.any(hi <= lo):
        raise ValueError(f"box has zero or negative size: bbox_min {lo.tolist()}, bbox_max {hi.tolist()}")
    return lo, hi


def _per_item(name: str, values, n: int, width: int | None = None) -> np.ndarray:
    with np.errstate(over="ignore"):  # a magnitude beyond float32's becomes infinity: reported below
        a = np.ascontiguousarray(values, np.float32)
    want = (n,) if width is None else (n, width)
    if a.shape != want:
        raise ValueError(f"'{name}' must have shape {want}, got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"'{name}' holds NaN, infinity or a magnitude beyond float32's (3.4e38)")
    return a


@dataclass(frozen=True)
class Metaballs:
    """Soft spherical particles splatted into a volume's channels (clouds, fire).

    centres : (N, 3) float32, world units. radius : (N,) float32 > 0, world units.
    channels : {name: (N,) float32} each particle's value of each channel: ``density`` is
        the particle's peak density (particles add), ``temperature`` its kelvin (the
        renderer averages overlapping particles, weighted by their falloff).
    noise_tile : (n, n, n) float32 periodic noise in [-1, 1], n a power of two.
    noise_to_tile : (3, 4) float64 affine, world point -> tile cells.
    noise_amplitude : a in [0, 1): each radius is scaled by 1 + a * noise(x).
    shape : (nz, ny, nx) cells of the grid the channels are built on.
    bbox_min, bbox_max : (3,) float64 world corners of that grid's box.
    """

    centres: np.ndarray
    radius: np.ndarray
    channels: dict
    noise_tile: np.ndarray
    noise_to_tile: np.ndarray
    noise_amplitude: float
    shape: tuple
    bbox_min: np.ndarray
    bbox_max: np.ndarray
    kind = "metaballs"

    def __post_init__(self):
        c = np.ascontiguousarray(self.centres, np.float32)
        if c.ndim != 2 or c.shape[1] != 3:
            raise ValueError(f"'centres' must be (N, 3), got shape {c.shape}")
        n = len(c)
        r = _per_item("radius", self.radius, n)
        if n and r.min() <= 0:
            raise ValueError("'radius' must be > 0")
        channels = {k: _per_item(k, v, n) for k, v in dict(self.channels).items()}
        if not channels:
            raise ValueError("metaballs need at least one channel")
        lo, hi = _box(self.bbox_min, self.bbox_max)
        shape = tuple(int(s) for s in self.shape)
        if len(shape) != 3 or min(shape) < 1:
            raise ValueError(f"'shape' must be 3 positive counts (nz, ny, nx), got {self.shape!r}")
        if not 0.0 <= self.noise_amplitude < 1.0:
            raise ValueError(f"'noise_amplitude' must be in [0, 1), got {self.noise_amplitude}")
        for name, value in (("centres", c), ("radius", r), ("channels", channels), ("bbox_min", lo),
                            ("bbox_max", hi), ("shape", shape),
                            ("noise_to_tile", np.asarray(self.noise_to_tile, np.float64).reshape(3, 4))):
            object.__setattr__(self, name, value)


@dataclass(frozen=True)
class Segments:
    """Line segments drawn as capsules of emission (the paper's cylinder textures: lightning).

    start, end : (N, 3) float32 world units.
    radius : (N,) float32 > 0, world units: the channel's radius (the falloff's width).
    emission : (N, 3) float32 RGB radiant intensity per unit length of channel, W/(sr m):
        the radiance an eye ray collects crossing the channel, integrated over the channel's
        cross-section, so a segment's brightness summed over a pixel does not depend on how
        thin it is or on the grid it is drawn into.
    parent : (N,) int32 index of the segment this one continues or branches from, -1 for a root.
    generation : (N,) int32, 0 for the main channel, 1 for its branches, and so on.
    bbox_min, bbox_max : (3,) float64 world corners of the volume the segments are drawn into.
    """

    start: np.ndarray
    end: np.ndarray
    radius: np.ndarray
    emission: np.ndarray
    parent: np.ndarray
    generation: np.ndarray
    bbox_min: np.ndarray
    bbox_max: np.ndarray
    kind = "segments"

    def __post_init__(self):
        s = np.ascontiguousarray(self.start, np.float32)
        if s.ndim != 2 or s.shape[1] != 3:
            raise ValueError(f"'start' must be (N, 3), got shape {s.shape}")
        n = len(s)
        e = _per_item("end", self.end, n, 3)
        r = _per_item("radius", self.radius, n)
        if n and r.min() <= 0:
            raise ValueError("'radius' must be > 0")
        em = _per_item("emission", self.emission, n, 3)
        if n and em.min() < 0:
            raise ValueError("'emission' must be >= 0")
        parent = np.ascontiguousarray(self.parent, np.int32)
        generation = np.ascontiguousarray(self.generation, np.int32)
        for name, a in (("parent", parent), ("generation", generation)):
            if a.shape != (n,):
                raise ValueError(f"'{name}' must have shape ({n},), got {a.shape}")
        if n and (parent.min() < -1 or parent.max() >= n):
            raise ValueError("'parent' must index a segment or be -1")
        lo, hi = _box(self.bbox_min, self.bbox_max)
        for name, value in (("start", s), ("end", e), ("radius", r), ("emission", em), ("parent", parent),
                            ("generation", generation), ("bbox_min", lo), ("bbox_max", hi)):
            object.__setattr__(self, name, value)


@dataclass(frozen=True)
class Grids:
    """Channels given voxel by voxel (simulation output, a density file).

    channels : {name: (nz, ny, nx) float32}, all of one shape, values at cell centres
        (render/scene.py's grid convention), ``density`` >= 0, ``temperature`` in kelvin.
    bbox_min, bbox_max : (3,) float64 world corners of the grid's box.
    """

    channels: dict = field(default_factory=dict)
    bbox_min: np.ndarray = field(default_factory=lambda: np.zeros(3))
    bbox_max: np.ndarray = field(default_factory=lambda: np.ones(3))
    kind = "grids"

    def __post_init__(self):
        channels = {k: np.ascontiguousarray(v, np.float32) for k, v in dict(self.channels).items()}
        if not channels:
            raise ValueError("grids need at least one channel")
        shapes = {a.shape for a in channels.values()}
        if len(shapes) != 1 or len(next(iter(shapes))) != 3 or min(next(iter(shapes))) < 1:
            raise ValueError(f"channels must be 3D arrays (nz, ny, nx) of one shape, got "
                             f"{ {k: a.shape for k, a in channels.items()} }")
        for k, a in channels.items():
            if not np.all(np.isfinite(a)):
                raise ValueError(f"channel '{k}' holds NaN or infinity")
        lo, hi = _box(self.bbox_min, self.bbox_max)
        for name, value in (("channels", channels), ("bbox_min", lo), ("bbox_max", hi)):
            object.__setattr__(self, name, value)

    @property
    def shape(self) -> tuple:
        return next(iter(self.channels.values())).shape
