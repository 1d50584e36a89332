"""Level of detail: model no more than a frame needs (``[render] quality``, docs/lod.md).

``quality = "auto"`` chooses, per frame, the grid resolution of every volume a provider
builds (metaball clouds and explosions: the resolution is a build parameter) and of every
grid volume (a grid file's, down-sampled: render/resample.py), and the frame's ``pixels_per_voxel``, ``step`` and ``shadow_spacing``: the cheapest whose predicted
relative RMS error against a converged ``raytrace`` (point samples at the pixel centres,
eye and shadow steps of half a voxel) is under ``tolerance``. ``"draft"`` and ``"high"``
are fixed presets; ``"default"`` renders the settings and resolutions as given.

The prediction (:class:`ErrorModel`) is fitted to measurements (``skyfire bench lod
--calibrate``): the error of a volume, relative to its own radiance, is the root sum of
squares of terms ``c * x**p``, times ``(1 + tau)**beta * packing**gamma * (fineness /
0.01)**delta``, and ``glow`` for a self-luminous volume, each x a length
over the finest detail the volume holds (``detail``: its small particles' radius, or for a
grid the density's own length scale):

- ``build``: the voxel size h (the grid's reconstruction of the particles and the light
  sweep's steps through it);
- ``composite``: the composite's sample spacing h / pixels_per_voxel;
- ``step``: the eye step beyond one voxel, (step - 1) h;
- ``spacing``: light rays 2 voxels apart, 2 h (0 with shadow_spacing 1);
- ``resample`` (a grid volume's only): 0 at the file's voxels, else the larger of h and
  the file's voxel (the detail a down-sampled grid averaged away);

a grid volume with terms of its own (``grid_terms``, fitted on grids alone) and no
packing; with tau the optical depth across that detail (thick detail shows its voxels) and packing
the particles' volume over the box's (many overlapping particles make a smoother field
than a few apart, whose every edge is a small particle's; 1 for a grid) and fineness the
detail over the box's longest side (small particles on a small cloud are more of its
picture); glow is how much more a self-luminous volume errs (an explosion's black body:
its radiance grows 13 % per 1 % of temperature, docs/explosion.md). A frame's
error is the volumes' errors weighted by their share of the frame's squared radiance
(:func:`weights`: the pixels each box covers, its estimated radiance, and the background
on the rest), so a volume small on screen in front of a bright sky may be coarser.

Work the camera cannot see is not done: a volume whose box is outside the view frustum is
dropped from the frame (no splat, sweep or compositing) unless it may shadow a visible one
(between a light and it), and then it is kept to be swept.
"""
from __future__ import annotations

import copy
import dataclasses
from dataclasses import dataclass

import numpy as np

from .scene import Camera, DirectionalLight, PointLight, Scene, Volume
from .resample import resample
from .segments import image_bolts
from .settings import QUALITIES, RenderSettings  # noqa: F401  (QUALITIES: the names these make)


@dataclass(frozen=True)
class Preset:
    """A fixed quality: resolution as a factor of each provider volume's own, and the frame settings."""

    resolution: float
    pixels_per_voxel: float
    step: float
    shadow_spacing: int


PRESETS = {"draft": Preset(0.5, 0.5, 2.0, 2), "high": Preset(1.5, 2.0, 0.5, 1)}

# what "auto" chooses among (frame settings), and the bounds on a provider's resolution
PIXELS_PER_VOXEL = (0.5, 0.75, 1.0, 1.5, 2.0, 3.0)
STEPS = (0.5, 1.0, 1.5, 2.0)
SHADOW_SPACINGS = (1, 2)
MIN_RESOLUTION, MAX_RESOLUTION = 8, 512   # voxels along a provider box's longest side
MAX_VOXELS = 48 * 2**20  # a provider's grid at most (about 1.2 GB of grid and sweep buffers)

# relative cost per unit of work, medians of 3 runs of `skyfire bench lod --calibrate` on the cumulus
# at 500x424 (docs/lod.md): splat per voxel, sweep per voxel and light, composite per sample
SPLAT_COST, SWEEP_COST, COMPOSITE_COST = 2.7, 1.0, 0.45
TRILINEAR_COST = 1.35  # a composite sample's cost with planes off the voxel centres (step != 1)
# a directional sweep with light rays 2 voxels apart, of its cost at 1 (docs/benchmarks.md:
# rays 7 ms instead of 12, the transmittance pass 9 against 8.5)
SPACED_SWEEP = 0.76


@dataclass(frozen=True)
class ErrorModel:
    """terms : name -> (c, p): the term c * x**p (module doc) of a volume built from
    particles; beta, gamma, delta : the optical depth's, the packing's and the fineness's
    exponents; glow : the factor of a self-luminous volume; grid_terms : the terms of a
    volume whose voxels are given (a grid file, resampled or not: no particles to
    reconstruct; its own fit, with a term "resample"), grid_beta, grid_delta : its optical
    depth's and fineness's exponents (no packing); grid : its margin (the grids' worst
    measurement over their fit); point : the factor of a frame with a point
    light (its sweep: render/sweep.py); margin : the factor the particles' fit was raised
    by so that no calibration measurement is above its prediction."""

    terms: dict
    beta: float
    gamma: float
    delta: float
    glow: float
    grid_terms: dict
    grid_beta: float
    grid_delta: float
    grid: float
    point: float
    margin: float

    def volume_error(self, x: dict, hd: "Holds"):
        """Predicted relative RMS of one volume; x : name -> that term's length ratio (numbers,
        or arrays of one shape: the errors at each)."""
        if hd.given:
            scale = self.grid * (1.0 + hd.tau) ** self.grid_beta * (hd.fineness / 0.01) ** self.grid_delta
            terms = self.grid_terms
        else:
            scale = self.margin * (1.0 + hd.tau) ** self.beta * hd.packing ** self.gamma * \
                (hd.fineness / 0.01) ** self.delta * (self.glow if hd.emissive else 1.0)
            terms = self.terms
        scale *= self.point if hd.point else 1.0
        return scale * np.sqrt(sum((c * np.maximum(x.get(k, 0.0), 0.0) ** p) ** 2 for k, (c, p) in terms.items()))


# fitted by `skyfire bench lod --calibrate` (docs/lod.md: the scenes, the measurements, the fit)
MODEL = ErrorModel(terms={"build": (0.03511, 1.51), "composite": (0.04373, 0.987), "step": (0.01239, 1.15),
                          "spacing": (0.006459, 1.22)}, beta=-0.0718, gamma=-0.398, delta=0.5, glow=1.89,
                   grid_terms={"build": (0.0003782, 1.89), "composite": (0.03718, 1.35), "step": (0.0203, 1.47),
                               "spacing": (0.007012, 1.42), "resample": (0.04603, 1.42)}, grid_beta=-0.97,
                   grid_delta=1.51, grid=1.5, point=1.07, margin=1.69)


def term_lengths(h, detail: float, pixels_per_voxel: float, step: float, shadow_spacing: int,
                 own: float | None = None) -> dict:
    """The model's x per term (ErrorModel) for voxel size h (a number or an array) and a
    detail of `detail` (world units); for a grid of voxel size `own` (own_step) also
    "resample": 0 at its own voxels, else the larger of h and own over the detail (the
    resampled grid differs from the file's field at the scale of the coarser of the two)."""
    x = {"build": h / detail, "composite": h / (pixels_per_voxel * detail),
         "step": max(step - 1.0, 0.0) * h / detail, "spacing": (shadow_spacing == 2) * 2.0 * h / detail}
    if own is not None:
        x["resample"] = np.where(np.abs(h - own) <= 1e-9 * own, 0.0, np.maximum(h, own) / detail)
    return x


# ---- what a volume holds -------------------------------------------------------------

DETAIL_PERCENTILE = 10  # the particles whose radius is the detail: the small ones make the edges
# a grid's detail: this times the density's length scale rms(rho) / rms(grad rho): that
# scale was 0.92 of the particles' detail on the calibration's 400-particle cloud splatted
# at 128^3; the model is not calibrated on grids beyond that (docs/lod.md)
GRID_DETAIL_FACTOR = 1.0
GRID_SAMPLES = 64  # voxels per side of the subsampled grid that length scale is measured on


def resolvable(v: Volume) -> bool:
    """Whether a provider builds this volume's grid at any shape (a build parameter)."""
    p = v.provider
    return p is not None and hasattr(p, "particles") and hasattr(p, "shape")


def bolt(v: Volume) -> bool:
    """Whether the volume is a channel of light alone (a bolt's: no density to build or see)."""
    return not resolvable(v) and "density" not in v.channel_names


def resamplable(v: Volume) -> bool:
    """Whether the volume is a grid of arrays with a density (a grid file's), which "auto"
    resamples to the resolution it chooses (render/resample.py)."""
    return v.provider is None and "density" in v.channel_names


def chosen_size(v: Volume) -> bool:
    """Whether "auto" chooses the volume's resolution (a provider's build, a grid's resampling)."""
    return resolvable(v) or resamplable(v)


@dataclass
class Holds:
    """What a volume holds, for the model: detail (world units), tau (optical depth across
    it at the dense end), packing (particles' volume over the box's, at most 1), fineness
    (detail over the box's longest side), emissive (self-luminous), given (its voxels are
    given, not built from particles), point (lit by a point light)."""

    detail: float
    tau: float
    packing: float
    fineness: float
    emissive: bool = False
    given: bool = False
    point: bool = False


def holds(v: Volume, scene: Scene) -> Holds:
    """Detail and optical depth of a volume of `scene` (module doc): a provider's particles,
    or its grid; and whether a point light lights it."""
    return dataclasses.replace(_holds(v), point=any(isinstance(light, PointLight) for light in scene.direct_lights))


def _holds(v: Volume) -> Holds:
    sigma = v.material.sigma_t if v.material.occludes else 0.0
    extent = float((v.bbox_max - v.bbox_min).max())
    glows = v.material.emission.type != "none"
    if resolvable(v):
        p = v.provider.particles
        r = float(np.percentile(p[:, 3], DETAIL_PERCENTILE))
        packing = 4 / 3 * np.pi * float((p[:, 3].astype(np.float64) ** 3).sum()) / float(np.prod(v.bbox_max - v.bbox_min))
        return Holds(r, sigma * float(np.median(p[:, 4])) * r, float(np.clip(packing, 1e-3, 1.0)), r / extent, glows)
    if bolt(v):  # not modelled (_auto), and not built on the host for it: seconds for a 256 grid
        h = float(v.voxel_size.min())
        return Holds(h, 0.0, 1.0, h / extent, glows, True)
    every = max(1, max(v.shape) // GRID_SAMPLES)  # a subsampled grid is enough for a length scale
    # float32 gradients, float64 sums: half float64's time, the same length scale (docs/lod.md)
    rho = np.ascontiguousarray(v.density_array()[::every, ::every, ::every], np.float32)
    h = float(v.voxel_size.min()) * every
    grads = np.gradient(rho, h)
    inside = rho > 0.01 * max(float(rho.max()), 1e-30)
    if not inside.any():
        return Holds(h, 0.0, 1.0, h / extent, glows, True)
    g = np.sqrt(sum(gi[inside].astype(np.float64) ** 2 for gi in grads).mean())
    scale = np.sqrt((rho[inside].astype(np.float64) ** 2).mean()) / max(g, 1e-30)
    detail = max(GRID_DETAIL_FACTOR * scale, h / 2)
    return Holds(detail, sigma * float(np.percentile(rho[inside], 99)) * detail, 1.0, detail / extent, glows, True)


# ---- where it is on screen ---------------------------------------------------------

def _camera_space(cam: Camera, points: np.ndarray) -> np.ndarray:
    r, u, f = cam.basis()
    d = points - cam.position
    return np.stack([d @ r, d @ u, d @ f], -1)


def _frustum_planes(cam: Camera) -> list[np.ndarray]:
    """Inward normals (camera space) of the 4 side planes through the eye, and the near side."""
    th = np.tan(np.radians(cam.fov_y) / 2)
    tw = th * cam.width / cam.height
    return [np.array([1, 0, tw]), np.array([-1, 0, tw]), np.array([0, 1, th]), np.array([0, -1, th]),
            np.array([0, 0, 1.0])]


def in_view(v: Volume, cam: Camera) -> bool:
    """Whether the box may be seen: not wholly outside one of the frustum's planes
    (conservative: a box beside a corner of the frustum may count as in view)."""
    c = _camera_space(cam, v.corners())
    return all((c @ n).max() > 0 for n in _frustum_planes(cam))


def screen_area(v: Volume, cam: Camera) -> float:
    """Pixels the box's projection covers (its corners' bounding rectangle, clipped to the
    image); the whole image when a corner is behind the eye."""
    c = _camera_space(cam, v.corners())
    if c[:, 2].min() <= 1e-9:
        return float(cam.width * cam.height)
    th = np.tan(np.radians(cam.fov_y) / 2)
    tw = th * cam.width / cam.height
    x = (c[:, 0] / c[:, 2] / tw + 1) * cam.width / 2
    y = (c[:, 1] / c[:, 2] / th + 1) * cam.height / 2
    w = np.clip([x.min(), x.max()], 0, cam.width)
    h = np.clip([y.min(), y.max()], 0, cam.height)
    return float((w[1] - w[0]) * (h[1] - h[0]))


def pixel_footprint(v: Volume, cam: Camera) -> float:
    """World size of a pixel at the box's nearest point (a tenth of a voxel inside the box)."""
    pixel = 2 * np.tan(np.radians(cam.fov_y) / 2) / cam.height
    return pixel * max(v.distance(cam.position), 0.1 * float(v.voxel_size.min()))


def _toward(light, point: np.ndarray) -> tuple[np.ndarray, float]:
    """Unit direction of travel of `light` at `point`, and its irradiance's mean there."""
    if isinstance(light, DirectionalLight):
        return light.direction, float(np.mean(light.irradiance))
    d = point - light.position
    n = max(float(np.linalg.norm(d)), 1e-9)
    return d / n, float(np.mean(light.intensity)) / n ** 2


def radiance(v: Volume, scene: Scene) -> float:
    """A rough mean radiance of the volume's pixels: single scattering off a thick medium,
    half the light's phase-weighted irradiance, the ambient, its albedo (the model's
    margin absorbs what this misses); 1 for a self-luminous volume."""
    m = v.material
    if m.emission.type != "none":
        return 1.0
    view = v.center - scene.camera.position
    view /= max(np.linalg.norm(view), 1e-12)
    light = 0.0
    for l in scene.direct_lights:
        d, e = _toward(l, v.center)
        light += 0.5 * e * float(max(m.phase(float(d @ view)), 1 / (4 * np.pi)))
    return float(np.mean(m.albedo)) * (light + float(np.mean(scene.ambient)))


def weights(scene: Scene, visible: list[int]) -> dict[int, float]:
    """Each visible volume's share of the frame's squared radiance (module doc): its box's
    pixels times its radiance squared, over that of every volume and of the background on
    the pixels no box covers (the sky's ambient where a sky gives the background)."""
    cam = scene.camera
    share = {i: screen_area(scene.volumes[i], cam) * radiance(scene.volumes[i], scene) ** 2 for i in visible}
    covered = sum(screen_area(scene.volumes[i], cam) for i in visible)
    sky = scene.sky
    back = float(np.mean((sky.ambient if sky is not None else scene.background) ** 2))
    total = sum(share.values()) + max(cam.width * cam.height - covered, 0.0) * back
    return {i: s / total if total > 0 else 1.0 for i, s in share.items()}


# ---- what may shadow what ----------------------------------------------------------

def _sphere(v: Volume) -> tuple[np.ndarray, float]:
    return v.center, 0.5 * float(np.linalg.norm(v.bbox_max - v.bbox_min))


def shadows(a: Volume, b: Volume, light) -> bool:
    """Whether box a may lie between `light` and box b (conservative: bounding spheres)."""
    ca, ra = _sphere(a)
    cb, rb = _sphere(b)
    if isinstance(light, DirectionalLight):
        d = light.direction
        t = float((cb - ca) @ d)          # how far b is past a along the light
        across = np.linalg.norm((cb - ca) - t * d)
        return t > -(ra + rb) and across < ra + rb
    p = light.position
    axis = cb - p
    length = float(np.linalg.norm(axis))
    if length <= rb:
        return True  # the light inside b's sphere: anything near may shadow
    axis /= length
    t = float((ca - p) @ axis)
    if t < -ra or t > length + rb + ra:
        return False
    across = float(np.linalg.norm((ca - p) - t * axis))
    return across < ra + rb * max(t, 0.0) / (length - rb)


def classify(scene: Scene) -> list[str]:
    """Per volume: "visible", "shadow" (out of view, may shadow a visible volume: swept,
    not seen) or "culled" (neither: not rendered)."""
    cam = scene.camera
    vis = [in_view(v, cam) for v in scene.volumes]
    out = []
    for i, v in enumerate(scene.volumes):
        if vis[i]:
            out.append("visible")
        elif v.material.occludes and any(shadows(v, scene.volumes[j], l) for j in range(len(vis)) if vis[j]
                                         for l in scene.direct_lights):
            out.append("shadow")
        else:
            out.append("culled")
    return out


# ---- the choice --------------------------------------------------------------------

def finest(v: Volume) -> float:
    """The smallest voxel "auto" gives a volume: MAX_RESOLUTION along its longest side,
    MAX_VOXELS in all; a grid's own (up-sampled, a grid erred more than at its own voxels
    with as many composite samples, at several times the cost: docs/lod.md)."""
    ext = v.bbox_max - v.bbox_min
    h = max(float(ext.max()) / MAX_RESOLUTION, float(np.prod(ext) / MAX_VOXELS) ** (1 / 3))
    return h if resolvable(v) else max(h, own_step(v))


def own_step(v: Volume) -> float:
    """A grid's own voxel size as "auto" counts it (its longest side's; resized keeps the
    grid at it)."""
    return float(v.voxel_size.max())


def resized(v: Volume, h: float) -> Volume:
    """The volume with a grid of voxels about h wide (world units): its provider building it
    so, or a grid's channels resampled (render/resample.py) by own_step(v) / h along each
    axis (the volume itself at its own)."""
    if not resolvable(v):
        n = np.clip(np.round(v.dims * own_step(v) / h), 1, MAX_RESOLUTION).astype(int)
        shape = (int(n[2]), int(n[1]), int(n[0]))
        if shape == tuple(v.shape):
            return v
        return dataclasses.replace(v, channels={k: resample(g, shape) for k, g in v.channels.items()})
    n = np.clip(np.ceil((v.bbox_max - v.bbox_min) / h), 1, MAX_RESOLUTION).astype(int)
    p = copy.copy(v.provider)
    p.shape = (int(n[2]), int(n[1]), int(n[0]))
    return dataclasses.replace(v, channels=p)


# ---- particles far smaller than a pixel ----------------------------------------------

# a particle merges where its support's diameter is under this fraction of the cell (the
# pixel's footprint or the voxel, the smaller): the grid cannot resolve it, and the
# merged particle is no larger than the cell
MERGE_SIZE = 0.5
# the metaball falloff's second moment over its mass, in units of r^2: the integrals of
# (1 - s^2)^3 s^4 and s^2 over the unit ball, (16/1155) / (16/315)
SECOND_MOMENT = 3.0 / 11.0


def merged(v: Volume, cell: float) -> Volume:
    """The volume with its particles far smaller than `cell` (world units; MERGE_SIZE)
    merged, those in one cell of that size (cells of the box, in the grid's order, z
    slowest) into one particle of their mass (w r^3), centre of mass and second moment
    about it (so their spread), carrying their mass-weighted temperature; the others as
    they were, first. The volume itself where fewer than two merge."""
    p = v.provider
    parts = p.particles.astype(np.float64)
    small = (2.0 * p.support < MERGE_SIZE * cell) & (parts[:, 4] > 0)  # massless ones merge into nothing
    cells = np.floor((parts[:, :3] - v.bbox_min) / cell).astype(np.int64)
    cells -= cells.min(axis=0, initial=0)  # centres may lie outside the box
    n = cells.max(axis=0, initial=0) + 1
    key = (cells[:, 2] * n[1] + cells[:, 1]) * n[0] + cells[:, 0]
    _, inverse, counts = np.unique(key[small], return_inverse=True, return_counts=True)
    group = np.flatnonzero(small)[counts[inverse] > 1]  # cells of one small particle keep it
    if len(group) < 2:
        return v
    _, which = np.unique(key[group], return_inverse=True)
    c, r, w = parts[group, :3], parts[group, 3], parts[group, 4]
    m = w * r ** 3

    def total(x):
        return np.bincount(which, x)

    mass = total(m)
    centre = np.stack([total(m * c[:, k]) for k in range(3)], -1) / mass[:, None]
    spread = total(m * (SECOND_MOMENT * r ** 2 + (c ** 2).sum(1))) / mass - (centre ** 2).sum(1)
    radius = np.sqrt(np.maximum(spread, SECOND_MOMENT * total(m * r ** 2) / mass) / SECOND_MOMENT)
    keep = np.ones(len(parts), bool)
    keep[group] = False
    out = copy.copy(p)
    out.particles = np.ascontiguousarray(np.vstack([p.particles[keep], np.column_stack(
        [centre, radius, mass / radius ** 3]).astype(np.float32)]))
    if p.temperature is not None:
        hot = total(m * p.temperature[group].astype(np.float64)) / mass
        out.temperature = np.ascontiguousarray(np.concatenate([p.temperature[keep], hot.astype(np.float32)]))
    return dataclasses.replace(v, channels=out)


RESOLUTION_LADDER = 128  # voxel sizes tried between the bounds, evenly in log h


def _coarsest(model: ErrorModel, hs: np.ndarray, hd: Holds, target: float, knobs: tuple,
              own: float | None) -> tuple[float, float]:
    """(h, predicted error): the largest voxel size of the ladder hs (ascending) whose
    predicted error is at most target (the finest where none is); own : a grid's own voxel
    size (term_lengths), None for a provider's."""
    errors = model.volume_error(term_lengths(hs, hd.detail, *knobs, own), hd)
    ok = np.flatnonzero(errors <= target)
    i = ok[-1] if len(ok) else 0
    return float(hs[i]), float(errors[i])


def work(v: Volume, h: float, area: float, footprint: float, knobs: tuple) -> tuple[float, float]:
    """(voxels, composite samples) of a volume at voxel size h whose box covers `area`
    pixels of `footprint` world units (screen_area, pixel_footprint): the samples are
    pixels_per_voxel per voxel across those pixels, one per step through its depth."""
    ppv, step, _ = knobs
    ext = v.bbox_max - v.bbox_min
    voxels = float(np.prod(np.maximum(np.ceil(ext / h), 1)))
    return voxels, area * (ppv * footprint / h) ** 2 * float(np.linalg.norm(ext)) / (h * step)


def _cost(voxels: float, samples: float, nlights: int, knobs: tuple, seen: bool, built: bool) -> float:
    sweep = SWEEP_COST * nlights * (SPACED_SWEEP if knobs[2] == 2 else 1.0)
    taps = TRILINEAR_COST if knobs[1] != 1 else 1.0
    return voxels * (SPLAT_COST * built + sweep) + COMPOSITE_COST * taps * samples * seen


def choose(scene: Scene, settings: RenderSettings, model: ErrorModel = MODEL) -> tuple[Scene, RenderSettings, dict]:
    """The frame at ``settings.quality`` (module doc): the scene to render (volumes out of
    sight dropped, provider volumes at the chosen resolution), the settings to render it
    with, and what was chosen: {"quality", "tolerance", "predicted_rrms", the three
    settings, "volumes": {name (#n after a name that repeats): {"state", "shape" (nx, ny,
    nz), "predicted_rrms"}}, "voxels"}."""
    quality = settings.quality
    states = classify(scene)
    keep = [i for i, s in enumerate(states) if s != "culled"]
    visible = [i for i, s in enumerate(states) if s == "visible"]
    vols = list(scene.volumes)
    info = {"quality": quality}
    if quality in PRESETS:
        pr = PRESETS[quality]
        for i in keep:
            if resolvable(vols[i]):
                vols[i] = resized(vols[i], float(vols[i].voxel_size.max()) / pr.resolution)
        knobs = (pr.pixels_per_voxel, pr.step, pr.shadow_spacing)
    elif keep and len(image_bolts(dataclasses.replace(scene, volumes=[vols[i] for i in keep]), settings)) == len(keep):
        # bolts alone are drawn straight into the image (render/segments.py, SegmentImage):
        # no grid, sweep or composite to choose, and no model of the line integrals' error
        knobs, errors = (settings.pixels_per_voxel, settings.step, settings.shadow_spacing), {}
        info.update(tolerance=settings.tolerance)
    else:
        knobs, vols, predicted, errors = _auto(scene, settings.tolerance, keep, visible, model)
        info.update(tolerance=settings.tolerance, predicted_rrms=predicted)
    chosen = dataclasses.replace(settings, pixels_per_voxel=knobs[0], step=knobs[1], shadow_spacing=knobs[2])
    info.update(pixels_per_voxel=knobs[0], step=knobs[1], shadow_spacing=knobs[2])
    names = [v.name for v in scene.volumes]
    info["volumes"] = {(n if names.count(n) == 1 else f"{n}#{i + 1}"):
                       {"state": s, "shape": [int(k) for k in vols[i].dims],
                        **({"particles": len(vols[i].provider.particles)} if resolvable(vols[i]) else {}),
                        **({"predicted_rrms": errors[i]} if quality == "auto" and i in errors else {})}
                       for i, (n, s) in enumerate(zip(names, states))}
    info["voxels"] = int(sum(np.prod(vols[i].shape) for i in keep))
    return dataclasses.replace(scene, volumes=[vols[i] for i in keep]), chosen, info


def _auto(scene: Scene, tolerance: float, keep: list[int], visible: list[int], model: ErrorModel):
    """(knobs, volumes, predicted frame error, {volume: predicted error}) of the cheapest
    frame settings and resolutions predicted under tolerance (the lowest predicted error
    where none is)."""
    cam, vols = scene.camera, scene.volumes
    w = weights(scene, visible)
    hd = {i: holds(vols[i], scene) for i in keep}
    nlights = len(scene.direct_lights)
    screen = {i: (screen_area(vols[i], cam), pixel_footprint(vols[i], cam)) for i in keep}
    # (a grid of fewer than MIN_RESOLUTION voxels a side: its own voxels only)
    ladder = {i: np.geomspace(finest(vols[i]), max(finest(vols[i]), float((vols[i].bbox_max - vols[i].bbox_min).max())
                                                   / MIN_RESOLUTION), RESOLUTION_LADDER) for i in keep}
    # a bolt's channel is not modelled: its box is far more than its pixels, and its error
    # in the storm is a small part of the frame's (docs/lod.md)
    modelled = [i for i in visible if not bolt(vols[i])]
    # an equal share of the squared budget per modelled visible volume
    target = {i: tolerance / np.sqrt(max(len(modelled), 1) * max(w[i], 1e-12)) for i in modelled}
    best = None
    for knobs in [(p, s, sp) for p in PIXELS_PER_VOXEL for s in STEPS for sp in SHADOW_SPACINGS]:
        hs, errs, cost = {}, {}, 0.0
        for i in keep:
            v = vols[i]
            if chosen_size(v):
                # a volume only swept for its shadow: the grid its shadow needs, as if seen
                hs[i], errs[i] = _coarsest(model, ladder[i], hd[i], target.get(i, tolerance), knobs,
                                           own_step(v) if resamplable(v) else None)
            else:
                hs[i] = float(v.voxel_size.min())
                if not bolt(v):
                    errs[i] = float(model.volume_error(term_lengths(hs[i], hd[i].detail, *knobs), hd[i]))
            cost += _cost(*work(v, hs[i], *screen[i], knobs), nlights, knobs, i in visible, resolvable(v))
        frame = float(np.sqrt(sum(w[i] * errs[i] ** 2 for i in modelled)))
        key = (frame > tolerance * (1 + 1e-9), frame if frame > tolerance else cost)
        if best is None or key < best[0]:
            best = (key, knobs, hs, errs, frame)
    _, knobs, hs, errs, frame = best
    out = list(vols)
    for i in keep:
        if resolvable(vols[i]):
            # particles far smaller than the voxel and (where seen) the pixel are merged
            cell = min(hs[i], screen[i][1]) if i in visible else hs[i]
            out[i] = merged(resized(vols[i], hs[i]), cell)
        elif resamplable(vols[i]):
            out[i] = resized(vols[i], hs[i])
    return knobs, out, frame, errs


def header(info: dict) -> dict:
    """What was chosen as flat header values (the EXR's ``skyfire:used:<key>``): the three
    settings, the predicted error and tolerance (auto), the voxels rendered, and per volume
    ``volume:<name>:shape`` (e.g. "66x33x66", x by y by z) and ``volume:<name>:state``."""
    out = {"quality": info["quality"], **{k: info[k] for k in ("pixels_per_voxel", "step", "shadow_spacing",
                                                              "voxels", "tolerance", "predicted_rrms") if k in info}}
    for name, v in info["volumes"].items():
        out[f"volume:{name}:shape"] = "x".join(map(str, v["shape"]))
        out[f"volume:{name}:state"] = v["state"]
    return out


def describe(info: dict) -> str:
    """One line of what was chosen (``skyfire render --verbose``)."""
    head = f"quality {info['quality']}"
    if "predicted_rrms" in info:
        head += f" (tolerance {info['tolerance'] * 100:g} %, predicted {info['predicted_rrms'] * 100:.2f} %)"
    elif "tolerance" in info:
        head += f" (tolerance {info['tolerance'] * 100:g} %, bolts drawn into the image: nothing to choose)"
    vols = ", ".join(f"{name} {'x'.join(map(str, v['shape']))}" + ("" if v["state"] == "visible" else f" ({v['state']})")
                     for name, v in info["volumes"].items())
    return (f"{head}: pixels_per_voxel {info['pixels_per_voxel']:g}, step {info['step']:g}, shadow_spacing "
            f"{info['shadow_spacing']}; {vols}; {info['voxels']} voxels")
