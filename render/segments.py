"""Line segments (a lightning bolt's channel, skyfire.phenomena.data.Segments) as a
volume's emission channel: the paper's cylinder textures, all of a bolt's segments built
into one grid (kernels/segments.cl), and the channel provider that builds them.

Emission at a world point x (RGB radiance per world unit)::

    j(x) = sum_i I_i [ K(rho_i; W_i) H(s_i; L_i, W_i) + g C_i(rho_i) H(s_i; L_i, R_g) ]

Segment i runs from a_i along the unit axis e_i for L_i world units; s_i = (x - a_i) . e_i
is how far along it x lies, rho_i how far x is from its line; I_i its RGB radiant intensity
per unit length (W/(sr m)).

- The core: K(rho; W) = 4 / (pi W^2) (1 - rho^2 / W^2)^3 for rho < W, a smooth bump
  (zero with zero slope at W) whose integral over the cross-section is 1; its support
  W_i = 2 w_i, w_i = max(r_i, MIN_WIDTH_VOXELS * the grid's largest voxel side, the
  angle of a pixel times the segment's distance from the eye): a channel thinner than a
  voxel or a pixel is drawn a voxel or a pixel wide, with the same energy, so it neither
  vanishes nor flickers between voxels or between pixels (at 2 voxels of support a
  segment's sum over the voxel centres is within 0.6 % of its integral, whatever its
  position and direction; so is an image's over its pixels).
- Along the segment: H(s; L, W) = G(s / W) - G((s - L) / W), G the cumulative of the 1D
  bump 35/32 (1 - u^2)^3 on [-1, 1]: the segment convolved with that bump, so that
  integral H ds = L exactly, the segment's ends fade over W, and consecutive segments of
  a channel add to 1 where they meet (G(u) + G(-u) = 1), without the doubled caps of
  capsules.
- The glow (the halo of the channel's light scattered by the air around it, as Dobashi,
  Yamamoto and Nishita 2001 rendered lightning's glow from atmospheric scattering):
  single scattering around a line source gives an emission falling as exp(-rho / R) / rho
  (R the glow's radius, the scattering air's mean free path), here softened over the
  core's width w_i = W_i / 2 (rho replaced by q = sqrt(rho^2 + w_i^2), the distance from
  the line to a point w_i off it, in the exponential as in the 1 / rho: along a ray the
  glow's line integral then has no square root left, kernels/segments.h) and tapered to 0
  at R_g = GLOW_REACH R: C_i(rho) = c_i exp(-q / R) / q (1 - rho^2 / R_g^2)^2, c_i making
  its integral over the cross-section 1 (quadrature); g = glow_strength, the glow's power
  over the channel's. It lives in the same emission channel, so cloud in front of it
  dims it like the channel itself. Being smooth at the scale R, it is drawn around chords
  of consecutive segments of a channel (each about GLOW_CHORD R long, carrying their
  power, sum I_i L_i; bent from its segments by a small part of R at the bolt's
  jaggedness) rather than around every segment: a glow's support is hundreds of times a
  core's, and a chord's costs about what one short segment's does.

So a segment emits 4 pi I_i L_i (1 + g) watts in the grid, at every resolution (the
grid's sum of j times the voxel's volume is (1 + g) sum_i I_i L_i up to the sampling
error above); an eye ray crossing the channel collects I_i per unit length of channel in
its pixel's footprint. Drawn blend = "add" (eq. 12): it emits and neither absorbs nor
scatters.

``raytrace`` samples the same j(x) at any point from the segments binned on the host
(SegmentField), as it does metaball particles: the segments themselves, not the grid.

A bolt (is_bolt) needs no grid at all: ``zbuffer`` draws it straight
into the image (SegmentImage, kernels/segments.cl segments_image), each pixel the integral
of the same j(x) along its eye ray, so its cost follows the pixels near the channels and
glows rather than a grid or the image. With clouds, over their image composited without
the bolt, each node of the integral times the transmittance from the eye to it
(image_bolts; docs/lightning.md, "Bolts over clouds").
"""
from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from .metaballs import split_affine, voxel_sizes
from .particle_field import BinnedField
from .scene import ChannelProvider, provider

DEFAULT_RESOLUTION = 256  # voxels along the longest side of the box
MIN_WIDTH_VOXELS = 1.0    # the core's width is at least this many voxels (its support twice that)
GLOW_REACH = 2.5          # the glow is cut at this many glow radii (there exp(-2.5) / 2.5: 3 % of its value at R)
GLOW_CHORD = 3.0          # the glow's chords are about this many glow radii long
LUMINANCE = np.array([0.2126, 0.7152, 0.0722])  # Rec. 709, linear: the glow's tint keeps the glow's luminance
GLOW_QUADRATURE = 512     # points of the glow's normalising integral (relative error < 1e-6)
RECORD = 16               # floats per segment record (kernels/segments.h)
MAX_CHUNK = 2**21         # points times segments of one block of the NumPy definition


def ramp(u):
    """G(u): the cumulative of the bump 35/32 (1 - u^2)^3 on [-1, 1]; 0 below, 1 above."""
    u = np.clip(np.asarray(u, np.float64), -1.0, 1.0)
    return 0.5 + 35.0 / 32.0 * u * (1.0 + u * u * (-1.0 + u * u * (0.6 - u * u / 7.0)))


def gauss_legendre(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Gauss-Legendre nodes (ascending) and weights on [-1, 1], (n,) float64 each: Newton's
    method on P_n (its three-term recurrence) from Tricomi's guess. NumPy's leggauss solves an
    n x n eigenproblem instead, by a threaded LAPACK whose threads, beside PoCL's on two busy
    cores, took 5 s for n = 512 (the first frame with a glow; docs/pocl-notes.md, section 13)."""
    k = np.arange(1, n + 1)
    x = (1.0 - (n - 1) / (8.0 * n ** 3)) * np.cos(np.pi * (4 * k - 1) / (4 * n + 2))   # descending

    def legendre(x):   # P_n(x) and P_n'(x)
        p0, p1 = np.ones_like(x), x
        for m in range(2, n + 1):
            p0, p1 = p1, ((2 * m - 1) * x * p1 - (m - 1) * p0) / m
        return p1, n * (x * p1 - p0) / (x * x - 1.0) if n > 1 else np.ones_like(x)

    for _ in range(8):   # quadratic from the guess: 3 steps reach rounding at n = 512
        p, dp = legendre(x)
        step = p / dp
        x = x - step
        if np.abs(step).max() < 1e-15:
            break
    _, dp = legendre(x)
    return x[::-1], (2.0 / ((1.0 - x * x) * dp * dp))[::-1]


@functools.lru_cache(maxsize=1)
def _legendre() -> tuple[np.ndarray, np.ndarray]:
    return gauss_legendre(GLOW_QUADRATURE)


def glow_norms(width: np.ndarray, radius: float) -> np.ndarray:
    """c per segment: 1 / the integral over the cross-section of exp(-q / R) / q (1 - rho^2 /
    R_g^2)^2, q = sqrt(rho^2 + w^2), for core widths w (N,) and glow radius R: Gauss-
    Legendre on [0, R_g] (the integrand is smooth there)."""
    x, wq = _legendre()
    reach = GLOW_REACH * radius
    rho = 0.5 * reach * (x + 1.0)
    unique, back = np.unique(np.asarray(width, np.float64), return_inverse=True)  # chords share a few widths
    q = np.sqrt(rho[None, :] ** 2 + unique[:, None] ** 2)
    f = (2 * np.pi * rho * (1.0 - (rho / reach) ** 2) ** 2)[None, :] * np.exp(-q / radius) / q
    return (1.0 / (0.5 * reach * (f @ wq)))[back.reshape(-1)]


def grid_shape(extent: np.ndarray, resolution) -> tuple[int, int, int]:
    """(nz, ny, nx) for a box of (3,) extent: ``resolution`` voxels along its longest side
    (near-cubic voxels), or [nx, ny, nz]."""
    r = np.asarray(resolution, np.float64).reshape(-1)
    if r.size not in (1, 3) or not np.all((r >= 1) & (r == np.round(r))):
        raise ValueError(f"'resolution' must be a positive integer or 3 of them [nx, ny, nz], got {resolution!r}")
    dims = (np.maximum(np.rint(r[0] * extent / extent.max()), 1) if r.size == 1 else r).astype(int)
    return int(dims[2]), int(dims[1]), int(dims[0])


@provider("segments")
class SegmentSplat(ChannelProvider):
    """The emission channel of line segments (module doc), built on a grid over their box
    (the data's, grown where the glow or the core would reach past it).

    data : :class:`skyfire.phenomena.data.Segments`.
    resolution : voxels along the box's longest side, or [nx, ny, nz].
    eye, pixel_angle : the camera's position ((3,) world) and the angle of one of its
        pixels (radians), for the width floor of a channel thinner than a pixel (module
        doc); pixel_angle 0 (the default): none.
    glow_radius : R, world units (> 0 where glow_strength > 0); glow_strength : g >= 0,
        the glow's power over the channel's (0: no glow); glow_colour : linear RGB tint of
        the glow, scaled to Rec. 709 luminance 1 (its luminance is the channel's times g).
    """

    channels = ("emission",)
    has_field = True
    writes_occupancy = True

    def __init__(self, data, resolution=DEFAULT_RESOLUTION, glow_radius: float = 0.0, glow_strength: float = 0.0,
                 glow_colour=(1.0, 1.0, 1.0), eye=None, pixel_angle: float = 0.0):
        if not (np.isfinite(glow_strength) and glow_strength >= 0):
            raise ValueError(f"'glow_strength' must be a number >= 0, got {glow_strength!r}")
        if glow_strength > 0 and not (np.isfinite(glow_radius) and glow_radius > 0):
            raise ValueError(f"'glow_radius' must be a number > 0 for a glow, got {glow_radius!r}")
        tint = np.asarray(glow_colour, np.float64).reshape(-1)
        if tint.shape != (3,) or not np.all(np.isfinite(tint)) or np.any(tint < 0) or not tint @ LUMINANCE > 0:
            raise ValueError(f"'glow_colour' must be 3 numbers >= 0 with some luminance, got {glow_colour!r}")
        self.glow_colour = tint / (tint @ LUMINANCE)
        self.start = np.asarray(data.start, np.float64)
        self.end = np.asarray(data.end, np.float64)
        self.radius = np.asarray(data.radius, np.float64)
        if not (np.isfinite(pixel_angle) and pixel_angle >= 0):
            raise ValueError(f"'pixel_angle' must be a number >= 0, got {pixel_angle!r}")
        if pixel_angle > 0:  # the segments' distances from the eye, a pixel's width there
            mid = 0.5 * (self.start + self.end) - np.asarray(eye, np.float64).reshape(3)
            self.radius = np.maximum(self.radius, pixel_angle * np.linalg.norm(mid, axis=1))
        self.emission = np.ascontiguousarray(data.emission, np.float32)
        self.glow_radius, self.glow_strength = float(glow_radius), float(glow_strength)
        self.resolution = resolution
        self.chords = (glow_chords(data.parent, data.generation, np.linalg.norm(self.end - self.start, axis=1),
                                   GLOW_CHORD * self.glow_radius) if glow_strength > 0 else np.zeros((0, 2), np.int64))
        lo, hi = np.asarray(data.bbox_min, np.float64), np.asarray(data.bbox_max, np.float64)
        self.shape = grid_shape(hi - lo, resolution)
        # grow the box to hold every support; the voxel grows with it, so settle twice
        for _ in range(2):
            reach = self.reach(np.max((hi - lo) / self.shape[::-1]))
            lo = np.minimum(lo, (np.minimum(self.start, self.end) - reach[:, None]).min(axis=0, initial=np.inf))
            hi = np.maximum(hi, (np.maximum(self.start, self.end) + reach[:, None]).max(axis=0, initial=-np.inf))
            self.shape = grid_shape(hi - lo, resolution)
        self.bbox_min, self.bbox_max = lo, hi

    def key(self) -> tuple:
        """Every input of the channel, by value."""
        return (self.shape, self.start.tobytes(), self.end.tobytes(), self.radius.tobytes(), self.emission.tobytes(),
                self.glow_radius, self.glow_strength, self.glow_colour.tobytes())

    def widths(self, voxel: float) -> np.ndarray:
        """(N,) the core's width per segment, max(radius, MIN_WIDTH_VOXELS voxel), for a grid
        whose largest voxel side is `voxel`; its support W is twice it."""
        return np.maximum(self.radius, MIN_WIDTH_VOXELS * voxel)

    def reach(self, voxel: float) -> np.ndarray:
        """(N,) world distance from its ends that a segment emits to, its glow's included
        (a chord's ends are its first and last segments'): its support is a cylinder
        reaching its support's radius beyond both ends, whose rims lie sqrt(2) times that
        from the ends, for a grid whose largest voxel side is `voxel`."""
        core = 2.0 * self.widths(voxel)
        return np.sqrt(2.0) * (np.maximum(core, GLOW_REACH * self.glow_radius) if self.glow_strength > 0 else core)

    def ends(self) -> tuple[np.ndarray, np.ndarray]:
        """World start and end points of every record (render/segments.py, records): the
        segments', then the glow chords', (N + M, 3) float64 each."""
        return (np.concatenate([self.start, self.start[self.chords[:, 0]]]),
                np.concatenate([self.end, self.end[self.chords[:, 1]]]))

    def records(self, world_to_index: np.ndarray) -> np.ndarray:
        """(N + M, RECORD) float32, what the kernels read (kernels/segments.h) for the grid
        of `world_to_index`: a core per segment, then a glow per chord (M: none without a
        glow). In grid-aligned world coordinates (continuous voxel index times the voxel's
        sides, so distances are world distances): the start a (3), length L, axis e (3);
        a core's support W and norm 4 / (pi W^2), or a glow's norm g c, 1 / R, the core's
        width squared w^2 and the reach R_g; the RGB intensity per length."""
        lin, off = split_affine(world_to_index)
        h = voxel_sizes(lin)
        start, end = self.ends()
        a, b = (start @ lin.T + off) * h, (end @ lin.T + off) * h
        length = np.linalg.norm(b - a, axis=1)
        axis = np.where(length[:, None] > 0, (b - a) / np.where(length > 0, length, 1.0)[:, None], [1.0, 0.0, 0.0])
        width = self.widths(h.max())
        n, m = len(self.start), len(self.chords)
        rec = np.zeros((n + m, RECORD), np.float64)
        rec[:, 0:3], rec[:, 3], rec[:, 4:7] = a, length, axis
        rec[:n, 7] = 2.0 * width
        rec[:n, 8] = 1.0 / (np.pi * width ** 2)  # 4 / (pi W^2)
        rec[:n, 13:16] = self.emission
        if m:
            # a chord's power is its segments', spread over its length (0 where too short)
            first, last = self.chords[:, 0], self.chords[:, 1]
            power = np.add.reduceat(self.emission * length[:n, None], first, axis=0)  # chords tile 0 .. n - 1
            chord = length[n:]
            soft = np.maximum(width[first], width[last])
            rec[n:, 9] = self.glow_strength * glow_norms(soft, self.glow_radius)
            rec[n:, 10] = 1.0 / self.glow_radius
            rec[n:, 11] = soft ** 2
            rec[n:, 12] = GLOW_REACH * self.glow_radius
            rec[n:, 13:16] = self.glow_colour * np.where(chord[:, None] > 0, power / np.where(chord > 0, chord, 1.0)[:, None], 0.0)
        return rec.astype(np.float32)

    def index_extents(self, world_to_index: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Per record (records): the centre of its support's box in continuous voxel index
        and its half extent along x, y, z, (N + M, 3) float64 each."""
        lin, off = split_affine(world_to_index)
        h = voxel_sizes(lin)
        start, end = self.ends()
        a, b = start @ lin.T + off, end @ lin.T + off
        reach = np.sqrt(2.0) * np.concatenate([2.0 * self.widths(h.max()),
                                               np.full(len(self.chords), GLOW_REACH * self.glow_radius)])
        return 0.5 * (a + b), 0.5 * np.abs(b - a) + reach[:, None] / h

    def voxel_ranges(self, world_to_index: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Per record: inclusive voxel ranges lo, hi (N + M, 3) int64 (x, y, z) holding every
        voxel centre of its support's box (widened by a thousandth of a voxel against
        float32 rounding), clipped to the grid (empty where hi < lo)."""
        c, e = self.index_extents(world_to_index)
        e = e + 1e-3
        lo = np.maximum(np.ceil(c - e), 0).astype(np.int64)
        hi = np.minimum(np.floor(c + e), np.array(self.shape[::-1]) - 1).astype(np.int64)
        return lo, hi

    def emission_at(self, world: np.ndarray, world_to_index: np.ndarray) -> np.ndarray:
        """j (module doc) at world points (..., 3), (..., 3) float64, summed over every
        segment, for the grid of `world_to_index` (whose voxel sets the core's width): the
        definition, for tests and the NumPy twins (points times segments in work)."""
        x = np.asarray(world, np.float64)
        lin, off = split_affine(world_to_index)
        h = voxel_sizes(lin)
        flat = (x.reshape(-1, 3) @ lin.T + off) * h
        rec = self.records(world_to_index).astype(np.float64)
        out = np.zeros((len(flat), 3))
        chunk = max(1, MAX_CHUNK // max(len(rec), 1))
        for i in range(0, len(flat), chunk):
            out[i:i + chunk] = profile(rec, flat[i:i + chunk, None, :] - rec[None, :, 0:3]) @ rec[:, 13:16]
        return out.reshape(x.shape)

    def to_arrays(self, world_to_index: np.ndarray) -> dict:
        """{"emission": (nz, ny, nx, 3) float32} at the voxel centres, in float64 then
        rounded: each segment over its own voxel ranges (a test oracle)."""
        lin, off = split_affine(world_to_index)
        h = voxel_sizes(lin)
        rec = self.records(world_to_index).astype(np.float64)
        lo, hi = self.voxel_ranges(world_to_index)
        grid = np.zeros(self.shape + (3,))
        for i in np.flatnonzero(np.all(hi >= lo, axis=1)):
            (x0, y0, z0), (x1, y1, z1) = lo[i], hi[i] + 1
            z, y, x = np.meshgrid(np.arange(z0, z1), np.arange(y0, y1), np.arange(x0, x1), indexing="ij")
            d = np.stack([x, y, z], -1) * h - rec[i, 0:3]
            grid[z0:z1, y0:y1, x0:x1] += profile(rec[i:i + 1], d[..., None, :])[..., 0, None] * rec[i, 13:16]
        return {"emission": grid.astype(np.float32)}

    def field(self, world_to_index: np.ndarray):
        """The segments binned for raytrace (SegmentField)."""
        return bin_segments(self, world_to_index)

    def upload(self, gpu, world_to_index, out, offsets, occupancy=None, state=None):
        """Splat on the device (kernels/segments.cl, segment_splat)."""
        segment_splat(gpu, self, world_to_index, out, offsets, occupancy, state)


def profile(rec: np.ndarray, d: np.ndarray) -> np.ndarray:
    """The weight of each record (module doc's j over I: a core, or where rec[:, 9] > 0 a
    glow) at offsets d (..., N, 3) from its start, in grid-aligned world coordinates; rec
    (N, RECORD) float64. (..., N)."""
    s = (d * rec[:, 4:7]).sum(-1)
    rho2 = np.maximum((d * d).sum(-1) - s * s, 0.0)
    length, glow = rec[:, 3], rec[:, 9] > 0
    support = np.where(glow, rec[:, 12], rec[:, 7])
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.maximum(1.0 - rho2 / support ** 2, 0.0)
        core = rec[:, 8] * t ** 3
        q = np.sqrt(rho2 + rec[:, 11])
        halo = rec[:, 9] * np.exp(-q * rec[:, 10]) / q * t ** 2
    return np.where(glow, halo, core) * (ramp(s / support) - ramp((s - length) / support))


def glow_chords(parent: np.ndarray, generation: np.ndarray, length: np.ndarray, target: float) -> np.ndarray:
    """(M, 2) int64 first and last segment of each glow chord, in order, together every
    segment once: runs of consecutive segments of one channel (segment i continuing i - 1,
    its parent, in its generation) cut once they reach `target` of length; a segment that
    continues nothing starts a chord."""
    n = len(parent)
    chords, run, first = [], 0.0, None
    for i in range(n):
        p = int(parent[i])
        follows = first is not None and p == i - 1 and generation[p] == generation[i] and run < target
        if not follows:
            if first is not None:
                chords.append((first, i - 1))
            first, run = i, 0.0
        run += float(length[i])
    if first is not None:
        chords.append((first, n - 1))
    return np.array(chords, np.int64).reshape(-1, 2)


@dataclass(frozen=True)
class SegmentField(BinnedField):
    """Segments binned for point queries by ``raytrace`` (kernels/segments.h,
    segment_profile8; render/particle_field.py, BinnedField): records (N, RECORD) float32
    (SegmentSplat.records). provider, world_to_index : where it came from."""
    provider: object
    world_to_index: np.ndarray
    kind = 2  # raytrace.py FIELD_DTYPE "particles": segments

    def channels(self, p: np.ndarray) -> dict:
        """{"density": 0, "emission": (..., 3)} at continuous voxel index points p (..., 3):
        the NumPy twin of the kernel's lookup (by the definition, not by the bins)."""
        lin, off = split_affine(self.world_to_index)
        world = np.einsum("...j,kj->...k", np.asarray(p, np.float64) - off, np.linalg.inv(lin))
        return {"density": np.zeros(world.shape[:-1]), "emission": self.provider.emission_at(world, self.world_to_index)}

    def density(self, p: np.ndarray) -> np.ndarray:
        return np.zeros(np.shape(p)[:-1])


def bin_segments(segments: SegmentSplat, world_to_index: np.ndarray) -> SegmentField:
    """The segments of a SegmentSplat binned (:class:`SegmentField`)."""
    from .particle_field import FIELD_BIN, bin_boxes
    c, e = segments.index_extents(world_to_index)
    start, items, nb = bin_boxes(c, e + 1e-3, np.array(segments.shape[::-1]))
    return SegmentField(segments.records(world_to_index), start, items, FIELD_BIN, nb.astype(np.int32),
                        voxel_sizes(split_affine(world_to_index)[0]).astype(np.float32), segments,
                        np.asarray(world_to_index, np.float64))


def segment_splat(gpu, segments: SegmentSplat, world_to_index, out, offsets: dict, occupancy=None, state=None):
    """Build the emission channel of `segments` on the device into the float buffer `out`:
    its r, g, b grids (nz*ny*nx float32 each, x fastest) from float index
    offsets["emission"] on; occupancy and state as render/splat.py's splat (the brick
    lists, the occupancy and the bricks known to be zeros are its). Enqueued, but for one
    wait on the binning's pair count."""
    import pyopencl as cl
    from .splat import ROW, brick_lists, occupancy_target, zero_bricks

    nz, ny, nx = segments.shape
    dims = np.array([nx, ny, nz, 0], np.int32)
    nb = -(-dims[:3] // [ROW, *SEGMENT_BRICK])
    nb4 = np.array([*nb, 0], np.int32)
    defines = {"BRICK_Y": SEGMENT_BRICK[0], "BRICK_Z": SEGMENT_BRICK[1]}
    k_count, k_splat = (gpu.kernel(SEGMENTS_FILE, k, defines) for k in ("segments_count", "segments_splat"))
    records = segments.records(world_to_index)
    m = len(records)
    lo, hi = segments.voxel_ranges(world_to_index)
    spans = np.zeros((max(m, 1), 8), np.int32)
    spans[:m, 0:3], spans[:m, 4:7] = lo, hi
    # the input buffers must stay referenced until enqueued: set_args does not keep them
    d_records = gpu.to_device(records if m else np.zeros((1, RECORD), np.float32))
    d_spans = gpu.to_device(spans)
    boxes = gpu.kept("segments.boxes", 32 * max(m, 1))
    q = gpu.queue

    def counting(chunks, chunk, hist):
        k_count(q, (chunks,), (1,), d_spans, np.int32(m), chunk, nb4, boxes, hist)

    start, items = brick_lists(gpu, "segments", SEGMENTS_FILE, defines, m, nb, boxes, counting)
    d_occ, occ_offset, nocc = occupancy_target(gpu, occupancy, dims)
    d_zeros, known = zero_bricks(gpu, state, (segments.shape, *SEGMENT_BRICK), int(nb.prod()), "segments.zeros")
    voxel = np.array([*voxel_sizes(split_affine(world_to_index)[0]), 0], np.float32)
    k_splat.set_args(out, np.int32(offsets["emission"]), d_records, d_spans, start, items, voxel, dims,
                     nb4[:2].copy(), d_occ, np.int32(occ_offset), nocc, d_zeros, np.int32(known))
    cl.enqueue_nd_range_kernel(q, k_splat, tuple(int(b) for b in nb), (1, 1, 1))


SEGMENTS_FILE = "segments.cl"
# rows per brick along y and z: three channels of sums per voxel, so bricks as small as
# the metaballs' with temperature (render/splat.py, HOT_BRICK) keep a work-item's rows in
# the caches
SEGMENT_BRICK = (16, 16)


# ---------------------------------------------------------------- a bolt straight into the image

IMAGE_TILE = (8, 8)  # pixels a side (x, y) of the tiles segments_image bins records into (its IMAGE_ROWS)
# The glows are drawn at one pixel per this many of the core's width w (the narrowest part
# of a glow's image: its 1 / sqrt(rho^2 + w^2) peak, seen at its farthest) and added
# bilinearly: a glow reaches hundreds of times a core's pixels
GLOW_SAMPLES_PER_WIDTH = 2.0
MAX_GLOW_SCALE = 4   # output pixels a side of a glow pixel at most
EYE_ABSORBERS = 4    # absorbing volumes bolts are drawn over at most (kernels/segments.h, its EyeView)


def is_bolt(vol) -> bool:
    """Whether a volume is a bolt that can be drawn straight into the image: a SegmentSplat's
    emission channel that neither absorbs nor scatters, blend "add", ChannelEmission."""
    from .emission import ChannelEmission
    return (isinstance(vol.provider, SegmentSplat) and vol.material.blend == "add" and vol.material.sigma_t == 0
            and isinstance(vol.material.emission, ChannelEmission))


def image_bolts(scene, settings) -> list[int]:
    """The volumes ``zbuffer`` draws straight into the image (SegmentImage), by index: under
    composite "auto" or "segments" every bolt (is_bolt), over the other volumes composited
    without them (by "auto") where there are others, of which at most EYE_ABSORBERS absorb;
    none under "slices" or "rays", or over more absorbing volumes (the bolts in the grid).
    "segments" without a bolt, or over too many absorbing volumes, is an error."""
    from .medium import absorbs
    bolts = [i for i, v in enumerate(scene.volumes) if is_bolt(v)]
    absorbing = sum(absorbs(v) for v in scene.volumes)
    if settings.composite == "segments" and not (bolts and absorbing <= EYE_ABSORBERS):
        raise ValueError(f"composite = 'segments' needs a bolt (a lightning volume: blend 'add', sigma_t 0, "
                         f"emission 'channel') and at most {EYE_ABSORBERS} volumes that absorb (here "
                         f"{len(bolts)} and {absorbing}); use 'auto', 'slices' or 'rays'")
    return bolts if settings.composite in ("auto", "segments") and absorbing <= EYE_ABSORBERS else []


def image_records(volumes) -> np.ndarray:
    """(N, RECORD) float32: every bolt's records (SegmentSplat.records, for its volume's
    grid, so widths and glows are the grid path's and raytrace's) in world coordinates, the
    intensity scaled by the material's emission scale."""
    out = []
    for v in volumes:
        w2i = v.world_to_index()
        lin, off = split_affine(w2i)
        h = voxel_sizes(lin)
        m = h[:, None] * lin  # grid-aligned world coordinates g = m x + h off; m is a rotation
        rec = v.provider.records(w2i).astype(np.float64)
        inv = np.linalg.inv(m)
        rec[:, 0:3] = (rec[:, 0:3] - h * off) @ inv.T
        rec[:, 4:7] = rec[:, 4:7] @ inv.T
        rec[:, 13:16] *= v.material.emission.scale
        out.append(rec)
    return np.concatenate(out).astype(np.float32) if out else np.zeros((0, RECORD), np.float32)


def record_corners(records: np.ndarray) -> np.ndarray:
    """(8, 3) float64: the corners of the world box holding every record's support
    (image_records: a segment's ends and its support's radius around them, times sqrt(2)
    for the rims of its cylinder's caps)."""
    rec = records.astype(np.float64)
    support = np.sqrt(2.0) * np.where(rec[:, 9] > 0, rec[:, 12], rec[:, 7])[:, None]
    ends = np.concatenate([rec[:, 0:3], rec[:, 0:3] + rec[:, 4:7] * rec[:, 3:4]])
    grown = np.concatenate([support, support])
    lo, hi = (ends - grown).min(0), (ends + grown).max(0)
    return np.array([[(lo, hi)[i >> k & 1][k] for k in range(3)] for i in range(8)])


def glow_scale(records: np.ndarray, cam) -> int:
    """Output pixels a side of the image the glow records are drawn at (GLOW_SAMPLES_PER_WIDTH):
    1 without glows."""
    glow = records[:, 9] > 0
    if not glow.any():
        return 1
    rec = records[glow].astype(np.float64)
    ends = np.concatenate([rec[:, 0:3], rec[:, 0:3] + rec[:, 4:7] * rec[:, 3:4]]) - cam.position
    far = np.max(ends @ cam.forward) + rec[:, 12].max()
    focal = 0.5 * cam.height / np.tan(np.radians(cam.fov_y) / 2)
    width = np.sqrt(rec[:, 11].min()) * focal / far
    return int(np.clip(np.floor(width / GLOW_SAMPLES_PER_WIDTH), 1, MAX_GLOW_SCALE))


def glow_grid(cam, scale: int) -> tuple[int, int]:
    """(w, h) of the glows' image at one pixel per `scale` a side: its pixel (i, j) is centred
    at the camera's continuous pixel coordinates ((i - 1/2) scale, (j - 1/2) scale), a pixel
    beyond each edge, so the bilinear lookup at every output pixel lies between samples."""
    return -(-cam.width // scale) + 2, -(-cam.height // scale) + 2


def support_reach(records: np.ndarray, cam) -> tuple[np.ndarray, np.ndarray]:
    """Each record's segment's ends relative to the eye, (2, N, 3) float64, and the reach
    sqrt(2) rs of its support (a cylinder of radius rs reaching rs beyond both ends) from
    the segment, (N,) float64."""
    rec = records.astype(np.float64)
    ends = np.stack([rec[:, 0:3], rec[:, 0:3] + rec[:, 4:7] * rec[:, 3:4]]) - cam.position
    return ends, np.sqrt(2.0) * np.where(rec[:, 9] > 0, rec[:, 12], rec[:, 7])


def projected_capsule(records: np.ndarray, cam, k: int = 1, shift: float = 0.0):
    """A bound of each record's support's projection into an image whose continuous pixel
    coordinates are the camera's over k plus shift: its segment's ends in
    pixels (2, N, 2) and a radius in pixels (N,), inf where the support reaches behind the
    eye's plane (no bound). Every support point x (a cylinder of radius rs reaching rs beyond
    both ends) is within rho = sqrt(2) rs of a point s of the segment, and projects within
    rho times the projection's largest stretch between them of the projected segment: focal /
    depth times sqrt(1 + tan^2), the depth at least near = the ends' nearest depth - rho, tan
    (the distance from the view's axis over the depth) at most (the ends' largest distance
    from the axis + rho) / near; plus a hundredth and a pixel."""
    right, up, fwd = cam.basis()
    focal = 0.5 * cam.height / np.tan(np.radians(cam.fov_y) / 2) / k
    ends, reach = support_reach(records, cam)
    depth = ends @ fwd
    near = depth.min(0) - reach
    ahead = near > 1e-6 * (1.0 + depth.max(0))
    near = np.where(ahead, near, 1.0)
    tan = np.stack([ends @ right, -(ends @ up)], -1) / np.where(ahead, depth, 1.0)[..., None]   # (2, N, 2)
    p = np.array([0.5 * cam.width, 0.5 * cam.height]) / k + shift + focal * tan   # the ends in pixels
    axis = np.hypot(ends @ right, ends @ up).max(0)   # the ends' largest distance from the view's axis
    stretch = np.sqrt(1.0 + ((axis + reach) / near) ** 2)
    return p, np.where(ahead, 1.01 * reach * focal / near * stretch + 1.0, np.inf)


def image_bins(records: np.ndarray, cam, scale: int | None = None) -> tuple[np.ndarray, np.ndarray, tuple[int, int]]:
    """The records each IMAGE_TILE tile of the camera's image (or with `scale`, of the glows'
    image, glow_grid) needs: (tiles + 1,) int32 starts and int32 items (tiles x fastest, each
    tile's records in their order), and (tiles_x, tiles_y). A record is in a tile whose
    centre lies within its projected_capsule grown by the tile's half diagonal: the
    capsule's cut by each row of tile centres is one run of tiles (the union of its
    rectangle's and its end discs' cuts). A record reaching behind the eye's plane is in
    every tile (the kernel's spans decide)."""
    w, h = (cam.width, cam.height) if scale is None else glow_grid(cam, scale)
    k, shift = (1, 0.0) if scale is None else (scale, 1.0)   # the camera's pixel x is x / k + shift there
    tw, th = IMAGE_TILE
    nx, ny = -(-w // tw), -(-h // th)
    p, radius = projected_capsule(records, cam, k, shift)
    radius = radius + np.hypot(tw, th) / 2
    ends, reach = support_reach(records, cam)
    seen = (ends @ cam.basis()[2]).max(0) + reach > 0
    # the rows of tiles whose centres lie in the box, then each row's run of them
    box_lo, box_hi = p.min(0) - radius[:, None], p.max(0) + radius[:, None]
    row_lo = np.clip(np.ceil(box_lo[:, 1] / th - 0.5), 0, ny).astype(np.int64)
    row_hi = np.clip(np.floor(box_hi[:, 1] / th - 0.5), -1, ny - 1).astype(np.int64)
    rows = np.where(seen, np.maximum(row_hi - row_lo + 1, 0), 0)
    which = np.repeat(np.arange(len(records)), rows)
    ty = row_lo[which] + np.arange(rows.sum()) - np.repeat(np.cumsum(rows) - rows, rows)
    a, b, r, cy = p[0, which], p[1, which], radius[which], (ty + 0.5) * th
    u = b - a
    norm, dy = np.hypot(u[:, 0], u[:, 1]), cy - a[:, 1]
    with np.errstate(divide="ignore", invalid="ignore"):
        # the rectangle, x' = x - a_x along the row: within r of the line, |u_y x' - u_x dy| <=
        # r |u|, and between the ends, 0 <= u_x x' + u_y dy <= |u|^2; each an interval of x',
        # or all or nothing where its coefficient of x' is 0
        lo, hi = np.full(len(a), -np.inf), np.full(len(a), np.inf)
        for coef, c, low, high in ((u[:, 1], -u[:, 0] * dy, -r * norm, r * norm), (u[:, 0], u[:, 1] * dy, 0.0, norm * norm)):
            flat = np.abs(coef) <= 1e-9 * norm
            x0, x1 = (low - c) / coef, (high - c) / coef
            inside = (c >= low) & (c <= high)
            lo = np.maximum(lo, np.where(flat, np.where(inside, -np.inf, np.inf), np.minimum(x0, x1)))
            hi = np.minimum(hi, np.where(flat, np.where(inside, np.inf, -np.inf), np.maximum(x0, x1)))
        empty = (lo > hi) | (norm == 0)
        lo, hi = np.where(empty, np.inf, lo + a[:, 0]), np.where(empty, -np.inf, hi + a[:, 0])
        # and the discs about the ends
        for e in (a, b):
            half = np.sqrt(r * r - (cy - e[:, 1]) ** 2)   # NaN where the row misses the disc
            lo = np.where(half >= 0, np.minimum(lo, e[:, 0] - half), lo)
            hi = np.where(half >= 0, np.maximum(hi, e[:, 0] + half), hi)
    col_lo = np.clip(np.ceil(np.nan_to_num(lo, nan=0.0, neginf=0.0) / tw - 0.5), 0, nx).astype(np.int64)
    col_hi = np.clip(np.floor(np.nan_to_num(hi, nan=nx * tw, posinf=nx * tw) / tw - 0.5), -1, nx - 1).astype(np.int64)
    cols = np.maximum(col_hi - col_lo + 1, 0)
    run = np.repeat(np.arange(len(cols)), cols)
    tile = ty[run] * nx + col_lo[run] + np.arange(cols.sum()) - np.repeat(np.cumsum(cols) - cols, cols)
    order = np.argsort(tile, kind="stable")
    start = np.zeros(nx * ny + 1, np.int32)
    start[1:] = np.cumsum(np.bincount(tile, minlength=nx * ny))
    return start, which[run][order].astype(np.int32), (nx, ny)


class CloudView(NamedTuple):
    """A composited cloud that bolts are drawn over (SegmentImage.render): rgba, its (height,
    width, 4) float32 premultiplied image (updated in place); d_records, its scene's volume
    records on the device (VOLUME_DTYPE); d_t, grids of the transmittance from the eye
    (render/sweep.py, eye_transmittance), and absorbers, (k, 2) int32: each absorbing
    volume's index and the float index of its grid in d_t."""
    rgba: np.ndarray
    d_records: object
    d_t: object
    absorbers: np.ndarray


class SegmentImage:
    """Owner of kernels/segments.cl's segments_image: bolts (image_bolts) drawn straight
    into the image, each pixel the background (or a composited cloud) plus the integral
    along its eye ray of j (the module doc), by Gauss-Legendre over the span of each
    record's support it crosses (kernels/segments.h, segment_line_integral), each node's
    emission times the transmittance from the eye there over a cloud: no grid, no light
    sweep, no compositing of the bolt; its work follows the pixels near the bolt's channel
    and glow."""

    def __init__(self, gpu):
        self.gpu = gpu

    def render(self, volumes, cam, background, timings: dict, cloud: CloudView | None = None) -> tuple[np.ndarray, dict]:
        """The bolt volumes seen by camera `cam`: (height, width, 4) float32 premultiplied
        RGBA, over `background` (alpha 0: a bolt occludes nothing) or, with `cloud`, added to
        its image (that array, updated), and the frame's metadata; timings["upload"]: the
        records and their bins (host), timings["composite"] (timings["bolts"] over a
        cloud): the kernel and the image, less the cores' bins, binned on the host while the
        device draws the glows."""
        import time
        gpu = self.gpu
        t0 = time.perf_counter()
        records = image_records(volumes)
        glow = records[:, 9] > 0
        scale = glow_scale(records, cam)
        passes = [(records[glow], scale), (records[~glow], None)] if glow.any() else [(records, None)]
        host = time.perf_counter() - t0
        k_image = gpu.kernel(SEGMENTS_FILE, "segments_image", {"BRICK_Y": SEGMENT_BRICK[0],
                                                               "BRICK_Z": SEGMENT_BRICK[1]})
        raster = cam.raster()
        coarse, size, held = gpu.kept("segments.none", 16), (1, 1), []
        coarse_start = coarse  # the glows' tile_start (none before the glow pass)
        if cloud is None:
            view = (coarse, gpu.kept("segments.no_absorbers", 8), np.int32(0), coarse, coarse, np.int32(0),
                    np.int32(0))
        else:
            rgba = cloud.rgba
            d_under = gpu.in_place("segments.image", rgba)
            held.append(gpu.to_device(cloud.absorbers if len(cloud.absorbers) else np.zeros((1, 2), np.int32)))
            view = (cloud.d_records, held[-1], np.int32(len(cloud.absorbers)), cloud.d_t, d_under,
                    np.int32(cam.width), np.int32(cam.height))
        for rec, k in passes:
            t = time.perf_counter()
            start, items, (nx, ny) = image_bins(rec, cam, k)
            host += time.perf_counter() - t
            last = k is None
            w, h = (cam.width, cam.height) if last else glow_grid(cam, k)
            rows = raster[1:] if last else [raster[1] - k * (raster[2] + raster[3]), k * raster[2], k * raster[3]]
            if last and cloud is None:
                rgba, d_out = gpu.output("segments.image", (cam.height, cam.width, 4))
            else:
                d_out = d_under if last else gpu.kept("segments.glow", 16 * w * h)
            bg = np.array([*background, 0.0] if last else [0.0] * 4, np.float32)
            # the cloud's pixel this image's continuous coordinate p reads: k (p - 1) - 1/2 (glow_grid)
            pixel = np.array([1.0, -0.5] if last else [k, -k - 0.5], np.float32)
            held += [gpu.to_device(rec if len(rec) else np.zeros((1, RECORD), np.float32)), gpu.to_device(start),
                     gpu.to_device(items if len(items) else np.zeros(1, np.int32))]
            k_image(gpu.queue, (nx, ny), gpu.rows((nx, 1)), *held[-3:], raster[0], *rows, np.int32(w), np.int32(h),
                    bg, coarse, coarse_start, np.int32(size[0]), np.int32(size[1]),
                    np.float32(scale if len(passes) > 1 and last else 0.0), *view, pixel,
                    np.int32(last and cloud is not None), d_out)
            gpu.queue.flush()   # the device starts on this pass while the host bins the next
            coarse, coarse_start, size = d_out, held[-2], (w, h)
        gpu.fetch(d_out, rgba)
        timings["bins" if cloud else "upload"] = host
        timings["bolts" if cloud else "composite"] = time.perf_counter() - t0 - host
        return rgba, {"composite": "segments", "composite_resolution": [cam.width, cam.height], "shading": "none",
                      "shadows_kept": False, "glow_scale": scale}
