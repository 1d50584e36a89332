"""Owner of kernels/composite.cl: front-to-back compositing toward the camera at the
volumes' own resolution, then the warp to the output image. Two ways, one result:

- "slices": shear-warp (Lacroute and Levoy 1994) for a scene of one volume seen from
  outside: object order, plane by plane across the principal axis, like the light sweep,
  8 pixels per work-item (SIMD on a CPU).
- "rays": one eye ray per composite pixel through every volume (overlaps summed); any scene.

RenderSettings.composite picks one (composite_plan); "auto" takes "slices" where its plan
exists.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .context import round_up
from .gpu_scene import OCC_BRICK, PackedScene, brick_strides, plane_axes, volume_occupancy
from .settings import RenderSettings, aov_layers


# Compositing samples `pixels_per_voxel` per voxel where a box is nearest the eye, and the
# perspective spreads them over its far side; seen from close by, the far side is much
# farther: it keeps at least this fraction of them (a camera 0.02 from a box's face sampled
# it at 1 x 1 pixels, 78 % off raytrace: docs/accuracy.md).
FAR_SAMPLING = 0.5


def composite_resolution(packed: PackedScene, settings: RenderSettings) -> tuple[int, int]:
    """(w, h) of the composite: ``pixels_per_voxel`` samples per voxel footprint at the
    nearest point of the nearest box (or at FAR_SAMPLING of its farthest corner's distance,
    whichever is farther), never more than the output has pixels.

    A voxel of size s at distance z subtends s / z radians; an output pixel subtends about
    2 tan(fov_y / 2) / height. Compositing costs per sample, so this keeps frame time flat
    as the output grows past the volume's own resolution.
    """
    cam = packed.scene.camera
    if settings.pixels_per_voxel == 0 or not packed.scene.volumes:
        return cam.width, cam.height
    pixel = 2 * np.tan(np.radians(cam.fov_y) / 2) / cam.height
    voxel = np.inf
    for v in packed.scene.volumes:
        dist = v.distance(cam.position)
        if dist == 0:
            return cam.width, cam.height
        far = np.linalg.norm(v.corners() - cam.position, axis=1).max()
        voxel = min(voxel, v.voxel_size.min() / max(dist, FAR_SAMPLING * far))
    scale = min(1.0, settings.pixels_per_voxel * pixel / voxel)
    return max(1, int(np.ceil(cam.width * scale))), max(1, int(np.ceil(cam.height * scale)))


# The slice compositor's planes may sit at most this far apart along a ray, in voxels along
# the principal axis per unit of ray (1 / cos of the angle to it): beyond, "auto" marches
# rays. Up to it, slices were as accurate as rays against a converged raytrace
# (docs/pocl-notes.md).
MAX_SLICE_OBLIQUITY = 4.0
# Where the two best axes' qualities (slice_plan: the smallest cosine of a ray to the box
# with the axis) are closer than this, the frame blends their composites: switching axes
# moves every ray's samples at once, a pop between frames of a moving camera (the error
# changed by 5.3 % at the switch, 0.8-1.9 % a frame elsewhere: docs/accuracy.md); 3 degrees
# of orbit either side of the switch for a box seen from twice its size.
BLEND_BAND = 0.08
# Intermediate pixels across the box's face at least (a 1x1x1 grid at pixels_per_voxel 0.7
# was sampled only on its edges and beyond them: an empty frame)
MIN_SLICE_SAMPLES = 4
MAX_INTERMEDIATE = 8192  # pixels per side of the intermediate image
PLANES_PER_LAUNCH = 8    # planes a launch of the slice compositor (kernels/composite.cl, -D)
OCTAVE_PLANES = 11       # the slice compositor's first plane of multiple-scattering octaves (composite.cl)


@dataclass
class SlicePlan:
    """Geometry of the shear-warp composite of one volume (kernels/composite.cl,
    composite_plane and warp_slices), all in the volume's continuous index space.

    axis, ub, vb : principal axis and in-plane axes. base : the base plane's coordinate
    along axis (the box face nearest the eye). eye : (3,) = (e_u, e_v, e_a).
    texel : (4,) = (u0, du, v0, dv): intermediate pixel (i, k) is the ray through base point
    (u0 + i du, v0 + k dv). size : (w, h) of the intermediate image, w a multiple of 8.
    positions : (m,) plane coordinates along axis, front to back.
    ftab : (m, 8) float32 and itab : (m, 8) int32, the kernel's per-plane tables.
    layout : (4,) int32 = (su, sv, nu, nv), in-plane voxel strides and sizes.
    q0, q1 : (4,) float32, the squared world length of pixel (i, k)'s segment between
    planes is q0.x + q0.y i + q0.z k + q1.x i^2 + q1.y i k + q1.z k^2.
    k_lo : (m,) int, the slice below each plane (the one above weighs ftab[:, 4]).
    trilinear : some plane is not at voxel centres (step != 1).
    blend : None, or (the plan along the second-best axis, its weight in the frame): near
        the switch between two axes the frame is (1 - weight) this plan's + weight that one's.
    """

    axis: int
    ub: int
    vb: int
    base: float
    eye: np.ndarray
    texel: np.ndarray
    size: tuple[int, int]
    positions: np.ndarray
    ftab: np.ndarray
    itab: np.ndarray
    layout: np.ndarray
    q0: np.ndarray
    q1: np.ndarray
    k_lo: np.ndarray
    trilinear: bool
    blend: tuple | None = None

    def rows(self, occ: np.ndarray | None) -> np.ndarray:
        """(m, 2) int: the intermediate rows [k0, k1) each plane composites, given the
        volume's (nbz, nby, nbx) occupancy (None: all rows). Elsewhere on the plane the
        taps read only empty voxels, which leave a pixel as it is; k1 <= k0: skip the plane."""
        m, h = len(self.positions), self.size[1]
        out = np.tile([0, h], (m, 1))
        if occ is None:
            return out
        # (slab along axis, v brick): numpy's (z, y, x) order keeps the in-plane axes
        # descending, v first
        per_v = np.moveaxis(occ.astype(bool), 2 - self.axis, 0).any(axis=2)
        k_hi = np.where(self.ftab[:, 4] != 0, self.k_lo + 1, self.k_lo)
        occupied = per_v[self.k_lo // OCC_BRICK] | per_v[k_hi // OCC_BRICK]   # (m, v bricks)
        some = occupied.any(axis=1)
        first = np.argmax(occupied, axis=1)
        last = occupied.shape[1] - 1 - np.argmax(occupied[:, ::-1], axis=1)
        # a brick's flag covers voxels one beyond it; taps reach one voxel further
        lo, hi = OCC_BRICK * first - 2.0, OCC_BRICK * (last + 1) + 1.0
        av, bv = self.ftab[:, 2].astype(np.float64), self.ftab[:, 3].astype(np.float64)
        out[:, 0] = np.clip(np.floor((lo - av) / bv), 0, h)
        out[:, 1] = np.clip(np.ceil((hi - av) / bv) + 1, 0, h)
        out[~some] = 0
        return out


def slice_plan(packed: PackedScene, settings: RenderSettings) -> SlicePlan | None:
    """The shear-warp plan of the scene, or None where it does not apply: not exactly one
    volume, the eye inside its box along every axis, rays more oblique to the principal
    axis than MAX_SLICE_OBLIQUITY, or pixels_per_voxel 0 (compositing per output pixel).

    The principal axis is the one, of those the eye lies outside of, most aligned with
    every ray to the box; within BLEND_BAND of the next one, the plan blends in that axis's
    (SlicePlan.blend, blend_weight). Planes are `step` voxels apart along it (evened out over the
    box), at voxel centres when step is 1. Intermediate pixels are `pixels_per_voxel` per
    voxel on the base plane whatever the output's size (clamped to the output's pixels, an
    intermediate image where the grid is finer than them lost the detail between its
    samples: docs/accuracy.md); the warp reads it at each output pixel's centre, a point
    sample as raytrace's.
    """
    scene = packed.scene
    if len(scene.volumes) != 1 or settings.pixels_per_voxel == 0:
        return None
    vol, cam = scene.volumes[0], scene.camera
    n = vol.dims.astype(np.float64)
    w2i = vol.world_to_index().astype(np.float64)
    e = w2i[:, :3] @ cam.position + w2i[:, 3]
    r = vol.corners() @ w2i[:, :3].T + w2i[:, 3] - e   # eye to the box corners, index space
    quality = {a: float(np.min(np.abs(r[:, a]) / np.linalg.norm(r, axis=1))) for a in range(3)
               if not -0.5 <= e[a] <= n[a] - 0.5}
    ranked = sorted((a for a in quality if quality[a] >= 1.0 / MAX_SLICE_OBLIQUITY), key=lambda a: -quality[a])
    plan = _plan_along(packed, settings, ranked[0], e, r) if ranked else None
    if plan is not None and len(ranked) > 1 and quality[ranked[0]] - quality[ranked[1]] < BLEND_BAND:
        other = _plan_along(packed, settings, ranked[1], e, r)
        if other is not None:
            plan.blend = (other, blend_weight(quality[ranked[0]] - quality[ranked[1]]))
    return plan


def blend_weight(gap: float, band: float | None = None) -> float:
    """The second-best axis's weight in the frame (SlicePlan.blend) where its quality is
    `gap` below the best's: 1/2 where they tie, falling smoothly (C1) to 0 at `band`
    (BLEND_BAND; the light sweep's axes: render/sweep.py, sweep_blend)."""
    band = BLEND_BAND if band is None else band
    if band <= 0:
        return 0.0
    x = min(max(gap / band, 0.0), 1.0)
    return 0.5 * (1.0 - x * x * (3.0 - 2.0 * x))


def _plan_along(packed: PackedScene, settings: RenderSettings, axis: int, e: np.ndarray,
                r: np.ndarray) -> SlicePlan | None:
    """slice_plan's plan with principal axis `axis`, the eye at e and the rays to the box's
    corners r (index space); None where its intermediate image would be too large."""
    vol = packed.scene.volumes[0]
    n = vol.dims.astype(np.float64)
    ub, vb = plane_axes(axis)
    sign = 1.0 if e[axis] < 0 else -1.0
    base = -0.5 if sign > 0 else n[axis] - 0.5
    proj = e + r * ((base - e[axis]) / r[:, axis])[:, None]   # the corners on the base plane
    vox = vol.voxel_size.astype(np.float64)
    # world size of an intermediate pixel, on the base plane; the far face's samples are
    # farther apart by the perspective: at most 1 / FAR_SAMPLING times
    spread = abs(n[axis] - 1 - base - e[axis]) / abs(base - e[axis])  # the far face's distance over the base's
    size_w = vox.min() / settings.pixels_per_voxel * min(1.0, 1.0 / (FAR_SAMPLING * spread))
    lo_u, hi_u, lo_v, hi_v = proj[:, ub].min(), proj[:, ub].max(), proj[:, vb].min(), proj[:, vb].max()
    # a box a few voxels across: intermediate pixels as large as it fall beside its voxels
    size_w = min(size_w, min((hi_u - lo_u) * vox[ub], (hi_v - lo_v) * vox[vb]) / MIN_SLICE_SAMPLES)
    du, dv = size_w / vox[ub], size_w / vox[vb]
    w = round_up(int(np.ceil((hi_u - lo_u) / du)) + 3, 8)  # an empty pixel beyond each side
    h = int(np.ceil((hi_v - lo_v) / dv)) + 3
    if max(w, h) > MAX_INTERMEDIATE:
        return None
    u0, v0 = lo_u - du, lo_v - dv
    na = int(n[axis])
    m = int(np.ceil(na / settings.step))
    hstep = na / m
    positions = base + sign * (np.arange(m) + 0.5) * hstep
    scale = (positions - e[axis]) / (base - e[axis])
    ftab = np.zeros((m, 8), np.float32)
    ftab[:, 0] = e[ub] + (u0 - e[ub]) * scale
    ftab[:, 1] = du * scale
    ftab[:, 2] = e[vb] + (v0 - e[vb]) * scale
    ftab[:, 3] = dv * scale
    at = np.clip(positions, 0, na - 1)
    k_lo = np.floor(at).astype(np.int64)
    ftab[:, 4] = at - k_lo     # 0 on the last slice, whose step to the next is 0
    strides = np.array([1, vol.dims[0], vol.dims[0] * vol.dims[1]], np.int64)
    itab = np.zeros((m, 8), np.int32)
    itab[:, 0] = int(packed.offsets[0]) + k_lo * strides[axis]
    itab[:, 1] = np.where(k_lo < na - 1, strides[axis], 0)
    itab[:, 2] = k_lo
    # the cubic filter's slices k_lo - 1 .. k_lo + 2, clamped to the grid, as steps from k_lo
    itab[:, 4:] = (np.clip(k_lo[:, None] + np.arange(-1, 3), 0, na - 1) - k_lo[:, None]) * strides[axis]
    i2w = vol.index_to_world()[:, :3].astype(np.float64)
    per = hstep / abs(base - e[axis])        # ray length per unit of (b - e), plane to plane
    ftab[:, 5] = scale / per                 # a plane's distance from the eye along a ray per unit of ds
    ea, eu, ev = np.eye(3)[axis], np.eye(3)[ub], np.eye(3)[vb]
    g0 = i2w @ ((u0 - e[ub]) * eu + (v0 - e[vb]) * ev + (base - e[axis]) * ea) * per
    gu, gv = i2w @ (du * eu) * per, i2w @ (dv * ev) * per
    q0 = np.array([g0 @ g0, 2 * g0 @ gu, 2 * g0 @ gv, 0.0], np.float32)
    q1 = np.array([gu @ gu, 2 * gu @ gv, gv @ gv, 0.0], np.float32)
    return SlicePlan(axis, ub, vb, float(base), np.array([e[ub], e[vb], e[axis]]),
                     np.array([u0, du, v0, dv]), (w, h), positions, ftab, itab,
                     np.array([strides[ub], strides[vb], vol.dims[ub], vol.dims[vb]], np.int32), q0, q1,
                     k_lo, bool(np.any(ftab[:, 4] != 0)))


def composite_plan(packed: PackedScene, settings: RenderSettings) -> SlicePlan | None:
    """How settings.composite composites the scene: the slice plan, or None for rays
    ("auto": slices where they apply)."""
    plan = None if settings.composite == "rays" else slice_plan(packed, settings)
    if plan is None and settings.composite == "slices":
        raise ValueError("composite = 'slices' needs one volume seen from outside its box, rays "
                         f"within {MAX_SLICE_OBLIQUITY} voxels per plane and pixels_per_voxel > 0; "
                         "use 'auto' or 'rays'")
    return plan


def ray_shading(packed: PackedScene, settings: RenderSettings, plan: SlicePlan | None) -> bool:
    """Whether settings.shading lights the samples in the slice compositor ("ray"): then
    the light sweep leaves its transmittance grid and skips the shading pass (half the
    benchmark grid's sweep: docs/pocl-notes.md), and the compositor applies the light's
    irradiance, albedo and phase once per eye ray. That needs the phase constant along a
    ray: one directional light (the slice plan already means one volume), no surface terms
    (their normals vary per sample)."""
    lights = packed.lights
    fits = (plan is not None and len(lights) == 1 and lights[0, 0, 3] == 0
            and not any(v.material.Kd > 0 or v.material.Ks > 0 for v in packed.scene.volumes))
    if settings.shading == "ray" and not fits:
        raise ValueError("shading = 'ray' needs slice compositing, one directional light and no surface "
                         "terms (Kd = Ks = 0); use 'auto' or 'voxel'")
    return fits and settings.shading != "voxel"


def occupancy_channels(packed: PackedScene, vi: int) -> list[tuple[int, float]]:
    """The grids that decide volume vi's occupancy: (float offset in the channel buffer,
    threshold) for its density (above 0) and for each channel its emission reads, above the
    value at and below which it emits nothing (render/emission.py, Emission.thresholds); the
    emission channel's three components each. At least one: a volume without a density
    channel has zeros there."""
    v = packed.scene.volumes[vi]
    places = {"density": int(packed.offsets[vi]), **packed.places[vi]}
    n = int(np.prod(v.shape))
    out = [(places["density"], 0.0)]
    for name, above in v.material.emission.thresholds().items():
        if name != "density":
            out += [(places[name] + c * n, above) for c in range(3 if name == "emission" else 1)]
    return out


def blended(first, prepare_second, weight: float):
    """The composite (1 - weight) first's + weight second's (SlicePlan.blend): first() and
    prepare_second()() return (rgba, (w, h), AOV layers or None) as Compositor._slices's
    functions; the depth layer is the heavier one's (depth is not blended)."""
    def run():
        a, size, la = first()
        b, _, lb = prepare_second()()
        rgba = ((1.0 - weight) * a + weight * b).astype(np.float32)
        if la is None:
            return rgba, size, None
        layers = {name: ((1.0 - weight) * la[name] + weight * lb[name]).astype(np.float32) for name in la}
        layers["depth"] = la["depth"] if weight <= 0.5 else lb["depth"]
        return rgba, size, layers
    return run


class Kernels:
    """The kernels of composite.cl built with or without AOVS (kernels/march.h: emission,
    scattering and depth kept apart for the frame's AOV layers)."""

    def __init__(self, gpu, aovs: bool):
        kernel = lambda name: gpu.kernel("composite.cl", name, {"PLANES_PER_LAUNCH": PLANES_PER_LAUNCH,
                                                                "AOVS": int(aovs)})
        self.composite = kernel("composite")
        self.warp = kernel("warp")
        self.occ_x, self.occ_y, self.occ_z = (kernel(f"occupancy_{a}") for a in "xyz")
        self.plane = {(tri, shade, emit): kernel(f"composite_plane_{'trilinear' if tri else 'bilinear'}"
                                                 f"{'_shade' if shade else ''}{'_emit' if emit else ''}")
                      for tri in (False, True) for shade in (False, True) for emit in (False, True)}
        self.ray_light = kernel("composite_ray_light")
        self.warp_slices = kernel("warp_slices")
        self.interleave = kernel("interleave_rgbt")


class Compositor:
    def __init__(self, gpu):
        self.gpu = gpu
        self._kernels = {False: Kernels(gpu, False)}  # with AOVS: built when first asked for

    def kernels(self, aovs: bool) -> Kernels:
        if aovs not in self._kernels:
            self._kernels[aovs] = Kernels(self.gpu, aovs)
        return self._kernels[aovs]

    def occupancy(self, packed: PackedScene, d_records, d_rho, d_occ=None, written=()):
        """(total bricks,) uint8 on the device: which bricks of each volume hold anything
        the medium absorbs, scatters or emits (empty-space skipping for compositing and the
        raytrace reference): occupancy_channels' channels above their thresholds. Into
        d_occ if given (a new buffer if not), where the volumes in `written` already are
        (their channel providers wrote them)."""
        gpu = self.gpu
        if d_occ is None:
            d_occ = gpu.empty(max(1, int(packed.occ_offsets[-1])))
        for vi, v in enumerate(packed.scene.volumes):
            if vi in written:
                continue
            nbx, nby, nbz = (int(x) for x in packed.records[vi]["occ"])
            ny, nz = int(v.dims[1]), int(v.dims[2])
            d_mx, d_mxy = gpu.kept("occupancy.x", nbx * ny * nz), gpu.kept("occupancy.xy", nbx * nby * nz)
            k = self.kernels(False)
            for i, (at, above) in enumerate(occupancy_channels(packed, vi)):
                k.occ_x(gpu.queue, (ny, nz), gpu.rows((ny, nz)), d_records, np.int32(vi), d_rho, np.int32(at),
                             np.float32(above), np.int32(i > 0), d_mx)
            k.occ_y(gpu.queue, (nbx, nby, nz), gpu.rows((nbx, nby, nz)), d_records, np.int32(vi), d_mx, d_mxy)
            k.occ_z(gpu.queue, (nbx, nby, nbz), gpu.rows((nbx, nby, nbz)), d_records, np.int32(vi), d_mxy, d_occ)
        return d_occ

    def prepare(self, packed: PackedScene, settings: RenderSettings, plan: SlicePlan | None, d_records, d_occ, occ,
                d_grid, d_rho, ray_shaded: bool, aovs: bool = False):
        """Composite by slices along `plan` (composite_plan) or by rays (None). d_grid: the
        shaded records (LightSweep.run), or if `ray_shaded` (ray_shading) the transmittance
        toward the light, d_rho then giving the density. The host-side work is done now
        (while the device still runs what is queued); returns the rest, a function of no
        arguments that enqueues the compositing (d_grid's contents are read only then),
        waits for it and returns ((height, width, 4) float32 premultiplied RGBA, info: the
        way and the composite's (w, h), with `aovs` the Frame's AOV layers, else None)."""
        k = self.kernels(aovs)
        if plan is None:
            composite = lambda: self._rays(k, packed, settings, d_records, d_occ, d_grid, d_rho, aovs)
        else:
            composite = self._slices(k, packed, settings, plan, d_records, d_occ, occ, d_grid, d_rho, ray_shaded,
                                     aovs)
            if plan.blend is not None:
                other, weight = plan.blend
                # prepared once the first has run: the plane kernel's arguments are set when prepared
                composite = blended(composite, lambda: self._slices(k, packed, settings, other, d_records, d_occ, occ,
                                                                    d_grid, d_rho, ray_shaded, aovs), weight)

        def finish():
            rgba, size, layers = composite()
            return rgba, {"composite": "rays" if plan is None else "slices", "composite_resolution": list(size),
                          "shading": "ray" if ray_shaded else "voxel"}, layers
        return finish

    def _aov_output(self, aovs: bool, shape: tuple):
        """(host array, buffer) of the AOV records of `shape` pixels, or (None, a placeholder)."""
        if aovs:
            return self.gpu.output("composite.aov", (*shape, 8))
        return None, self.gpu.kept("composite.no_aov", 32)

    def _rays(self, k, packed, settings, d_records, d_occ, d_shaded, d_rho, aovs):
        gpu, q = self.gpu, self.gpu.queue
        cam = packed.scene.camera
        W, H = cam.width, cam.height
        w, h = composite_resolution(packed, settings)
        direct = (w, h) == (W, H)
        if direct:
            rgba, d_small = gpu.output("composite.out", (H, W, 4))
            aov, d_aov_small = self._aov_output(aovs, (H, W))
        else:
            d_small = gpu.kept("composite.small", 16 * w * h)
            d_aov_small = gpu.kept("composite.aov_small", 32 * w * h if aovs else 32)
        c = packed.camera
        d_tables = gpu.to_device(packed.tables)
        k.composite(q, (-(-w // 8), h), None, d_records,
                    np.int32(len(packed.records)), d_occ, d_shaded, d_rho, d_tables, c[0], c[1], c[2], c[3],
                    np.int32(w), np.int32(h), np.int32(W), np.int32(H),
                    np.float32(settings.step), np.float32(settings.min_transmittance),
                    packed.background, d_small, d_aov_small)
        if not direct:
            rgba, d_out = gpu.output("composite.out", (H, W, 4))
            aov, d_aov = self._aov_output(aovs, (H, W))
            gx = -(-W // 8)  # 8 pixels of a row a work-item
            k.warp(q, (gx, H), gpu.rows((gx, 1)), d_small, np.int32(w), np.int32(h), d_out, np.int32(W),
                   np.int32(H), d_aov_small, d_aov)
            d_small, d_aov_small = d_out, d_aov
        gpu.fetch(d_small, rgba)
        return rgba, (w, h), aov_layers(gpu.fetch(d_aov_small, aov), (H, W)) if aovs else None

    def _slices(self, k, packed, settings, plan, d_records, d_occ, occ, d_grid, d_rho, ray_shaded, aovs):
        """The host-side work of compositing by slices; returns the function that enqueues it
        and returns (rgba, (w, h), AOV layers or None)."""
        import pyopencl as cl
        gpu, q = self.gpu, self.gpu.queue
        w, h = plan.size
        rows = plan.rows(volume_occupancy(packed, occ, 0))
        # planes of the intermediate image: radiance 0-2, transmittance 3, the light per ray
        # 4-6, with AOVS the emitted light 7-9 and depth 10, the multiple-scattering octaves'
        # ratios from 11 (kernels/composite.cl)
        ms = settings.multiple_scattering
        octaves = ms.octaves - 1 if ray_shaded else 0
        planes = OCTAVE_PLANES + octaves if octaves else 11 if aovs else 7 if ray_shaded else 4
        d_acc = gpu.kept("composite.acc", 4 * planes * w * h)
        eye, texel = np.array([*plan.eye, 0], np.float32), plan.texel.astype(np.float32)
        axes = np.array([plan.axis, plan.ub, plan.vb, 0], np.int32)
        # PLANES_PER_LAUNCH planes a launch (kernels/composite.cl, composite_plane), the
        # tables padded with planes whose samples all lie outside the box
        pad = PLANES_PER_LAUNCH - 1
        outside = np.tile(np.array([-1e9, 0, -1e9, 0, 0, 0, 0, 0], np.float32), (pad, 1))
        d_itab = gpu.to_device(np.concatenate([plan.itab, np.zeros((pad, 8), np.int32)]))
        d_ftab = gpu.to_device(np.concatenate([plan.ftab, outside]))
        vol = packed.scene.volumes[0]
        kernel, w8 = k.plane[(plan.trilinear, ray_shaded, vol.material.emission.emits)], w // 8
        d_tables = gpu.to_device(packed.tables)
        d_octs = gpu.to_device(ms.octave_table([vol.material.phase]))  # the octaves' constants (shade.h)
        kernel.set_args(d_records, np.int32(0), d_grid, d_rho, d_acc, np.int32(w * h), d_itab, d_ftab, plan.layout,
                        plan.q0, plan.q1, np.float32(settings.min_transmittance), packed.ambient, d_occ,
                        brick_strides(vol, plan.axis), d_tables, ms.packed())
        # each launch's rows: from the first to the last that one of its planes composites
        live = rows[:, 1] > rows[:, 0]
        groups = -(-len(rows) // PLANES_PER_LAUNCH) * PLANES_PER_LAUNCH
        first, last = np.full(groups, h), np.zeros(groups, int)
        first[:len(rows)], last[:len(rows)] = np.where(live, rows[:, 0], h), np.where(live, rows[:, 1], 0)
        k0s = first.reshape(-1, PLANES_PER_LAUNCH).min(1)
        k1s = last.reshape(-1, PLANES_PER_LAUNCH).max(1)
        launches = [((w8, int(k1s[g] - k0s[g]), 1), (0, int(k0s[g]), int(g))) for g in np.flatnonzero(k1s > k0s)]
        local = gpu.rows((w8, 1, 1))  # the same for every launch: one compiled kernel
        cam, c = packed.scene.camera, packed.camera
        W, H = cam.width, cam.height
        rgba, d_out = gpu.output("composite.out", (H, W, 4))
        aov, d_aov = self._aov_output(aovs, (H, W))
        gx = -(-W // 8)
        d_rgbt = gpu.kept("composite.rgbt", 16 * w * h * (2 if aovs else 1))

        def enqueue(tables=(d_itab, d_ftab, d_tables, d_octs)):  # the kernel's arguments: held until it has run
            n = w * h
            cl.enqueue_fill_buffer(q, d_acc, np.float32(0.0), 0, 12 * n)   # radiance
            cl.enqueue_fill_buffer(q, d_acc, np.float32(1.0), 12 * n, 4 * n)  # transmittance
            if aovs:
                cl.enqueue_fill_buffer(q, d_acc, np.float32(0.0), 28 * n, 12 * n)  # emitted
                cl.enqueue_fill_buffer(q, d_acc, np.float32(np.inf), 40 * n, 4 * n)  # depth
            if ray_shaded:  # the light each ray scatters, planes 4-6
                (lpos, lpow), = packed.lights
                k.ray_light(q, (w, h), gpu.rows((w, 1)), d_records, np.int32(0), d_acc, np.int32(n),
                            np.int32(w), eye, texel, axes, np.float32(plan.base), lpos, lpow, ms.packed(), d_octs)
            for gsize, offset in launches:
                cl.enqueue_nd_range_kernel(q, kernel, gsize, local, global_work_offset=offset)
            k.interleave(q, (n,), None, d_acc, np.int32(n), d_rgbt)
            k.warp_slices(q, (gx, H), gpu.rows((gx, 1)), d_records, np.int32(0), d_rgbt, np.int32(w),
                          np.int32(h), c[1], c[2], c[3], eye, texel, axes, np.float32(plan.base),
                          packed.background, d_out, np.int32(W), d_aov)
            gpu.fetch(d_out, rgba)  # waits for the queue
            return rgba, (w, h), aov_layers(gpu.fetch(d_aov, aov), (H, W)) if aovs else None
        return enqueue
