"""Owner of kernels/sweep.cl: the paper's light sweep with local and global shadow buffers.

Allocates the buffers, orders volumes and slices, enqueues; the physics is in the kernels
(and in their NumPy twin, render/reference.py)."""
from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from .context import round_up
from .gpu_scene import (OCC_BRICK, OCC_SHIFT, PackedScene, brick_strides, light_in_index_space, occupancy_dims,
                        plane_axes, slice_order, sweep_passes, volume_occupancy)
from .composite import blend_weight
from .medium import absorbs
from .multiscatter import SINGLE

MAX_GLOBAL_RES = 2048   # texels per side of a directional global buffer
MAX_CUBE_RES = 1024     # texels per side of each cube face of a point light's buffer
SPARSE_OCCUPANCY = 0.5  # below this fraction of occupied bricks a volume is shaded brick by brick
RAY_ROWS = 4            # rows of 8 light rays per work-item of a directional sweep (kernels/sweep.cl)
VOXEL_GROUPS = 4        # 16-voxel groups of a row per work-item of a directional sweep's voxel pass (kernels/sweep.cl)
# kernels/sweep.cl's -D; the shading passes' OCTAVES is the frame's (multiple scattering)
DEFINES = {"RAY_ROWS": RAY_ROWS, "VOXEL_GROUPS": VOXEL_GROUPS, "OCTAVES": 1}
RUN_BYTES = 8 << 20     # the depth planes of a directional sweep's run of slices (sweep.cl, rays_directional)
POINT_SHADE_LIGHTS = 8  # point lights one shading pass adds (point_sweep.cl, sweep_shade_points)
POINT_MARGIN = 2        # texels a point light's sweep computes around a pyramid's footprint (point_sweep.cl)
POINT_DEFINES = {"POINT_MARGIN": POINT_MARGIN}  # kernels/point_sweep.cl's -D (its shading pass adds its own)
# A directional light within this cosine of two index axes is swept along both and their
# transmittance grids blended (sweep_blend): switching the sweep's axis outright made a
# moving sun pop (the method's frame-to-frame change 3.9 times the steps around it at the
# switch: docs/accuracy.md). 0.08: the slice compositor's band (composite.BLEND_BAND).
SWEEP_BLEND_BAND = 0.08


def grid_bytes(packed: PackedScene) -> int:
    """Bytes of a float32 grid of the scene's largest volume: the size of each buffer that
    holds one volume's grid at a time (transmittance, its copies and blends)."""
    return 4 * max(int(np.prod(v.shape)) for v in packed.scene.volumes)


def sweep_blend(light_row: np.ndarray, vol) -> tuple[tuple[int, int], float] | None:
    """The second sweep of a directional light within SWEEP_BLEND_BAND of a switch between
    index axes: ((axis, sign), its weight, 1/2 at the switch falling smoothly to 0 at the
    band's edge: composite.blend_weight); None elsewhere and for point lights."""
    li = light_in_index_space(light_row, vol).astype(np.float64)
    if li[3] != 0:
        return None
    c = np.abs(li[:3]) / np.linalg.norm(li[:3])
    first, second = np.argsort(-c, kind="stable")[:2]
    w = blend_weight(c[first] - c[second], SWEEP_BLEND_BAND)
    return ((int(second), 1 if li[second] > 0 else -1), w) if w > 0 else None


def directional_sweeps(light_row: np.ndarray, vol) -> list[tuple[tuple[int, int], float]]:
    """A directional light's sweeps of a volume: ((axis, sign), weight) each, the first
    along the axis most aligned with the light (sweep_passes), a second blended in near a
    switch (sweep_blend)."""
    (main,) = sweep_passes(light_row, vol)
    other = sweep_blend(light_row, vol)
    return [(main, 1.0)] if other is None else [(main, 1.0 - other[1]), other]


def point_slices(occ: np.ndarray, dims: np.ndarray, lidx: np.ndarray, axis: int, ks: list[int]) -> tuple[int, int]:
    """The slices a point light's pyramid along `axis` must sweep: indices j0 <= j < j1 into
    its slices ks (slice_order), from the first whose plane holds an occupied brick of occ
    ((nbz, nby, nbx) bool, the occupancy of a grid of dims (nx, ny, nz) voxels) to the last
    whose footprint (the texels within the light's distance along the axis plus one of it,
    point_sweep.cl) does; (0, 0) for none.
    Before j0 nothing absorbs (the depth stays 0 on the whole plane, which the bicubic taps
    read), after j1 none of the pyramid's voxels that is read lies."""
    ub, vb = plane_axes(axis)
    # occupancy as (slab along axis, v brick, u brick), summed over each slab's rectangles
    occ = np.transpose(occ, (2 - axis, 2 - vb, 2 - ub))
    sat = np.zeros((occ.shape[0], occ.shape[1] + 1, occ.shape[2] + 1), np.int64)
    sat[:, 1:, 1:] = occ.cumsum(1).cumsum(2)
    k = np.asarray(ks)
    da = np.abs(k - float(lidx[axis])) + 1.0

    def bricks(centre: float, n: int):
        """The footprint's brick range along an in-plane axis of n voxels, and whether the
        footprint meets the plane at all (a light outside the box: not near it)."""
        lo, hi = np.ceil(centre - da), np.floor(centre + da)
        meets = (hi >= 0) & (lo <= n - 1)
        lo = np.clip(lo, 0, n - 1).astype(np.int64) >> OCC_SHIFT
        return lo, (np.clip(hi, 0, n - 1).astype(np.int64) >> OCC_SHIFT) + 1, meets

    (u0, u1, mu), (v0, v1, mv), b = bricks(float(lidx[ub]), int(dims[ub])), bricks(float(lidx[vb]), int(dims[vb])), \
        k >> OCC_SHIFT
    hit = np.flatnonzero(mu & mv & (sat[b, v1, u1] - sat[b, v0, u1] - sat[b, v1, u0] + sat[b, v0, u0] > 0))
    if not len(hit):
        return 0, 0
    return int(np.flatnonzero(sat[b, -1, -1] > 0)[0]), int(hit[-1]) + 1


def swept_by_lights(vol) -> bool:
    """Whether the light sweep shades a volume: one without a density channel (a bolt's
    emission alone) neither scatters nor shadows, and its shaded records are zeros."""
    return "density" in vol.channel_names


@dataclass
class GlobalMap:
    """Geometry of one light's global shadow buffer (see gmap_coords in sweep.cl).
    origin, eu, ev : (4,) float32; res : (4,) int32 = (w, h, faces, enabled)."""

    origin: np.ndarray
    eu: np.ndarray
    ev: np.ndarray
    res: np.ndarray

    @property
    def size(self) -> int:
        return int(self.res[0] * self.res[1] * self.res[2])


def perpendicular_basis(d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    helper = np.array([1.0, 0, 0]) if abs(d[0]) < 0.9 else np.array([0, 1.0, 0])
    u = np.cross(d, helper)
    u /= np.linalg.norm(u)
    return u, np.cross(d, u)


def global_map(packed: PackedScene, light_row: np.ndarray, occluders: list[int]) -> GlobalMap:
    """The buffer carrying shadow between boxes: covers every occluding box, with texels
    no larger than the smallest occluder voxel (capped in count)."""
    vols = packed.scene.volumes
    if not occluders:
        z = np.zeros(4, np.float32)
        return GlobalMap(z, z, z, np.array([1, 1, 1, 0], np.int32))
    texel = min(vols[i].voxel_size.min() for i in occluders)
    if light_row[3] == 0:
        d = light_row[:3].astype(np.float64)
        u, v = perpendicular_basis(d)
        corners = np.concatenate([vols[i].corners() for i in occluders])
        uu, vv = corners @ u, corners @ v
        span = max(uu.max() - uu.min(), vv.max() - vv.min())
        texel = max(texel, span / (MAX_GLOBAL_RES - 2))
        w = int(np.ceil((uu.max() - uu.min()) / texel)) + 2
        h = int(np.ceil((vv.max() - vv.min()) / texel)) + 2
        origin = (uu.min() - texel) * u + (vv.min() - texel) * v
        return GlobalMap(np.array([*origin, 0], np.float32), np.array([*(u / texel), 0], np.float32),
                         np.array([*(v / texel), 0], np.float32), np.array([w, h, 1, 1], np.int32))
    P = light_row[:3].astype(np.float64)
    # a texel near a face centre spans 2/res radians: match the nearest occluder's voxel
    dist = min(max(vols[i].distance(P), vols[i].voxel_size.min()) for i in occluders)
    res = int(min(MAX_CUBE_RES, max(8, np.ceil(2.0 * dist / texel))))
    z = np.zeros(4, np.float32)
    return GlobalMap(z, z, z, np.array([res, res, 6, 1], np.int32))


def _apart(a, b) -> tuple[np.ndarray, float, float] | None:
    """A unit axis n along which boxes a and b (Volumes, rotated or not) lie apart, a below:
    (n, the top of a's corners along n, the bottom of b's); None where they share volume
    (the separating axis theorem: the 15 axes of two boxes). Boxes that only touch are apart."""
    ca, cb = a.corners(), b.corners()
    ra, rb = a.rotation.T, b.rotation.T  # rows: each box's edge directions
    tol = 1e-6 * max(np.ptp(ca, 0).max(), np.ptp(cb, 0).max())
    for n in (*ra, *rb, *(np.cross(x, y) for x in ra for y in rb)):
        length = np.linalg.norm(n)
        if length < 1e-6:
            continue  # parallel edges: no axis
        n = n / length
        pa, pb = ca @ n, cb @ n
        if pa.max() <= pb.min() + tol:
            return n, pa.max(), pb.min()
        if pb.max() <= pa.min() + tol:
            return -n, -pa.min(), -pb.max()
    return None


def _first_along_light(a, b, light_row: np.ndarray) -> int | None:
    """Which of boxes a, b (0 or 1) every light ray that crosses both meets first; None where
    no ray can cross both; -1 where they share volume."""
    apart = _apart(a, b)
    if apart is None:
        return -1
    n, top_a, bottom_b = apart
    at = float(light_row[:3].astype(np.float64) @ n)
    if light_row[3] != 0:  # rays leave the point: the side of the separating slab it is on comes first
        return 0 if at < top_a else (1 if at > bottom_b else None)
    return None if abs(at) < 1e-9 else (0 if at > 0 else 1)


def sweep_groups(packed: PackedScene, light_row: np.ndarray, among: list[int] | None = None) -> list[list[int]]:
    """The volumes `among` (indices; None: all) in light order (section 2.3, step 0-3), in
    groups swept together: boxes that cannot be put in one order along the light, because
    they share volume (the light crosses them in turns) or shadow each other in a cycle,
    form one group; every other box is a group of its own. Of two boxes apart, the one on
    the light's side of a plane between them comes first on every light ray that crosses
    both; boxes free to go in either order go by their centres along the light (distance to
    a point light), nearest first. Boxes that shadow nothing constrain only against those that do."""
    among = list(range(len(packed.scene.volumes))) if among is None else among
    vols = [packed.scene.volumes[i] for i in among]
    n = len(vols)
    point = light_row[3] != 0
    light = light_row[:3].astype(np.float64)
    key = [v.distance(light) if point else float(v.center @ light) for v in vols]
    before = np.eye(n, dtype=bool)  # before[i, j]: box i is swept no later than box j
    for i in range(n):
        for j in range(i + 1, n):
            if vols[i].material.occludes or vols[j].material.occludes:
                first = _first_along_light(vols[i], vols[j], light_row)
                if first == -1:
                    before[i, j] = before[j, i] = True
                elif first is not None:
                    before[(i, j) if first == 0 else (j, i)] = True
    while True:  # closed under "no later than": a cycle makes its boxes one group
        closed = before | (before.astype(np.int32) @ before.astype(np.int32) > 0)
        if (closed == before).all():
            break
        before = closed
    together = before & before.T
    groups = []
    for i in range(n):
        if not any(i in g for g in groups):
            groups.append([j for j in range(n) if together[i, j]])
    ordered = []
    while groups:  # of the groups nothing left must precede, the nearest first
        free = [g for g in groups if not any(before[h[0], g[0]] for h in groups if h is not g)]
        g = min(free, key=lambda g: min(key[i] for i in g))
        ordered.append(g)
        groups.remove(g)
    return [[among[i] for i in g] for g in ordered]


def shadow_bricks(b, c, light_row: np.ndarray, occupied: np.ndarray) -> np.ndarray:
    """(k,) int32: the bricks of volume b ((bz nby + by) nbx + bx, of its (nbz, nby, nbx)
    bool occupancy `occupied`) that are occupied and may hold voxels whose light rays cross
    volume c: those overlapping the box, in b's index space, around c's corners and their
    images carried past b along the light (away from a point light)."""
    corners = c.corners()
    span = np.linalg.norm(b.center - c.center) + np.linalg.norm(b.bbox_max - b.bbox_min) + \
        np.linalg.norm(c.bbox_max - c.bbox_min)
    lo, hi = np.zeros(3), b.dims - 1.0
    light = light_row[:3].astype(np.float64)
    w2i = c.world_to_index()
    if light_row[3] == 0:
        far = corners + span * light
    elif np.any(np.abs(w2i[:, :3] @ light + w2i[:, 3] - (c.dims - 1) / 2) > c.dims / 2):
        out = corners - light
        far = light + out * (1 + span / np.linalg.norm(out, axis=1).min())
    else:
        far = None  # the light inside c: any ray may leave through it
    if far is not None:
        w2i = b.world_to_index()
        p = np.concatenate([corners, far]) @ w2i[:, :3].T + w2i[:, 3]
        # a voxel more: lookups reach one beyond
        lo, hi = np.maximum(np.floor(p.min(0)) - 1, lo), np.minimum(np.ceil(p.max(0)) + 1, hi)
        if np.any(hi < lo):
            return np.zeros(0, np.int32)
    (x0, y0, z0), (x1, y1, z1) = (np.asarray(e, int) // OCC_BRICK for e in (lo, hi))
    near = np.zeros_like(occupied)
    near[z0:z1 + 1, y0:y1 + 1, x0:x1 + 1] = True
    return np.flatnonzero(occupied & near).astype(np.int32)


def _directional_move(v, lidx: np.ndarray, axis: int) -> tuple[np.ndarray, float]:
    """How a directional light's rays move from one slice to the next along `axis`: the
    in-plane offset (u, v) in voxels, and the world length of the step."""
    ub, vb = plane_axes(axis)
    la = abs(float(lidx[axis]))
    move = np.array([float(lidx[ub]) / la, float(lidx[vb]) / la])
    return move, float(np.linalg.norm(v.index_to_world()[:, :3] @ lidx[:3]) / la)


def plane_texels(n: int, spacing: int) -> int:
    """Texels along one side of a directional sweep's bordered plane across n voxels, rays
    `spacing` voxels apart (sweep.cl, plane_texels)."""
    return (n - 1) // spacing + 3


def column_steps(v, lidx: np.ndarray, axis: int, count: int, spacing: int = 1):
    """For each of `count` slices of a directional sweep (sweep.cl, rays_directional):
    carry (count, 2) int, frac (count, 2) float, segment (count,) world length: the plane's
    texel i is the ray at spacing * (i - 1 + frac) voxels, and continues texel i - carry of
    the previous plane; the first slice's segment is half a step from the face."""
    move, seg = _directional_move(v, lidx, axis)
    at = np.arange(count)[:, None] * (move / spacing)  # where each ray is, in texels
    whole = np.floor(at)
    segment = np.full(count, seg)
    segment[0] = 0.5 * seg
    return np.diff(whole, axis=0, prepend=0.0).astype(int), at - whole, segment


class PointGrid(NamedTuple):
    """A point light's transmittance grid (LightSweep._point_sweeps): `buffer`, the grid's
    own, within `parent`, the grids of the lights swept together, where it is number `slot`
    (two grids a light apart: its own and its copy with y fastest)."""
    buffer: object
    parent: object
    slot: int


class ColumnTables(NamedTuple):
    """A directional sweep's per-slice tables on the device (isteps, fsteps: sweep.cl,
    rays_directional), the whole texels its rays have moved by each slice (moved, (slices,
    2) int) and its lattice of rays (first ray a0, b0; width, a multiple of 8, and height)."""
    d_isteps: object
    d_fsteps: object
    moved: np.ndarray
    a0: int
    b0: int
    width: int
    height: int


class LightSweep:
    """Shades every voxel of every volume: for each light the sweep of section 2.1-2.3
    (transmittance into a per-voxel grid), then a shading pass over the grid that adds the
    light (the first light's pass also writes ambient scattering and density). Writes the
    grid the compositor reads: (r, g, b) radiance scattered per unit extinction, density."""

    def __init__(self, gpu):
        self.gpu = gpu
        kernel = lambda name: gpu.kernel("sweep.cl", name, DEFINES)
        self.k_init = kernel("sweep_init")
        self.k_writeback = kernel("sweep_writeback")
        self.k_partner = kernel("sweep_partner")
        self.k_global_shadow = kernel("sweep_global_shadow")
        self.k_transpose = kernel("sweep_transpose")
        self.k_eye_weighted = kernel("sweep_eye_weighted")
        self.k_blend = kernel("sweep_blend")
        # Kernel variants, chosen per volume (code shaped by the material, see sweep.cl):
        # slices by light kind and curve (attenuation exponent != 1); shading passes by
        # first light, phase mix (more than one lobe) and surface terms (Kd or Ks > 0):
        # k_shade, by the frame's multiple-scattering octaves too.
        self.k_point = gpu.kernel("point_sweep.cl", "sweep_point_pyramids", POINT_DEFINES)
        self.k_point_merge = gpu.kernel("point_sweep.cl", "sweep_point_merge", POINT_DEFINES)
        # directional sweeps by light-ray spacing (RenderSettings.shadow_spacing) too
        spaced = {1: "", 2: "_s2"}
        self.k_rays = {(curve, s): kernel(f"sweep_rays{'_curve' if curve else ''}{suffix}")
                       for curve in (False, True) for s, suffix in spaced.items()}
        # (every voxel, times the global buffer): voxel passes of a box alone, of one after
        # others (the global buffer's write-back reads every voxel), of a group's member
        ways = {(False, False): "", (True, True): "_global", (True, False): "_every"}
        self.k_voxels = {(*way, s): kernel(f"sweep_voxels_directional{name}{suffix}")
                         for way, name in ways.items() for s, suffix in spaced.items()}
        self.k_clear = kernel("sweep_clear_bricks")
        self.k_ray_occ = kernel("sweep_ray_occupancy")
        self._tables: list = []
        self._zero_layout, self._zero_bricks = None, None  # see run: records known to hold density 0
        self._prepared, self._prepared_for = {}, None  # see prepare: the tables and their inputs
        self._result_of = None  # see run: the inputs of what the buffers hold
        self._cleared = None  # see _clear_unswept: the layout and volumes whose records are zeros

    def k_shade(self, octaves: int, first: bool, lobes: int, surface: bool, bricked: bool):
        """The shading pass by first light, phase lobes (1, 2, or a mix of more), surface terms (Kd
        or Ks > 0), brick list and multiple-scattering octaves (a -D: whether there are octaves
        beyond the first, 1 or 2, as their sum is one table lookup whatever their count;
        GPU.kernel builds each variant once)."""
        mix = "" if lobes == 1 else "_mix2" if lobes == 2 else "_mix"
        return self.gpu.kernel("sweep.cl", f"sweep_shade_{'first' if first else 'add'}{mix}"
                                           f"{'_surface' if surface else ''}{'_bricks' if bricked else ''}",
                               {**DEFINES, "OCTAVES": min(octaves, 2)})

    def _buffer(self, name: str, nbytes: int, fill: float | None = None):
        return self.gpu.kept(f"sweep.{name}", nbytes, fill)

    @staticmethod
    def _brick_launch(count: int) -> tuple[tuple, tuple]:
        """Global and local size of a launch over `count` listed bricks (sweep.cl, brick_voxel)."""
        return (OCC_BRICK, OCC_BRICK, OCC_BRICK * count), (OCC_BRICK, OCC_BRICK, 1)

    def _grid_launch(self, v) -> tuple[tuple, tuple | None]:
        """Global and local size of a launch over a volume's grid, one work-item per voxel."""
        gsize = tuple(int(d) for d in v.dims)
        return gsize, self.gpu.rows(gsize)

    def _ray_occupancy(self, v, vi: int, d_records, d_occ, axis: int, spacing: int):
        """The occupancy a directional sweep along `axis` tests, made on the device from
        d_occ (sweep.cl, sweep_ray_occupancy): for its rays (rays_directional) brick (k, w,
        u) set where any of the bricks that a work-item's taps from there can touch is, one
        byte per step instead of a loop over bricks; for its voxel pass, where brick u or u
        + 1 is (a group of 16 voxels). Returns the strides along (slice, v) as (4,) int32
        and the two grids."""
        ub, vb = plane_axes(axis)
        nb = occupancy_dims(v)
        n_u, n_v, n_k = int(nb[ub]), int(nb[vb]), int(nb[axis])
        # a work-item's lower taps span 7 spacings along u and RAY_ROWS - 1 along v
        reach = np.array([(7 * spacing + OCC_BRICK - 1) // OCC_BRICK,
                          ((RAY_ROWS - 1) * spacing + OCC_BRICK - 1) // OCC_BRICK], np.int32)
        d_rays, d_pair = (self._buffer(f"ray_occupancy.{name}", n_u * n_v * n_k) for name in ("rays", "pair"))
        self.k_ray_occ(self.gpu.queue, (n_u, n_v, n_k), self.gpu.rows((n_u, n_v, n_k)), d_records, np.int32(vi),
                       d_occ, brick_strides(v, axis), np.array([n_u, n_v], np.int32), reach, d_rays, d_pair)
        return np.array([n_v * n_u, n_u, 0, 0], np.int32), d_rays, d_pair

    def _column_tables(self, v, lidx, axis, ks, layout, spacing) -> ColumnTables:
        """The per-slice tables of a directional sweep along `axis` (sweep.cl,
        rays_directional), on the host and the device, and its lattice of rays."""
        ub, vb = plane_axes(axis)
        nu, nv = int(v.dims[ub]), int(v.dims[vb])
        pw, ph = plane_texels(nu, spacing), plane_texels(nv, spacing)
        carry, frac, segment = column_steps(v, lidx, axis, len(ks), spacing)
        moved = np.cumsum(carry, axis=0)  # whole texels each ray has moved
        frac = frac.astype(np.float32)
        whole = np.floor(spacing * frac).astype(np.int32)  # lane 0's taps from s (i - 1) (float32, as ever)
        nb = occupancy_dims(v)
        isteps = np.zeros((len(ks), 8), np.int32)
        isteps[:, :2], isteps[:, 2], isteps[0, 3] = moved, np.array(ks) * layout[axis], 1
        isteps[:, 4:6], isteps[:, 6] = whole, (np.array(ks) >> OCC_SHIFT) * int(nb[ub] * nb[vb])
        fsteps = np.zeros((len(ks), 8), np.float32)
        fsteps[:, :2], fsteps[:, 2], fsteps[:, 3] = frac, segment, ks
        fsteps[:, 4:6] = np.float32(spacing) * frac - whole
        # the lattice of rays: every ray that is on the bordered plane on some slice
        a0, b0 = -moved.max(0)
        width = round_up(pw - 1 - int(moved[:, 0].min()) - a0 + 1, 8)
        height = ph - 1 - int(moved[:, 1].min()) - b0 + 1
        return ColumnTables(self.gpu.to_device(isteps), self.gpu.to_device(fsteps), moved, int(a0), int(b0),
                            width, height)

    def prepare(self, packed: PackedScene, shadow_spacing: int = 1):
        """The directional sweeps' tables for the next run(packed, ...), made now, while the
        device may be busy with something else (run calls it if nobody did); kept while
        the volumes' records, the lights and the spacing they come from are the same."""
        made_of = (packed.records.tobytes(), packed.lights.tobytes(), shadow_spacing)
        if made_of == self._prepared_for:
            return
        self._prepared = {}
        for li, (lpos, _) in enumerate(packed.lights):
            if lpos[3] != 0:
                continue
            for vi, v in enumerate(packed.scene.volumes):
                lidx = light_in_index_space(lpos, v)
                for (axis, sign), _ in directional_sweeps(lpos, v):
                    self._prepared[li, vi, axis, sign] = self._column_tables(
                        v, lidx, axis, slice_order(lpos, v, axis, sign), self._layout(v, axis), shadow_spacing)
        self._prepared_for = made_of

    @staticmethod
    def _layout(v, axis: int) -> tuple[int, int, int]:
        """Memory strides along x, y, z of the grids a sweep along axis reads: with y fastest
        along x (sweep.cl, sweep_transpose: a strided access makes PoCL run a kernel scalar)."""
        nx, ny = int(v.dims[0]), int(v.dims[1])
        return (ny, 1, nx * ny) if axis == 0 else (1, nx, nx * ny)

    def _columns(self, v, vi, tables: ColumnTables, axis, ks, layout, r_off, d_records, d_r, d_tg, lpos,
                 gargs, every_voxel, with_global, d_occ, spacing):
        """A directional light's sweep along `axis` (sweep.cl, rays_directional): rays
        followed through runs of slices, then the voxels of those slices read them. Both
        skip unoccupied bricks (d_occ, the volumes' occupancy, grown by _ray_occupancy),
        unless every_voxel: then every voxel is written; with_global: times the global
        buffer gargs holds."""
        import pyopencl as cl
        q = self.gpu.queue
        ub, vb = plane_axes(axis)
        nu, nv = int(v.dims[ub]), int(v.dims[vb])
        pw, ph = plane_texels(nu, spacing), plane_texels(nv, spacing)
        ostr, d_ob, d_ovox = self._ray_occupancy(v, vi, d_records, d_occ, axis, spacing)
        ostr[2] = every_voxel  # the voxel pass then reads every texel (for the global buffer's write-back)
        d_is, d_fs, moved, a0, b0, width, height = tables
        run = max(1, min(len(ks), RUN_BYTES // (4 * pw * ph)))
        # + 8: a row's last voxel group reads past. The voxels' bilinear taps also read texels
        # no ray of the run wrote (weight 0): they must hold a finite depth, or 0 x inf is NaN
        d_depths = self._buffer("depths", 4 * (pw * ph * run + 8), fill=0.0)
        groups = -(-height // RAY_ROWS)  # a work-item follows RAY_ROWS rows of the lattice
        d_state = self._buffer("ray_state", 8 * RAY_ROWS * width * groups)
        # each run launches only the rays on the plane during it (half the lattice over a
        # sweep); one that enters later starts from this zero state, and one that has left
        # never returns (a ray's moves are monotone), so its state is no longer read
        cl.enqueue_fill_buffer(q, d_state, np.float32(0.0), 0, 8 * RAY_ROWS * width * groups)
        lay = np.array([layout[vb], r_off, nu, nv], np.int32)
        k_rays = self.k_rays[v.material.attenuation.exponent != 1.0, spacing]
        k_vox = self.k_voxels[every_voxel, with_global, spacing]
        e = np.eye(4, dtype=np.float32)
        self._tables.append(tables)  # alive until the queue has run the sweep
        for j0 in range(0, len(ks), run):
            j1 = min(len(ks), j0 + run)
            m = moved[j0:j1]
            g0 = max(0, (-7 - int(m[:, 0].max()) - a0) // 8)
            g1 = min(width // 8, (pw - 1 - int(m[:, 0].min()) - a0) // 8 + 1)
            r0 = max(0, -int(m[:, 1].max()) - b0)
            r1 = min(height, ph - 1 - int(m[:, 1].min()) - b0 + 1)
            r0, r1 = r0 // RAY_ROWS, -(-r1 // RAY_ROWS)  # in groups of rows
            k_rays(q, (g1 - g0, r1 - r0), (1, 1), d_records, np.int32(vi), d_r, d_depths, d_state, d_is, d_fs,
                   np.int32(j0), lay, np.array([a0, b0, width, j1], np.int32), d_ob, ostr, global_offset=(g0, r0))
            k_vox(q, (-(-nu // (16 * VOXEL_GROUPS)), nv, j1 - j0), None, d_records, np.int32(vi), d_depths,
                  d_tg, d_is, d_fs, np.int32(j0), lay, e[axis], e[ub], e[vb], lpos, *gargs, d_ovox, ostr)

    def _directional(self, packed, vi, li, lpos, d_records, d_rho, d_t, gargs, every_voxel, with_global, d_occ,
                     shadow_spacing, prepared):
        """Volume vi's sweep toward directional light li (lpos) into its transmittance
        grid d_t: along the index axis most aligned with the light (rays_directional), and
        near a switch of axes also along the next, the two grids blended (directional_sweeps);
        every_voxel, with_global as _columns'."""
        sweeps = directional_sweeps(lpos, packed.scene.volumes[vi])
        args = (packed, vi, li, lpos, d_records, d_rho)
        rest = (gargs, every_voxel, with_global, d_occ, shadow_spacing, prepared)
        self._directional_along(*args, *sweeps[0][0], d_t, *rest)
        if len(sweeps) == 2:
            (second, w), v = sweeps[1], packed.scene.volumes[vi]
            # a value in [0, 1] where the sweep writes nothing (unoccupied bricks), as the grid it blends into
            d_second = self._buffer("blend_transmittance", grid_bytes(packed), fill=1.0)
            self._directional_along(*args, *second, d_second, *rest)
            n = int(np.prod(v.shape))
            self.k_blend(self.gpu.queue, (n,), None, d_t, d_second, np.float32(w))

    def _directional_along(self, packed, vi, li, lpos, d_records, d_rho, axis, sign, d_t, gargs, every_voxel,
                           with_global, d_occ, shadow_spacing, prepared):
        """_directional's sweep along one index axis (and direction `sign`) into d_t."""
        q, v = self.gpu.queue, packed.scene.volumes[vi]
        nx, ny, nz = (int(d) for d in v.dims)
        nbytes = grid_bytes(packed)
        layout = self._layout(v, axis)
        if axis == 0:  # rho and transmittance with y fastest: index (z * nx + x) * ny + y
            d_r, r_off = self._buffer("rho_yx", nbytes), 0
            d_tg = self._buffer("transmittance_yx", nbytes, fill=1.0)
            if self._rho_yx != vi:
                self.k_transpose(q, (ny, nx, nz), self.gpu.rows((ny, nx, nz)), d_rho, np.int32(packed.offsets[vi]), d_r)
                self._rho_yx = vi
        else:
            d_r, r_off, d_tg = d_rho, int(packed.offsets[vi]), d_t
        self._columns(v, vi, prepared[li, vi, axis, sign], axis, slice_order(lpos, v, axis, sign), layout, r_off,
                      d_records, d_r, d_tg, lpos, gargs, every_voxel, with_global, d_occ, shadow_spacing)
        if axis == 0:
            self.k_transpose(q, (nx, ny, nz), self.gpu.rows((nx, ny, nz)), d_tg, np.int32(0), d_t)

    def _point_sweeps(self, packed, vi, lights: list[int], d_records, d_rho, occ, gargs, every_voxel: bool = False,
                      name: str = "point_transmittance", positions: np.ndarray | None = None,
                      reach: np.ndarray | None = None) -> dict:
        """Volume vi's sweeps toward the point lights `lights` (indices into packed.lights),
        every pyramid of every one in one launch (point_sweep.cl), each light into its own
        transmittance grid, in the buffer `name`: {light: PointGrid}. occ : the volumes'
        occupancy on the host (the slices each pyramid needs, point_slices); gargs : the
        global buffer's arguments (one light), or None for none; every_voxel: every voxel's
        transmittance written (the global buffer's write-back and a group's other members
        read it anywhere), else only where a sample with density can read it. positions:
        (k, 4) float32 world points (w = 1) that `lights` index instead, each the eye: the
        transmittance its rays see (eye extinction: eye_transmittance). reach: (8, 3) world
        points (a box's corners): with every_voxel, each pyramid sweeps only up to the
        slice beyond the farthest of them (the voxels past it are not written)."""
        toward_eye = positions is not None
        positions = packed.lights[:, 0] if positions is None else positions
        gpu, q, v = self.gpu, self.gpu.queue, packed.scene.volumes[vi]
        nx, ny, nz = (int(d) for d in v.dims)
        occ3 = volume_occupancy(packed, occ, vi) != 0
        plane = max((int(v.dims[b]) + 2) * (int(v.dims[c]) + 2) for b, c in map(plane_axes, range(3)))
        grid = round_up(4 * nx * ny * nz, 4096)  # bytes of a grid, aligned for a sub-buffer
        table, lidxs = [], []
        if reach is not None:  # the points in the volume's index space
            w2i = v.world_to_index()
            reach_idx = (reach @ w2i[:, :3].T + w2i[:, 3]).astype(np.float64)
        for slot, li in enumerate(lights):
            lpos = positions[li]
            lidx = light_in_index_space(lpos, v)
            lidxs.append(lidx)
            for axis, sign in sweep_passes(lpos, v):
                ks = slice_order(lpos, v, axis, sign)
                whole = gargs is not None or every_voxel
                j0, j1 = (0, len(ks)) if whole else point_slices(occ3, v.dims, lidx, axis, ks)
                if reach is not None and ks:  # up to the slice past the farthest point (a trilinear read's)
                    far = reach_idx[:, axis]
                    last = np.floor(far.max()) + 1 if sign > 0 else np.ceil(far.min()) - 1
                    j1 = min(j1, int(np.sum((np.array(ks) - last) * sign <= 0)))
                if j1 > j0:  # a light's grid, then its copy with y fastest (the pyramids along x)
                    table.append([axis, sign, ks[j0], j1 - j0, int(j0 == 0), slot, 4 * plane * len(table),
                                  (2 * slot + (axis == 0)) * grid // 4])
        # a value in [0, 1] where no sweep wrote (sweep.cl, transmittance)
        d_grids = self._buffer(name, 2 * grid * len(lights), fill=1.0)
        along_x = any(row[0] == 0 for row in table)
        if along_x and self._rho_yx != vi:
            self.k_transpose(q, (ny, nx, nz), gpu.rows((ny, nx, nz)), d_rho, np.int32(packed.offsets[vi]),
                             self._buffer("rho_yx", grid_bytes(packed)))
            self._rho_yx = vi
        if table:
            d_planes = self._buffer("point_planes", 16 * plane * len(table))
            d_table = gpu.to_device(np.array(table, np.int32))
            d_lights = gpu.to_device(np.array(lidxs, np.float32))
            self._tables.extend([d_table, d_lights])  # alive until the queue has run the sweep
            no_map = (np.zeros(4, np.float32),) * 4
            lpos, gmap, origin, eu, ev, res = ((positions[lights[0]], *gargs) if gargs is not None else
                                               (no_map[0], d_records, *no_map[1:], np.zeros(4, np.int32)))
            self.k_point(q, (len(table),), (1,), d_records, np.int32(vi), d_rho, self._buffer("rho_yx", 4), d_grids,
                         d_planes, d_table, d_lights,
                         np.int32(v.material.attenuation.exponent != 1.0 and not toward_eye), np.int32(toward_eye),
                         lpos, gmap, origin, eu, ev, res)
        out = {li: PointGrid(d_grids.get_sub_region(2 * slot * grid, grid), d_grids, slot)
               for slot, li in enumerate(lights)}
        copies = [d_grids.get_sub_region((2 * slot + 1) * grid, grid) for slot in range(len(lights))]
        # sub-buffers dropped before their commands have run lose their memory on PoCL
        self._tables.extend([*(g.buffer for g in out.values()), *copies])
        merged = np.ones_like(occ3) if every_voxel else occ3  # the bricks whose transmittance is read
        if along_x and merged.any():
            d_bricks = gpu.to_device(np.flatnonzero(merged.ravel()).astype(np.int32))
            self._tables.append(d_bricks)
            for slot, li in enumerate(lights):
                if any(row[0] == 0 and row[5] == slot for row in table):
                    self.k_point_merge(q, *self._brick_launch(int(merged.sum())), d_records, np.int32(vi),
                                       copies[slot], out[li].buffer, d_bricks, lidxs[slot])
        return out

    def eye_transmittance(self, packed: PackedScene, d_records, d_rho, occ: np.ndarray, eye: np.ndarray,
                          reach: np.ndarray | None = None):
        """The transmittance from the eye at `eye` ((3,) world) to every voxel of every volume
        that absorbs (eye extinction > 0), each through its own density only (optical
        depths add: a ray's is the product over the volumes), by the point sweep with the
        eye as its light (point_sweep.cl, toward_eye): (buffer of float32 grids, {volume:
        float index of its (nz, ny, nx) grid in it}). occ: the volumes' occupancy on the host.
        reach: (8, 3) world corners of a box: the voxels read are those no farther from the
        eye than it (bolts' records, and their rays' box exits on the way to them); the
        sweeps stop a slice past it (_point_sweeps)."""
        import pyopencl as cl
        vols = packed.scene.volumes
        absorbing = [vi for vi, v in enumerate(vols) if absorbs(v)]
        where = np.array([[*np.asarray(eye, np.float32), 1.0]], np.float32)
        self._rho_yx = None  # the y-fastest copy may hold another frame's density
        grids = {vi: self._point_sweeps(packed, vi, [0], d_records, d_rho, occ, None, True, f"eye{k}", where,
                                        reach)[0] for k, vi in enumerate(absorbing)}
        if len(grids) == 1:
            (vi, grid), = grids.items()
            return grid.buffer, {vi: 0}
        d_all = self._buffer("eye_transmittance", 4 * max(packed.nvox, 1))
        for vi, grid in grids.items():
            cl.enqueue_copy(self.gpu.queue, d_all, grid.buffer, dst_offset=4 * int(packed.offsets[vi]),
                            byte_count=4 * int(np.prod(vols[vi].shape)))
        return d_all, {vi: int(packed.offsets[vi]) for vi in grids}

    def _shade_points(self, packed, vi, lights: list[int], point_t: dict, d_records, d_rho, d_shaded, occ,
                      eye4, ms, d_sums, thick: bool) -> None:
        """The light of point lights `lights` (indices into packed.lights, swept side by side
        by _point_sweeps: point_t) added to volume vi's records over its occupied bricks,
        POINT_SHADE_LIGHTS lights a pass (point_sweep.cl, sweep_shade_points): the records
        are read and written once for them all, and each light costs its phase alone. ms, d_sums:
        multiple scattering and its octaves' sum table on the device (run); `thick`: each light's
        transmittance eye-weighted (RenderSettings.thick_voxels)."""
        lights = [li for li in lights if (li, vi) in point_t]
        occ3 = volume_occupancy(packed, occ, vi) != 0
        if not lights or not occ3.any():
            return
        v, m = packed.scene.volumes[vi], packed.scene.volumes[vi].material
        d_bricks = self.gpu.to_device(np.flatnonzero(occ3.ravel()).astype(np.int32))
        self._tables.append(d_bricks)
        grid = round_up(4 * int(np.prod(v.shape)), 4096)
        for c in range(0, len(lights), POINT_SHADE_LIGHTS):
            group = lights[c:c + POINT_SHADE_LIGHTS]
            k = self.gpu.kernel("point_sweep.cl", "sweep_shade_points",
                                {**POINT_DEFINES, "POINT_LIGHTS": len(group), "LOBES": len(m.phase.lobes),
                                 "SURFACE": int(m.Kd > 0 or m.Ks > 0), "OCTAVES": min(ms.octaves, 2),
                                 "THICK": int(thick)})
            rows = np.array([row for li in group for row in packed.lights[li]], np.float32)
            d_lights = self.gpu.to_device(rows)
            self._tables.append(d_lights)
            # the group's grids lie 2 grids apart (_point_sweeps: each light's, then its copy)
            d_grids, slot = point_t[group[0], vi].parent, point_t[group[0], vi].slot
            assert [point_t[li, vi].slot for li in group] == list(range(slot, slot + len(group)))
            k(self.gpu.queue, *self._brick_launch(int(occ3.sum())), d_records, np.int32(vi), d_rho, d_grids,
              np.int32(2 * slot * grid // 4), np.int32(2 * grid // 4), d_shaded, d_bricks, d_lights, eye4,
              ms.packed(), d_sums)

    def transmittance(self, packed: PackedScene):
        """The transmittance grid of the last volume and light swept, (nz, ny, nx) float32
        (with run(shade=False): of the one volume toward the one light). Right wherever a
        sample can read density; elsewhere (unoccupied bricks) a value in [0, 1] from before."""
        return self._buffer("transmittance", grid_bytes(packed), fill=1.0)

    def eye_weighted(self, packed: PackedScene, vi: int, d_records, d_rho, d_t, eye: np.ndarray,
                     occ: np.ndarray):
        """Volume vi's transmittance grid d_t as the shading takes it toward the eye at `eye`
        (sweep.cl, sweep_eye_weighted: the light seen through optically thick voxels), on its
        occupied bricks (occ: the volumes' occupancy, one byte per brick); elsewhere what
        the buffer held (a value in [0, 1], read by no sample with density). (nz, ny, nx)
        float32. Made for every frame and light: it depends on the eye, which the sweep does
        not."""
        d_out = self._buffer("eye_weighted", grid_bytes(packed), fill=1.0)
        bricks = np.flatnonzero(volume_occupancy(packed, occ, vi).ravel()).astype(np.int32)
        if len(bricks):
            d_bricks = self.gpu.to_device(bricks)
            self._tables.append(d_bricks)  # alive until the queue has run the pass
            self.k_eye_weighted(self.gpu.queue, *self._brick_launch(len(bricks)), d_records, np.int32(vi), d_rho,
                                d_t, d_out, d_bricks, np.array([*eye, 1.0], np.float32))
        return d_out

    def _clear_unswept(self, packed: PackedScene, d_shaded, records, swept: list[int]) -> None:
        """Zero the records of the volumes no light sweeps (swept_by_lights), once while
        the buffer and the grids' layout (`records`) are the same: nothing else writes them."""
        import pyopencl as cl
        unswept = tuple(vi for vi in range(len(packed.scene.volumes)) if vi not in swept)
        if self._cleared == (records, unswept):
            return
        for vi in unswept:
            start, end = (int(x) for x in packed.offsets[vi:vi + 2])
            cl.enqueue_fill_buffer(self.gpu.queue, d_shaded, np.float32(0.0), 16 * start, 16 * (end - start))
        self._cleared = (records, unswept)

    def run(self, packed: PackedScene, d_records, d_rho, d_shaded, eye: np.ndarray, d_occ, occ,
            shade: bool = True, shadow_spacing: int = 1, state=None, multiple_scattering=SINGLE,
            thick_voxels: bool = False) -> bool:
        """d_records : VOLUME_DTYPE records; d_rho : (nvox,) float32; d_shaded : (nvox, 4)
        float32, written where bricks are occupied. eye : (3,)
        camera position (the view direction of each voxel). d_occ : (total bricks,) uint8 on
        the device, the volumes' occupancy (Compositor.occupancy); occ() : the same on the
        host, called only where the host needs it (shading), as it may wait for the device.
        shade=False: sweep only, no shading pass (RenderSettings.shading "ray": the
        compositor lights the samples), d_shaded untouched. shadow_spacing: voxels between a
        directional light's rays (RenderSettings). multiple_scattering: the shading's octaves
        (RenderSettings, render/multiscatter.py). thick_voxels: each light's transmittance
        eye-weighted before it shades (eye_weighted; RenderSettings). state: None, or an object that is the
        same exactly while d_rho's contents are (Renderer.upload): when it, the records,
        lights and settings (and with shade, eye) are those of the last run, and the output
        buffers the same, that run's result is still there and nothing is enqueued.
        Returns True then, False when it swept."""
        inputs = None if state is None else (
            state, d_rho, packed.records.tobytes(), packed.lights.tobytes(), packed.ambient.tobytes(), shade,
            shadow_spacing, eye.tobytes() if shade else None, d_shaded if shade else self.transmittance(packed),
            multiple_scattering if shade else None, thick_voxels and shade)
        if inputs is not None and inputs == self._result_of:
            return True
        self._result_of = None  # until this sweep is enqueued whole
        self._sweep(packed, d_records, d_rho, d_shaded, eye, d_occ, occ, shade, shadow_spacing, multiple_scattering,
                    thick_voxels)
        self._result_of = inputs
        return False

    def _sweep(self, packed, d_records, d_rho, d_shaded, eye, d_occ, occ, shade, shadow_spacing, ms, thick):
        import pyopencl as cl
        gpu, q = self.gpu, self.gpu.queue
        self._tables.clear()
        self.prepare(packed, shadow_spacing)
        prepared = self._prepared
        vols = packed.scene.volumes
        if not vols:
            self._zero_layout = None
            return
        # Every record a sweep does not shade is one of an empty brick (density 0), and one
        # whose brick is still empty needs no clearing if the buffer and the grids' layout
        # are the same as last frame's (a still cloud, or a camera moving around one,
        # clears nothing after its first frame).
        records = (d_shaded, tuple((int(o), tuple(v.dims)) for o, v in zip(packed.offsets, vols)))
        known = self._zero_bricks if self._zero_layout == records else None
        kept_state = self._zero_layout, self._zero_bricks
        self._zero_layout = None  # until this sweep is enqueued whole
        swept = [vi for vi, v in enumerate(vols) if swept_by_lights(v)]
        self._clear_unswept(packed, d_shaded, records, swept)
        if len(packed.lights) == 0:
            for vi in swept:
                self.k_init(q, *self._grid_launch(vols[vi]), d_records, np.int32(vi), d_rho, d_shaded, packed.ambient)
            self._zero_layout, self._zero_bricks = records, occ() == 0
            return
        occluders = [i for i, v in enumerate(vols) if v.material.occludes]
        # the global buffer only matters when one box can shadow another
        use_global = len(swept) > 1 and bool(occluders)
        points = [li for li, (lpos, _) in enumerate(packed.lights) if lpos[3] != 0]
        # (groups' partner passes and the point sweeps read it too)
        occ = occ() if shade or use_global or points else None
        d_t = self.transmittance(packed)
        self._rho_yx = None  # the volume whose rho the y-fastest copy holds
        eye4 = np.array([*eye, 1.0], np.float32)
        ms_row = ms.packed()
        # the octaves' sum, once a frame (kernels/shade.h, octave_sum)
        d_sums = gpu.to_device(ms.sum_table([v.material.phase for v in vols]))
        self._tables.append(d_sums)  # alive until the queue has run the sweep
        # A sparse volume is shaded on its occupied bricks only and its other records are
        # cleared (docs/pocl-notes.md). A brick-shaped launch costs more per voxel than rows,
        # so a dense volume is shaded whole.
        sparse = {}  # volume -> (its occupied bricks' list on the device, their count)
        for vi, (a, b) in enumerate(zip(packed.occ_offsets[:-1], packed.occ_offsets[1:]) if shade else []):
            flags = occ[a:b] != 0
            if vi not in swept:
                continue
            if flags.mean() >= SPARSE_OCCUPANCY:
                continue
            clear = ~flags if known is None else ~flags & ~known[a:b]
            full, empty = (gpu.to_device(np.flatnonzero(f).astype(np.int32)) if f.any() else None
                           for f in (flags, clear))
            self._tables.extend([full, empty])  # alive until the queue has run the sweep
            sparse[vi] = (full, int(flags.sum()))
            if empty is not None:
                self.k_clear(q, *self._brick_launch(int(clear.sum())), d_records, np.int32(vi), d_shaded,
                             empty)
        # without a global buffer each volume's point lights are swept side by side, one launch
        point_t = {} if use_global or not points else {
            (li, vi): t for vi in swept for li, t in self._point_sweeps(packed, vi, points, d_records, d_rho, occ,
                                                                          None).items()}

        def sweep_volume(li, vi, lpos, gargs, d_out, from_global, every_voxel, name="point_transmittance"):
            """Volume vi's transmittance toward light li: times the global buffer gargs holds
            where from_global (a point light's borders read it, a directional light's voxels
            multiply it in), every voxel written where every_voxel (else only those a sample
            with density can read). Returns its grid (voxel (0, 0, 0) at 0): d_out for a
            directional light, a point light's own (in the buffer `name`, _point_sweeps)."""
            if lpos[3] == 0:
                self._directional(packed, vi, li, lpos, d_records, d_rho, d_out, gargs, every_voxel, from_global,
                                  d_occ, shadow_spacing, prepared)
                return d_out
            return self._point_sweeps(packed, vi, [li], d_records, d_rho, occ, gargs if from_global else None,
                                      every_voxel, name)[li].buffer

        def write_back(vi, d_own, gm, d_g, lpos, multiply):
            w, h, faces = (int(x) for x in gm.res[:3])
            self.k_writeback(q, (-(-w // 8), h, faces), None, d_records, np.int32(vi),
                             d_own, d_rho, d_g, lpos, gm.origin, gm.eu, gm.ev, gm.res, np.int32(multiply))

        def shade_volume(li, vi, lpos, lpow, d_tl):
            if thick:
                d_tl = self.eye_weighted(packed, vi, d_records, d_rho, d_tl, eye, occ)
            m = vols[vi].material
            k_shade = self.k_shade(ms.octaves, li == 0, len(m.phase.lobes), m.Kd > 0 or m.Ks > 0, vi in sparse)
            if vi not in sparse:
                k_shade(q, *self._grid_launch(vols[vi]), d_records, np.int32(vi), d_rho, d_tl, d_shaded,
                        d_records, lpos, lpow, eye4, packed.ambient, ms_row, d_sums)  # (no brick list: any buffer)
            elif sparse[vi][1]:
                k_shade(q, *self._brick_launch(sparse[vi][1]), d_records, np.int32(vi), d_rho, d_tl, d_shaded,
                        sparse[vi][0], lpos, lpow, eye4, packed.ambient, ms_row, d_sums)

        for li, (lpos, lpow) in enumerate(packed.lights):
            gm = global_map(packed, lpos, occluders if use_global else [])
            d_g = gpu.empty(4 * gm.size)
            cl.enqueue_fill_buffer(q, d_g, np.float32(1.0), 0, 4 * gm.size)
            gargs = (d_g, gm.origin, gm.eu, gm.ev, gm.res)
            z = np.zeros(4, np.float32)
            no_global = (d_g, z, z, z, np.array([1, 1, 1, 0], np.int32))  # a buffer of transmittance 1
            shadowed = False  # whether a box has written the global buffer yet
            for group in (sweep_groups(packed, lpos, swept) if use_global else [[vi] for vi in swept]):
                if len(group) == 1:
                    vi, = group
                    # a point light's pyramids: swept already where the lights go together
                    d_tl = point_t[li, vi].buffer if (li, vi) in point_t else \
                        sweep_volume(li, vi, lpos, gargs, d_t, use_global, use_global)
                    if use_global and vols[vi].material.occludes:
                        write_back(vi, d_tl, gm, d_g, lpos, False)
                        shadowed = True
                    if shade and not ((li, vi) in point_t and li > 0):  # point lights shade together, below
                        shade_volume(li, vi, lpos, lpow, d_tl)
                    continue
                # Boxes that share volume (sweep_groups): each swept with its
                # own extinction only, then each voxel takes the others' transmittance where
                # its light ray leaves them (sweep.cl, sweep_partner) and the global buffer's;
                # the buffer takes the group's after all of it is lit (optical depths add).
                # (each starts at 1 where its sweep writes nothing: copied into d_t, it must hold a
                # transmittance there, as d_t does)
                owns = [sweep_volume(li, vi, lpos, no_global, self._buffer(f"own{k}", 4 * int(np.prod(vols[vi].shape)),
                                                                           fill=1.0),
                                     False, True, f"point_own{k}") for k, vi in enumerate(group)]
                for vi, d_own in zip(group, owns):
                    v = vols[vi]
                    if shadowed:  # by boxes swept before the group
                        self.k_global_shadow(q, *self._grid_launch(v), d_records, np.int32(vi), d_own, d_t, lpos,
                                             *gargs)
                    else:
                        cl.enqueue_copy(q, d_t, d_own, byte_count=4 * int(np.prod(v.shape)))
                    for ci, d_c in zip(group, owns):
                        if ci == vi or not vols[ci].material.occludes:
                            continue
                        # the bricks with density (the only voxels whose transmittance is read)
                        # that ci can shadow
                        bricks = shadow_bricks(v, vols[ci], lpos, volume_occupancy(packed, occ, vi))
                        if len(bricks):
                            d_bricks = gpu.to_device(bricks)
                            self._tables.append(d_bricks)  # alive until the queue has run the sweep
                            self.k_partner(q, (OCC_BRICK, OCC_BRICK * len(bricks)), (OCC_BRICK, OCC_BRICK), d_records,
                                           np.int32(vi), np.int32(ci), d_c, d_rho, d_t, lpos, d_bricks)
                    if shade:
                        shade_volume(li, vi, lpos, lpow, d_t)
                for vi, d_own in zip(group, owns):
                    if vols[vi].material.occludes:
                        write_back(vi, d_own, gm, d_g, lpos, True)
                        shadowed = True
        if shade:
            for vi in swept:
                self._shade_points(packed, vi, [li for li in points if li > 0], point_t, d_records, d_rho, d_shaded,
                                   occ, eye4, ms, d_sums, thick)
            self._zero_layout, self._zero_bricks = records, occ == 0
        else:  # the records are as the last shading pass left them
            self._zero_layout, self._zero_bricks = kept_state
