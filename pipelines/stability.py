"""Where methods fail: the stability suite's scenes, its checks and its measures, shared by
tests/test_stability.py (small sizes) and ``skyfire bench stability`` (full size).

Every case is a scene at a size (image, voxels) and a grid resolution factor, with the
reference it is measured against: a converged ``raytrace`` (steps of half a voxel of the
scene at twice the resolution; of the particles themselves where the volume is metaball
particles, so that every resolution is compared with the same truth) or a closed form.
For each frame the checks are: no NaN or infinity, no negative radiance, alpha in [0, 1],
and no more light than single scattering of the incoming light allows (energy_bound).
The error is measured at rising quality (QUALITY): it must fall, or stay under the
case's documented bound (tests/tolerances.py, STABILITY_RRMS).

The energy bound (per pixel, per channel c). Along an eye ray the renderer's radiance is
L = sum_i T_i (1 - t_i) S_i + L_emit + T background, where the samples i have
transmittance T_i in front of them and t_i across them (so sum_i T_i (1 - t_i) = 1 - T = alpha
exactly, for zbuffer's segments and raytrace's steps alike), and S_i is the light a sample
scatters per unit extinction: albedo (sum_l E_l T_l p_l + ambient), each light's irradiance
E_l, its transmittance T_l <= 1 and the phase p_l. Hence

    L_c <= albedo_c (sum_l E_l,c max p_l + ambient_c) alpha + L_emit,c + T background_c

with E_l of a point light its intensity over the squared distance from the light to the
ray's span in the box less a margin (zbuffer shades voxel centres and interpolates between
them and between composite pixels: a voxel diagonal and a composite pixel), p_l of a
directional light the phase's maximum within that margin's angle of the pixel's
scattering angle (everywhere for a camera inside a box), of a point light the phase's
maximum. Emission: Kirchhoff's soot (blackbody "physical") emits sigma_a B(T) <= sigma_t
rho (1 - albedo) B(T_max), so L_emit <= (1 - albedo) B(T_max) intensity alpha: nothing is
brighter than a black body at its hottest temperature; a transparent ("add") medium adds
at most its largest emission times the ray's chord through its box.
"""
from __future__ import annotations

import dataclasses
import functools
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from skyfire.render import (AmbientLight, BlackbodyEmission, Camera, ChannelEmission, DirectionalLight, Material,
                            PointLight, RenderSettings, Scene, Volume)
from skyfire.render.metrics import relative_rms as rrms


@dataclass(frozen=True)
class Size:
    """width, height : the image. voxels : grid cells along the cloud box's longest side.
    frames : frames of the temporal sequences."""
    width: int
    height: int
    voxels: int
    frames: int = 48


SIZES = {"small": Size(40, 32, 28, 48), "full": Size(320, 256, 64, 48)}

CONVERGED = dict(method="raytrace", step=0.5, shadow_step=0.5)  # of the scene at twice the resolution
# The quality ladder: (label, resolution factor, zbuffer settings); the first is the default
QUALITY = (("default", 1, {}), ("step 0.5, 2 pixels per voxel", 1, dict(step=0.5, pixels_per_voxel=2.0)),
           ("twice the resolution", 2, {}))


# --- the scenes -----------------------------------------------------------------------

@functools.lru_cache(maxsize=1)
def _tile() -> np.ndarray:
    from skyfire.phenomena.noise import fbm_tile
    return fbm_tile(7, 32, 3)


def metaballs(centres, radius, density, voxels: int, lo=(-1, -1, -1), hi=(1, 1, 1), temperature=None,
              amplitude: float = 0.25):
    """Metaball particles ((N, 3) centres, (N,) radius and peak density, world units) on a
    grid of `voxels` along the box's longest side; raytrace samples the particles themselves."""
    from skyfire.phenomena.data import Metaballs
    lo, hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
    shape = tuple(int(max(2, round(voxels * s / (hi - lo).max()))) for s in (hi - lo)[::-1])
    channels = {"density": np.asarray(density, np.float32)}
    if temperature is not None:
        channels["temperature"] = np.asarray(temperature, np.float32)
    return Metaballs(np.asarray(centres, np.float32), np.asarray(radius, np.float32), channels, _tile(),
                     np.hstack([12.0 * np.eye(3), [[5.3], [-2.1], [7.9]]]), amplitude, shape, lo, hi)


def cloud_particles(seed: int = 1, count: int = 40):
    """A cumulus-like heap of particles in [-1, 1]^3: centres, radii, peak densities."""
    rng = np.random.default_rng(seed)
    c = rng.normal(0, [0.35, 0.2, 0.3], (count, 3))
    c[:, 1] += 0.25 * (1 - np.exp(-(c[:, 0] ** 2 + c[:, 2] ** 2) / 0.2))  # a rounded top
    r = rng.uniform(0.18, 0.4, count)
    keep = np.all(np.abs(c) + r[:, None] * 1.25 < 0.98, axis=1)
    return c[keep], r[keep], rng.uniform(0.5, 1.0, count)[keep]


def cloud(voxels: int, sigma_t: float = 8.0, g: float = 0.4, albedo: float = 0.9, seed: int = 1) -> Volume:
    c, r, w = cloud_particles(seed)
    return Volume(metaballs(c, r, w, voxels), material=Material(sigma_t=sigma_t, albedo=albedo,
                                                              phase={"type": "hg", "g": g}), name="cloud")


def camera(size: Size, position, look_at=(0, 0, 0), fov_y: float = 38.0, up=(0, 1, 0)) -> Camera:
    return Camera(position, look_at, up, fov_y, size.width, size.height)


EYE = np.array([0.6, 0.9, -4.2])  # the default view, a little above the cloud
SUN = DirectionalLight([0.45, -1, 0.35], [3, 3, 3])


def forward(eye=EYE, look_at=(0, 0, 0)) -> np.ndarray:
    d = np.asarray(look_at, np.float64) - eye
    return d / np.linalg.norm(d)


def homogeneous_box(voxels: int, sigma_t: float, density: float = 1.0) -> Volume:
    """A homogeneous cube [-1, 1]^3 (density up to its faces): optical size sigma_t density 2."""
    n = max(2, voxels)
    return Volume(np.full((n, n, n), density, np.float32), [-1, -1, -1], [1, 1, 1],
                  Material(sigma_t=sigma_t, albedo=0.9, phase={"type": "hg", "g": 0.3}), name="box")


THICK_EYE, THICK_SUN = np.array([2.2, 2.6, -3.6]), DirectionalLight([-0.35, -1, 0.5], [3, 3, 3])


def line_emission(voxels: int, power: float = 2.0) -> Volume:
    """A lightning-like channel thinner than a voxel: a zigzag polyline emitting `power` per
    world unit of its length, box-filtered into an emission grid (each voxel the mean over
    its volume, so its power is the same at any resolution)."""
    n = max(2, voxels)
    lo, hi = np.array([-1.0, -1.0, -1.0]), np.array([1.0, 1.0, 1.0])
    points = np.array([[-0.1, 0.95, 0.05], [0.15, 0.5, -0.1], [-0.05, 0.1, 0.12], [0.25, -0.35, 0.0],
                       [0.05, -0.95, -0.15]])
    voxel = (hi - lo) / n
    grid = np.zeros((n, n, n), np.float64)
    for a, b in zip(points[:-1], points[1:]):
        length = np.linalg.norm(b - a)
        k = int(np.ceil(length / voxel.min() * 64))  # 64 samples per voxel along the line
        s = a + (b - a) * ((np.arange(k) + 0.5) / k)[:, None]
        idx = np.clip(((s - lo) / voxel).astype(int), 0, n - 1)
        np.add.at(grid, (idx[:, 2], idx[:, 1], idx[:, 0]), power * length / k)
    grid /= np.prod(voxel)  # power per unit volume: radiance per world unit of an eye ray's path
    emission = grid[..., None] * np.array([0.6, 0.7, 1.0])
    return Volume({"emission": emission.astype(np.float32)}, lo, hi,
                  Material(sigma_t=0.0, emission=ChannelEmission(), blend="add"), name="bolt")


def sub_voxel_particles(voxels: int, count: int = 400, seed: int = 4) -> Volume:
    """Particles a third of a voxel of the default grid in radius (smaller than a pixel),
    optically thin: what the grid keeps of them is what zbuffer sees."""
    rng = np.random.default_rng(seed)
    c = rng.uniform(-0.85, 0.85, (count, 3))
    r = np.full(count, 2.0 / SIZES["small"].voxels / 3)
    return Volume(metaballs(c, r, np.full(count, 4.0), voxels, amplitude=0.0),
                  material=Material(sigma_t=6.0, albedo=0.9, phase={"type": "hg", "g": 0.3}), name="dust")


def subnormal_cloud(voxels: int) -> Volume:
    """A grid cloud whose density falls through float32's subnormal range (1.2e-38 to
    1.4e-45) to 0 toward the box's corners (a shell of 5 % of the voxels)."""
    n = max(2, voxels)
    z, y, x = np.meshgrid(*[np.linspace(-1, 1, n)] * 3, indexing="ij")
    d = 1.2 * np.exp(-((x ** 2 + (1.6 * y) ** 2 + z ** 2) / 0.3) ** 2)
    return Volume(d.astype(np.float32), [-1, -1, -1], [1, 1, 1],
                  Material(sigma_t=6.0, albedo=0.9, phase={"type": "hg", "g": 0.4}), name="subnormal")


# the small explosion of tests/test_explosion_render.py (400 particles, two noise octaves)
# at 0.7 s: a hot core inside the soot formed around it
EXPLOSION = dict(count=400, seed=3, noise_octaves=2, turbulence=0.35)
EXPLOSION_AGE = 0.7


def explosion(voxels: int) -> Volume:
    """The explosion volume type ([[volumes]] type = "explosion", its default material) at
    EXPLOSION_AGE s on a grid of `voxels` a side; raytrace samples its particles."""
    from skyfire.phenomena import Explosion, fuel
    from skyfire.pipelines.volume_types import explosion_material
    keys = explosion_material(EXPLOSION, {})
    emission = {k: v for k, v in keys.pop("emission").items() if k != "type"}
    emission["fuel"] = fuel(emission["fuel"])
    return Volume(Explosion(**EXPLOSION).metaballs(EXPLOSION_AGE, max(2, voxels)),
                  material=Material(**keys, emission=BlackbodyEmission(**emission)), name="explosion")


def sixteen_lights() -> list:
    rng = np.random.default_rng(16)
    lights = [DirectionalLight(rng.normal(size=3), rng.uniform(0.1, 0.5, 3)) for _ in range(8)]
    for _ in range(8):
        p = rng.normal(size=3)
        lights.append(PointLight(p / np.linalg.norm(p) * rng.uniform(1.9, 3.0), rng.uniform(0.5, 3.0, 3)))
    return lights


@dataclass(frozen=True)
class Case:
    """A scene of the suite: build(size, resolution factor) -> Scene; what : one line for the
    table; reference : "raytrace" (converged, CONVERGED) or a closed form
    (scene, pixels (n, 2)) -> (n, 4) RGBA; metric : "rrms" (relative RMS over the image) or
    "flux" (relative error of the image's total radiance: features thinner than a pixel,
    which point-sampled pixels alias); whole_image : the bench measures every pixel, not a
    lattice of them (a volume a few pixels across; "flux" cases always); settings : the
    RenderSettings every zbuffer level of the case adds (the thick cubes': thick_voxels)."""
    name: str
    what: str
    build: Callable
    reference: object = "raytrace"
    metric: str = "rrms"
    whole_image: bool = False
    settings: dict = field(default_factory=dict)


def closed_form_thick(scene: Scene, px: np.ndarray) -> np.ndarray:
    """Single scattering off an optically semi-infinite homogeneous box (optical depth per
    voxel >> 1 in practice: the light reaches a layer far thinner than the box): at the face
    an eye ray enters, with view and light cosines mu_v, mu_l to its normal, L = albedo E p
    mu_l / (mu_l + mu_v), and 0 on a face the light does not reach (its light rays cross the
    whole box); alpha 1 where the ray meets the box."""
    vol = scene.volumes[0]
    sun, = scene.lights
    o, d = scene.camera.rays(px[:, 0], px[:, 1])
    lo, hi = vol.bbox_min, vol.bbox_max
    with np.errstate(divide="ignore", invalid="ignore"):
        a, b = (lo - o) / d, (hi - o) / d
    t_near = np.minimum(a, b)
    t0, t1 = t_near.max(1), np.maximum(a, b).min(1)
    hit = t1 > t0
    axis = t_near.argmax(1)
    normal = np.zeros_like(d)
    normal[np.arange(len(d)), axis] = -np.sign(d[np.arange(len(d)), axis])
    mu_v = np.abs((normal * d).sum(1))
    mu_l = np.maximum(-(normal * sun.direction).sum(1), 0.0)
    m = vol.material
    p = m.phase(-(d * sun.direction).sum(1))
    with np.errstate(invalid="ignore", divide="ignore"):
        frac = np.where(mu_l > 0, mu_l / (mu_l + mu_v), 0.0)
    out = np.zeros((len(px), 4))
    out[:, :3] = np.where(hit, frac * p, 0.0)[:, None] * m.albedo * sun.irradiance
    out[:, 3] = hit
    return out


THICK = {"thick_voxels": True}  # the thick cubes: each voxel's light as the eye sees it (RenderSettings)


def _explosion_scene(size: Size, f: int) -> Scene:
    vol = explosion(size.voxels * f)
    lo, hi = vol.world_bounds()
    mid = 0.5 * (lo + hi)
    eye = mid + np.array([0.15, 0.1, -1.0]) * 1.9 * np.linalg.norm(hi - lo)
    return Scene(camera(size, eye, mid), [vol], [SUN])


def _cloud_scene(sun=SUN, **kw):
    return lambda size, f: Scene(camera(size, EYE), [cloud(size.voxels * f, **kw)], [sun])


CASES = {c.name: c for c in [
    Case("grazing-sun", "sun 2 degrees above the box's top face: light rays along the slices",
         _cloud_scene(DirectionalLight([1, -0.035, 0.02], [3, 3, 3]))),
    Case("diagonal-sun", "sun along the box's diagonal: the sweep's axes tie, rays most oblique to the slices",
         _cloud_scene(DirectionalLight([1, -1, 1], [3, 3, 3]))),
    Case("sun-behind-camera", "light along the view: back-scattering (g = 0.9)",
         _cloud_scene(DirectionalLight(forward(), [3, 3, 3]), g=0.9)),
    Case("silver-lining", "sun straight behind the cloud toward the camera, g = 0.9: a bright rim",
         _cloud_scene(DirectionalLight(-forward(), [3, 3, 3]), g=0.9, sigma_t=15.0)),
    Case("thick-1000", "homogeneous cube, sigma_t x size = 1000, against single scattering's closed form",
         lambda size, f: Scene(camera(size, THICK_EYE), [homogeneous_box(size.voxels * f, 500.0)], [THICK_SUN]),
         closed_form_thick, settings=THICK),
    Case("thick-100", "the same, sigma_t x size = 100",
         lambda size, f: Scene(camera(size, THICK_EYE), [homogeneous_box(size.voxels * f, 50.0)], [THICK_SUN]),
         closed_form_thick, settings=THICK),
    Case("density-1e6", "the same cube at density 1e6 (sigma_t 1: optical size 2e6)",
         lambda size, f: Scene(camera(size, THICK_EYE), [homogeneous_box(size.voxels * f, 1.0, 1e6)],
                               [THICK_SUN]), closed_form_thick, settings=THICK),
    Case("thin-1e-4", "the cloud at sigma_t x size = 1e-4 (alpha ~ 1e-4)", _cloud_scene(sigma_t=5e-5)),
    Case("subnormal-tails", "a grid cloud whose tails are float32 subnormals (to 1e-44)",
         lambda size, f: Scene(camera(size, EYE), [subnormal_cloud(size.voxels * f)], [SUN])),
    Case("lightning-channel", "an emission channel thinner than a voxel and a pixel (flux)",
         lambda size, f: Scene(camera(size, [0.3, 0.2, -4.0]), [line_emission(size.voxels * f)], []),
         metric="flux"),
    Case("sub-voxel-particles", "400 particles a third of a voxel in radius, under a pixel (flux)",
         lambda size, f: Scene(camera(size, EYE), [sub_voxel_particles(size.voxels * f)], [SUN]), metric="flux"),
    Case("camera-inside", "the camera inside the cloud, looking through its core",
         lambda size, f: Scene(camera(size, [-0.15, 0.05, -0.45], [0.3, 0.1, 1.0], fov_y=70),
                               [cloud(size.voxels * f)], [SUN, AmbientLight([0.1, 0.12, 0.15])])),
    Case("camera-near", "the camera 0.02 from the box's face, wide angle",
         lambda size, f: Scene(camera(size, [0.05, 0.1, -1.02], [0.05, 0.05, 0], fov_y=80),
                               [cloud(size.voxels * f)], [SUN])),
    Case("camera-far", "the cloud 1000 units away: a few pixels across",
         lambda size, f: Scene(camera(size, EYE / np.linalg.norm(EYE) * 1000.0, fov_y=0.45),
                               [cloud(size.voxels * f)], [SUN]), whole_image=True),
    Case("sixteen-lights", "8 suns and 8 lamps of different colours",
         lambda size, f: Scene(camera(size, EYE), [cloud(size.voxels * f)], sixteen_lights())),
    Case("point-light-inside", "a lamp inside the cloud, in view",
         lambda size, f: Scene(camera(size, EYE), [cloud(size.voxels * f)], [PointLight([0.05, 0.1, -0.1], [2, 2, 2])])),
    Case("explosion", "an explosion's hot core behind its soot (the explosion volume type at 0.7 s)",
         lambda size, f: _explosion_scene(size, f)),
]}


# --- the checks -----------------------------------------------------------------------

def _chords(vol: Volume, o: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(t0, t1) of rays o + t d (world, d unit (n, 3)) through the volume's box, t0 >= 0;
    t0 >= t1 where they miss it."""
    w2i = vol.world_to_index()
    oi, di = w2i[:, :3] @ o + w2i[:, 3], d @ w2i[:, :3].T
    n = vol.dims
    with np.errstate(divide="ignore", invalid="ignore"):
        a, b = (-0.5 - oi) / di, (n - 0.5 - oi) / di
    return np.maximum(np.nanmax(np.minimum(a, b), 1), 0.0), np.nanmin(np.maximum(a, b), 1)


def _phase_max(phase, cos_lo, cos_hi) -> np.ndarray:
    """The phase's maximum over scattering cosines in [cos_lo, cos_hi] (per pixel), sampled
    densely (phases are smooth; the lobes' maxima sit at the ends of that range or inside)."""
    t = np.linspace(0, 1, 33)
    mu = cos_lo[:, None] + (cos_hi - cos_lo)[:, None] * t[None, :]
    return phase(mu).max(1)


def _hottest(vol: Volume) -> float:
    """The volume's highest temperature (K): its particles' (a cell's is a weighted mean of
    theirs) or its grid's."""
    particles = getattr(vol.provider, "temperature", None)
    return float(np.max(particles if particles is not None else vol.arrays()["temperature"]))


def _table_top(packed, kelvin: float) -> np.ndarray:
    """(3,) the colour table's largest value at temperatures up to `kelvin` (linear between
    samples: its samples up to the one at or above it)."""
    last = int(np.clip(np.ceil((kelvin - packed.t0) / packed.dt), 0, len(packed.table) - 1))
    return packed.table[:last + 1].max(0)


def energy_bound(scene: Scene, px: np.ndarray, settings: RenderSettings, alpha: np.ndarray) -> np.ndarray:
    """(n, 3): the most radiance single scattering of the scene's lights allows at pixels
    px (n, 2) given each pixel's alpha (n,) (module doc): for zbuffer with `settings`, or
    raytrace (then the margins are 0)."""
    cam = scene.camera
    o, d = cam.rays(px[:, 0], px[:, 1])
    alpha = np.clip(alpha, 0.0, 1.0)[:, None]
    out = (1.0 - alpha) * scene.background
    pixel = 2 * np.tan(np.radians(cam.fov_y) / 2) / cam.height  # radians
    for vol in scene.volumes:
        m = vol.material
        if m.Kd > 0 or m.Ks > 0:
            raise ValueError(f"{vol.name}: the energy bound takes no surface terms")
        t0, t1 = _chords(vol, o, d)
        lo, hi = vol.world_bounds()
        dist = vol.distance(cam.position)
        if settings.method == "zbuffer":
            ppv = settings.pixels_per_voxel or 1.0
            far = dist + np.linalg.norm(hi - lo)
            margin = np.linalg.norm(vol.voxel_size) + max(vol.voxel_size.max() / ppv, pixel * far)
        else:
            margin = 0.0
        k = np.zeros((len(px), 3))  # light scattered per unit extinction
        for light in scene.lights:
            if isinstance(light, AmbientLight):
                k += light.radiance
            elif isinstance(light, DirectionalLight):
                cos = np.clip(-(d @ light.direction), -1, 1)
                spread = np.pi if dist == 0 else np.arctan(margin / dist)
                angle = np.arccos(cos)
                k += _phase_max(m.phase, np.cos(np.minimum(angle + spread, np.pi)),
                                np.cos(np.maximum(angle - spread, 0)))[:, None] * light.irradiance
            elif isinstance(light, PointLight):
                tc = np.clip((light.position - o) @ d.T, t0, np.maximum(t0, t1))
                b = np.linalg.norm(o + d * tc[:, None] - light.position, axis=1) - margin
                with np.errstate(divide="ignore"):
                    e = np.where(b > 0, 1.0 / np.maximum(b, 1e-30) ** 2, np.inf)
                peak = m.phase(np.linspace(-1, 1, 2001)).max()
                k += (peak * e)[:, None] * light.intensity
            else:
                raise ValueError(f"the energy bound takes no {type(light).__name__}")
        k *= m.albedo
        # the ray's path through the box; zbuffer's warp blends neighbouring rays: the box's diagonal
        chord = (np.where(t1 > t0, t1 - t0, 0.0) if margin == 0 else np.full(len(px), np.linalg.norm(hi - lo)))[:, None]
        # emission j = E (k0 + k1 rho) <= top (k0 + k1 rho), E's largest value `top`
        top, k0, k1 = np.zeros(3), np.zeros(3), np.zeros(3)
        if m.emission.emits:
            packed = m.emission.pack(m.sigma_t, m.albedo)
            k0, k1 = packed.k0, packed.k1
            top = (_table_top(packed, _hottest(vol)) if packed.table is not None else
                   vol.arrays()["emission"].reshape(-1, 3).max(0) if "emission" in m.emission.channels else np.ones(3))
        if m.occludes:  # k1 rho per unit extinction sigma_t rho: weighted by alpha as the scattering
            with np.errstate(invalid="ignore"):
                lit = np.where(alpha > 0, (k + top * k1 / m.sigma_t) * alpha, 0.0)  # k may be inf at a lamp
            out = out + lit + chord * top * k0
        else:  # transparent: scatters sigma_t rho of it and emits along the whole chord
            rho = float(vol.density_array().max()) if "density" in vol.channel_names else 0.0
            out = out + chord * (m.sigma_t * rho * k + top * (k0 + k1 * rho))
    return out


@dataclass
class Checks:
    """What the checks found on one frame: finite, no negative radiance, alpha in [0, 1],
    and the largest ratio of radiance to its energy bound (<= 1 passes)."""
    finite: bool
    nonnegative: bool
    alpha_in_range: bool
    bound_ratio: float

    @property
    def ok(self) -> bool:
        return self.finite and self.nonnegative and self.alpha_in_range and self.bound_ratio <= 1.0

    def failures(self) -> list[str]:
        return ([] if self.finite else ["NaN or infinity"]) + ([] if self.nonnegative else ["negative radiance"]) + \
            ([] if self.alpha_in_range else ["alpha outside [0, 1]"]) + \
            ([] if self.bound_ratio <= 1.0 else [f"radiance {self.bound_ratio:.3f}x its energy bound"])


# float32 radiance against its float64 bound: the phase in float32 (g = 0.9's forward peak
# changes by 270 times the cosine's rounding, 6e-8, relatively: 2e-5, a few times over in a
# ray's sum), and an absolute floor for pixels whose bound is 0 (a black pixel summed from
# float32 values)
BOUND_RTOL, BOUND_ATOL = 1e-3, 1e-6
# alpha = 1 - T in float32, T a product of hundreds of float32 factors: off by up to about
# 1e-5 where T is near 1 (a back-lit rim's faint edge had alpha 9.5e-7, 2^-20, and radiance
# 1.065 times the bound it gave)
ALPHA_ATOL = 1e-5


def check(scene: Scene, rgba: np.ndarray, settings: RenderSettings, px: np.ndarray | None = None) -> Checks:
    """The checks (Checks) of a frame's rgba ((h, w, 4), or (n, 4) at pixels px)."""
    from skyfire.render.raytrace import all_pixels
    flat = np.asarray(rgba, np.float64).reshape(-1, 4)
    if px is None:
        px = all_pixels(scene.camera.width, scene.camera.height)
    finite = bool(np.isfinite(flat).all())
    bound = energy_bound(scene, px, settings, np.nan_to_num(flat[:, 3]) + ALPHA_ATOL)
    with np.errstate(invalid="ignore", divide="ignore"):
        ratio = np.where(flat[:, :3] > BOUND_ATOL, flat[:, :3] / (bound * (1 + BOUND_RTOL) + BOUND_ATOL), 0.0)
    return Checks(finite, bool((flat[:, :3] >= 0).all()), bool(((flat[:, 3] >= 0) & (flat[:, 3] <= 1)).all()),
                  float(np.nan_to_num(ratio, nan=np.inf).max()))


def error(metric: str, image: np.ndarray, reference: np.ndarray) -> float:
    """The case's error of image against reference (both (..., 4))."""
    if metric == "flux":
        total = reference[..., :3].sum()
        return float(abs(image[..., :3].sum() - total) / total)
    return rrms(image, reference)


# --- measuring a case -----------------------------------------------------------------

def at(rgba: np.ndarray, px: np.ndarray | None) -> np.ndarray:
    """rgba (h, w, 4) at pixels px (n, 2), or whole where px is None."""
    from skyfire.pipelines.bench import at_pixels
    return rgba if px is None else at_pixels(rgba, px)


def reference(renderer, case: Case, size: Size, px: np.ndarray | None = None) -> np.ndarray:
    """The case's reference at pixels px (None: the whole image): the converged raytrace of
    its scene at twice the resolution, or its closed form."""
    scene = case.build(size, 2)
    if case.reference == "raytrace":
        return renderer.render(scene, RenderSettings(**CONVERGED), pixels=px).rgba
    from skyfire.render.raytrace import all_pixels
    pts = all_pixels(size.width, size.height) if px is None else px
    out = case.reference(scene, pts)
    return out.reshape(size.height, size.width, 4) if px is None else out


@dataclass
class Row:
    """One case measured: per quality level (QUALITY) its settings, error and checks; the
    reference's checks."""
    case: str
    what: str
    metric: str
    levels: list = field(default_factory=list)   # dicts: label, factor, settings, error, checks, composite
    reference_checks: Checks | None = None
    raytrace: dict | None = None                 # raytrace at its defaults: error, checks

    @property
    def errors(self) -> list[float]:
        return [lv["error"] for lv in self.levels]


def measure(renderer, case: Case, size: Size, px: np.ndarray | None = None, frames: dict | None = None,
            raytrace: bool = False) -> Row:
    """The case at every quality level (QUALITY) against its reference (at pixels px, None:
    all), each frame checked; with `raytrace`, raytrace at its default settings too (row
    attribute raytrace: its error and checks at px); frames, if given, receives {label:
    rgba} and "reference" (then px must be None)."""
    ref = reference(renderer, case, size, px)
    row = Row(case.name, case.what, case.metric)
    ref_scene = case.build(size, 2)
    if case.reference == "raytrace":
        row.reference_checks = check(ref_scene, ref, RenderSettings(**CONVERGED), px)
    for label, factor, knobs in QUALITY:
        scene = case.build(size, factor)
        settings = RenderSettings(**case.settings, **knobs)
        f = renderer.render(scene, settings)
        row.levels.append({"label": label, "factor": factor, "settings": knobs,
                           "composite": f.metadata["composite"], "error": error(case.metric, at(f.rgba, px), ref),
                           "checks": check(scene, f.rgba, settings)})
        if frames is not None:
            frames[label] = f.rgba
    if frames is not None:
        frames["reference"] = ref
    if raytrace:
        scene, settings = case.build(size, 1), RenderSettings(method="raytrace")
        rgba = renderer.render(scene, settings, pixels=px).rgba
        row.raytrace = {"error": error(case.metric, rgba, ref), "checks": check(scene, rgba, settings, px)}
    return row


# The bench's pass: every check passes, and the default's error is under the renderer's
# accuracy target or falls (by 5 % of it at least) as quality rises
TARGET_RRMS = 0.02


def passes(row: Row) -> bool:
    checks = [lv["checks"] for lv in row.levels] + [c for c in (row.reference_checks,) if c is not None]
    falls = min(row.errors[1:]) < 0.95 * row.errors[0]
    return all(c.ok for c in checks) and (row.errors[0] < TARGET_RRMS or falls)


def converges(errors: list[float], bound: float) -> bool:
    """Whether the error falls as quality rises (the best level's at most the default's, up to
    5 % of it) or stays under the documented bound at every level."""
    return min(errors[1:]) <= 1.05 * errors[0] or max(errors) < bound


# --- temporal stability ---------------------------------------------------------------

ORBIT = (35.0, 59.0)  # camera azimuth, degrees from -z toward +x: the slice compositor's x/z switch inside


def orbit_scene(size: Size, azimuth: float, radius: float = 4.2, height: float = 0.9) -> Scene:
    """The cloud from a camera at `azimuth` degrees on a circle about the y axis."""
    a = np.radians(azimuth)
    eye = [radius * np.sin(a), height, -radius * np.cos(a)]
    return Scene(camera(size, eye), [cloud(size.voxels)], [SUN])


SUN_PATH = (20.0, 70.0)  # the moving sun's azimuth, degrees: the sweep's x/z switch at 45


def sun_scene(size: Size, azimuth: float, elevation: float = 30.0) -> Scene:
    """The cloud under a sun at `azimuth` degrees (from +z toward +x) and `elevation`."""
    a, e = np.radians(azimuth), np.radians(elevation)
    light = DirectionalLight([-np.cos(e) * np.sin(a), -np.sin(e), -np.cos(e) * np.cos(a)], [3, 3, 3])
    return Scene(camera(size, EYE), [cloud(size.voxels)], [light])


def sequence(kind: str, size: Size, frames: int | None = None):
    """(parameter values, scene of each) of the temporal sequence `kind`: "orbit" or "sun"."""
    n = frames or size.frames
    if kind == "orbit":
        values = np.linspace(*ORBIT, n)
        return values, [orbit_scene(size, a) for a in values]
    values = np.linspace(*SUN_PATH, n)
    return values, [sun_scene(size, a) for a in values]


def flicker(zbuffer: list, raytrace: list) -> dict:
    """Frame-to-frame change of a sequence's frames: per step i -> i + 1, zbuffer's change
    (relative RMS of the difference against the frame), raytrace's own (the scene's), and
    the method's: the change of zbuffer's error (zbuffer - raytrace) relative to the frame,
    what flickers on top of what the scene does. All (frames - 1,) arrays."""
    zb, rt = (np.asarray(x, np.float64)[..., :3] for x in (zbuffer, raytrace))
    norm = np.sqrt((rt[1:] ** 2).reshape(len(rt) - 1, -1).mean(1))
    def rms(a):
        return np.sqrt((a ** 2).reshape(len(a), -1).mean(1)) / norm
    err = zb - rt
    return {"zbuffer": rms(zb[1:] - zb[:-1]), "raytrace": rms(rt[1:] - rt[:-1]), "method": rms(err[1:] - err[:-1]),
            "error": rms(err[1:])}


def popping(method_change: np.ndarray, around: int = 4) -> float:
    """The largest ratio of a step's change of the method's error (flicker()["method"]) to
    the median of the `around` steps on either side: a pop stands out of the flicker of the
    frames around it."""
    m = np.asarray(method_change, np.float64)
    return float(max(m[i] / np.median(np.delete(m[max(0, i - around):i + around + 1], min(i, around)))
                     for i in range(len(m))))


def picture(path, case: str, frames: dict, errors: dict) -> None:
    """A PNG of one case: each quality level's zbuffer frame, the reference and the default
    frame's error (|zbuffer - reference|, brightened), all at one exposure (the reference's
    99.5th percentile to 1) and with Reinhard's x / (1 + x)."""
    from skyfire.pipelines.bench import pyplot
    plt = pyplot()
    ref = frames["reference"][..., :3]
    scale = 1.0 / max(float(np.percentile(ref, 99.5)), 1e-12)
    panels = [(label, rgba[..., :3], f"{errors[label] * 100:.2f} %") for label, rgba in frames.items()
              if label != "reference"]
    panels += [("reference", ref, ""), ("|default - reference| x 4", 4 * np.abs(frames["default"][..., :3] - ref), "")]
    fig, axes = plt.subplots(1, len(panels), figsize=(3.2 * len(panels), 3.2 * ref.shape[0] / ref.shape[1] + 0.6))
    for ax, (label, rgb, note) in zip(axes, panels):
        x = np.clip(rgb * scale, 0, None)
        ax.imshow(np.minimum(2 * x / (1 + x), 1.0), interpolation="nearest")
        ax.set_title(f"{label}\n{note}", fontsize=8)
        ax.axis("off")
    fig.suptitle(case, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


# --- skyfire bench stability ----------------------------------------------------------

def sequence_flicker(renderer, kind: str, size: Size, px: np.ndarray) -> dict:
    """The temporal sequence `kind` at pixels px: converged raytrace's frames, and zbuffer's
    with the slice compositor's and the light sweep's two axes blended near their switches
    (the default) and without (BLEND_BAND and SWEEP_BLEND_BAND 0, before the blends);
    flicker() and popping() of each, and the principal axis of each frame."""
    import skyfire.render.composite as composite
    import skyfire.render.sweep as sweep
    from skyfire.render.gpu_scene import pack_scene
    values, scenes = sequence(kind, size)
    rt = [renderer.render(s, RenderSettings(**CONVERGED), pixels=px).rgba for s in scenes]
    out = {"values": values.tolist(), "raytrace_change": None, "ways": {}}
    bands = composite.BLEND_BAND, sweep.SWEEP_BLEND_BAND
    for way, widths in (("axes switched (before)", (0.0, 0.0)), ("axes blended", bands)):
        composite.BLEND_BAND, sweep.SWEEP_BLEND_BAND = widths
        try:
            zb = [at(renderer.render(s).rgba, px) for s in scenes]
            plans = [composite.composite_plan(pack_scene(s), RenderSettings()) for s in scenes]
        finally:
            composite.BLEND_BAND, sweep.SWEEP_BLEND_BAND = bands
        change = flicker(zb, rt)
        out["raytrace_change"] = change["raytrace"].tolist()
        out["ways"][way] = {"method": change["method"].tolist(), "zbuffer": change["zbuffer"].tolist(),
                            "error": change["error"].tolist(), "popping": popping(change["method"]),
                            "axes": [None if p is None else p.axis for p in plans],
                            "blended": [p is not None and p.blend is not None for p in plans]}
    return out


def run(args) -> dict:
    """``skyfire bench stability``: every case at the bench's size (--stability-size) at each
    quality level and raytrace at its defaults, against its reference on a lattice of
    --reference-rays pixels (whole images where the case asks); the temporal sequences'
    flicker before and after the blend; a table (stdout and stability.md), stability.json
    and PNGs of the --pictures worst cases in --out."""
    import json
    import time
    from pathlib import Path

    from skyfire.pipelines.bench import lattice
    from skyfire.render import Renderer
    renderer = Renderer(args.device)
    size = SIZES[args.stability_size]
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    print(f"device: {renderer.description}; {size.width}x{size.height}, {size.voxels} voxels along the cloud's box")
    grid_px = lattice(size.width, size.height, args.reference_rays)
    rows = []
    for case in CASES.values():
        t = time.perf_counter()
        row = measure(renderer, case, size, None if case.whole_image or case.metric == "flux" else grid_px,
                      raytrace=True)
        rows.append(row)
        print(f"  {case.name:<20} zbuffer {' / '.join(f'{e * 100:.2f}' for e in row.errors)} %, raytrace "
              f"{row.raytrace['error'] * 100:.2f} %, {'pass' if passes(row) else 'FAIL'} ({time.perf_counter() - t:.0f} s)",
              flush=True)
    temporal = {}
    for kind in ("orbit", "sun"):
        t = time.perf_counter()
        temporal[kind] = sequence_flicker(renderer, kind, size, grid_px)
        print(f"  {kind} sequence ({time.perf_counter() - t:.0f} s)", flush=True)
    table = stability_table(rows, temporal)
    print("\n".join(table))
    worst = sorted((r for r in rows if r.metric == "rrms"), key=lambda r: -r.errors[0])[:args.pictures]
    for row in worst:
        frames = {}
        again = measure(renderer, CASES[row.case], size, None, frames)
        picture(out / f"stability_{row.case}.png", row.case, frames,
                {lv["label"]: lv["error"] for lv in again.levels})
    (out / "stability.md").write_text("\n".join(table) + "\n")
    report = {"size": dataclasses.asdict(size), "cases": [_row_json(r) for r in rows], "temporal": temporal}
    (out / "stability.json").write_text(json.dumps(report, indent=2))
    print(f"wrote {out / 'stability.md'}, {out / 'stability.json'} and pictures of "
          f"{', '.join(r.case for r in worst)}")
    return report


def _row_json(row: Row) -> dict:
    return {"case": row.case, "what": row.what, "metric": row.metric, "pass": passes(row),
            "levels": [{**{k: v for k, v in lv.items() if k != "checks"}, "checks": dataclasses.asdict(lv["checks"])}
                       for lv in row.levels],
            "raytrace": {"error": row.raytrace["error"], "checks": dataclasses.asdict(row.raytrace["checks"])}}


def stability_table(rows: list, temporal: dict) -> list[str]:
    """The bench's table (Markdown): scene, method, settings, error, flicker, pass/fail."""
    lines = ["| scene | method | settings | error | flicker | checks | pass |", "|---|---|---|---|---|---|---|"]
    for row in rows:
        unit = "flux " if row.metric == "flux" else ""
        for lv in row.levels:
            lines.append(f"| {row.case} | zbuffer | {lv['label']} ({lv['composite']}) | {unit}{lv['error'] * 100:.2f} % "
                         f"| | {'ok' if lv['checks'].ok else ', '.join(lv['checks'].failures())} "
                         f"| {'pass' if passes(row) else 'FAIL'} |")
        rt = row.raytrace
        lines.append(f"| {row.case} | raytrace | step 1 | {unit}{rt['error'] * 100:.2f} % | | "
                     f"{'ok' if rt['checks'].ok else ', '.join(rt['checks'].failures())} | |")
    for kind, seq in temporal.items():
        own = np.asarray(seq["raytrace_change"])
        for way, m in seq["ways"].items():
            method = np.asarray(m["method"])
            lines.append(f"| {kind}, {len(seq['values'])} frames | zbuffer | default, {way} | "
                         f"mean {np.mean(m['error']) * 100:.2f} % | method {method.mean() * 100:.2f} % mean, "
                         f"{method.max() * 100:.2f} % max, popping {m['popping']:.2f}; raytrace's own "
                         f"{own.mean() * 100:.2f} % mean | | {'pass' if m['popping'] < POPPING_LIMIT else 'FAIL'} |")
    return lines


# the bench's popping verdict (tests/tolerances.py POPPING_RATIO: the same bound)
POPPING_LIMIT = 2.0
