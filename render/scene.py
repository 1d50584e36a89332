"""Scene model: volumes (voxel grids in world boxes), materials, lights, camera.

Names here are the config keys (``pipelines/config.py``) and the keyword arguments of the
Python API. Optical constants live in :class:`Material` (with its phase function and its
emission, render/emission.py), apart from the grid of channels they scale
(:class:`Volume`), as in pbrt-v4 and Mitsuba 3.

Grid convention (as Mitsuba 3's grid volumes): a channel ``density : (nz, ny, nx) float32``
holds values at cell centres, centre ``(i, j, k)`` (x, y, z index) at
``bbox_min + (i + 0.5, j + 0.5, k + 0.5) * voxel_size``; values are trilinear between
centres, clamped to the outermost centres within half a voxel of a face, zero outside.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .emission import Emission, NoEmission, emission_from_spec
from .phase import Phase
from .sky import SkyLight

BLENDS = {"over": 0, "add": 1}


def _vec3(value, name: str) -> np.ndarray:
    v = np.asarray(value, np.float64).reshape(-1)
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        raise ValueError(f"'{name}' must be 3 finite numbers, got {value!r}")
    return v


def _rgb(value, name: str, nonneg: bool = True) -> np.ndarray:
    if np.isscalar(value):
        value = [value] * 3
    v = _vec3(value, name)
    if nonneg and np.any(v < 0):
        raise ValueError(f"'{name}' must be >= 0, got {value!r}")
    return v


@dataclass
class Attenuation:
    """The paper's shadow attenuation curve: the density written into the shadow buffer is
    ``scale * density ** exponent`` (identity by default), so artists can soften or harden
    self-shadowing without changing what the eye sees."""

    scale: float = 1.0
    exponent: float = 1.0

    def __post_init__(self):
        if not (self.scale >= 0 and np.isfinite(self.scale)):
            raise ValueError(f"'attenuation.scale' must be >= 0, got {self.scale}")
        if not (self.exponent > 0 and np.isfinite(self.exponent)):
            raise ValueError(f"'attenuation.exponent' must be > 0, got {self.exponent}")

    def __call__(self, density: np.ndarray) -> np.ndarray:
        return self.scale * np.power(np.maximum(density, 0.0), self.exponent)


@dataclass
class Material:
    """Optical constants of a medium, per unit density.

    sigma_t : extinction per world unit at density 1 (extinction = sigma_t * density).
    albedo : RGB single-scattering albedo in [0, 1]; sigma_s = albedo * sigma_t.
    phase : :class:`Phase` (or a config table) for light scattered by the medium.
    emission : what the medium emits per world unit (render/emission.py): an RGB radiance
        per world unit at density 1 (source = emission * density), or an Emission
        (blackbody from the temperature channel, the emission channel, ...) or its table.
    Kd, Ks, Shi : the paper's diffuse / specular (Phong exponent Shi) terms for voxels with
        normals from the density gradient, per unit extinction, weighted by albedo; 0 = off.
    blend : "over" (a scattering, absorbing medium, eq. 11) or "add" (self-luminous and
        transparent, eq. 12: its emission is added and it neither absorbs nor shadows).
    attenuation : :class:`Attenuation` applied to the density seen by shadow rays only.
    """

    sigma_t: float = 1.0
    albedo: np.ndarray = field(default_factory=lambda: np.ones(3))
    phase: Phase = field(default_factory=Phase)
    emission: Emission = field(default_factory=NoEmission)
    Kd: float = 0.0
    Ks: float = 0.0
    Shi: float = 10.0
    blend: str = "over"
    attenuation: Attenuation = field(default_factory=Attenuation)

    def __post_init__(self):
        if not (np.isfinite(self.sigma_t) and self.sigma_t >= 0):
            raise ValueError(f"'sigma_t' must be a finite number >= 0, got {self.sigma_t}")
        self.albedo = _rgb(self.albedo, "albedo")
        if np.any(self.albedo > 1):
            raise ValueError(f"'albedo' must be in [0, 1], got {self.albedo.tolist()}")
        self.emission = emission_from_spec(self.emission)
        self.phase = Phase.from_spec(self.phase)
        if isinstance(self.attenuation, dict):
            self.attenuation = Attenuation(**self.attenuation)
        for name in ("Kd", "Ks", "Shi"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0):
                raise ValueError(f"'{name}' must be a finite number >= 0, got {v}")
        if self.blend not in BLENDS:
            raise ValueError(f"'blend' must be one of {sorted(BLENDS)}, got {self.blend!r}")

    @property
    def occludes(self) -> bool:
        """Whether the medium absorbs light (takes part in shadows and eye transmittance)."""
        return self.blend == "over" and self.sigma_t > 0


def rotation_matrix(rotation) -> np.ndarray:
    """3x3 rotation from ``None`` (identity), Euler angles ``[rx, ry, rz]`` in degrees
    (applied x, then y, then z), or a 3x3 matrix."""
    if rotation is None:
        return np.eye(3)
    r = np.asarray(rotation, np.float64)
    if r.shape == (3, 3):
        if not np.allclose(r @ r.T, np.eye(3), atol=1e-6) or np.linalg.det(r) < 0:
            raise ValueError("'rotation' matrix must be a proper rotation (orthonormal, det 1)")
        return r
    ax, ay, az = np.radians(_vec3(r, "rotation"))
    cx, sx, cy, sy, cz, sz = np.cos(ax), np.sin(ax), np.cos(ay), np.sin(ay), np.cos(az), np.sin(az)
    rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return rz @ ry @ rx


# channel name -> components per voxel: what a volume may hold (phenomena/data.py names)
CHANNELS = {"density": 1, "temperature": 1, "emission": 3}
# A volume's reconstruction between voxel centres (Mitsuba's gridvolume `filter_type`):
# kernel codes (kernels/medium.h FILTER_*)
FILTERS = {"trilinear": 0, "catmull_rom": 1}


class ChannelProvider:
    """What a :class:`Volume` needs from channels that are not plain arrays (metaball
    particles splatted on the device, a bolt's capsules): the provider builds its grid's
    channels itself.

    channels : the names (CHANNELS) it builds.
    shape : (nz, ny, nx) of the grid it builds.
    bbox_min, bbox_max : (3,) float64 world box of that grid, or None (the Volume's own).
    to_arrays(world_to_index) -> {name: (nz, ny, nx[, 3]) float32}: the NumPy reference build.
    upload(gpu, world_to_index, out, offsets, occupancy, state): the device build into the
        float buffer `out`, channel c's nz*ny*nx floats (x fastest; the 3 components of
        "emission" one such grid after another) from float index offsets[c] on; where
        writes_occupancy and occupancy = (buffer, byte offset), the grid's occupancy there
        (Compositor.occupancy's bytes, written by the build instead of a pass over the grid);
        state: None, or a dict the caller keeps for this place of `out` (buffer, offsets)
        and this kind of provider, new whenever anything else may have written there: what
        the provider may keep to know of what it left there.
    key() -> hashable or None: equal for two providers exactly when they build the same
        channels (given the same world_to_index), so that a renderer keeps what it built for
        the previous frame while nothing changed (a still cloud under a moving camera or
        sun); None, the default, builds every frame.
    has_field : whether field(world_to_index) gives the channels between voxel centres too,
        which ``raytrace`` samples instead of the grid (metaball particles: the particles
        themselves, :class:`skyfire.render.particle_field.ParticleField`); False, the
        default: the grid, trilinear, is the channel.
    world_to_index : (3, 4) float64 affine of the volume (see Volume.world_to_index).
    """

    channels: tuple = ("density",)
    shape: tuple[int, int, int]
    bbox_min = None
    bbox_max = None
    has_field = False
    writes_occupancy = False

    def key(self):
        return None

    def to_arrays(self, world_to_index: np.ndarray) -> dict:
        raise NotImplementedError

    def upload(self, gpu, world_to_index: np.ndarray, out, offsets: dict, occupancy=None, state=None):
        raise NotImplementedError

    def field(self, world_to_index: np.ndarray):
        raise NotImplementedError


# plain-data kind (phenomena/data.py) -> the ChannelProvider class that builds it
PROVIDERS: dict = {}


def provider(kind: str):
    """Register a ChannelProvider class as the builder of plain data of ``kind``; the class
    is made from the data: ``cls(data)``."""
    def register(cls):
        PROVIDERS[kind] = cls
        return cls
    return register


def _check_channel(name: str, grid, where: str) -> np.ndarray:
    if name not in CHANNELS:
        raise ValueError(f"{where}: unknown channel {name!r} (known: {', '.join(CHANNELS)})")
    g = np.ascontiguousarray(grid, np.float32)
    want = 3 if CHANNELS[name] == 1 else 4
    if g.ndim != want or min(g.shape) < 1 or (want == 4 and g.shape[3] != 3):
        shape = "(nz, ny, nx)" if want == 3 else "(nz, ny, nx, 3)"
        raise ValueError(f"{where}: {name} must be a {shape} array, got shape {g.shape}")
    if not np.all(np.isfinite(g)):
        raise ValueError(f"{where}: {name} contains NaN or infinity")
    if g.size and g.min() < 0:
        raise ValueError(f"{where}: {name} must be >= 0 (min {float(g.min())})")
    return g


# the box's corners in units of its size, x slowest (Volume.corners)
_UNIT_CORNERS = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], np.float64)


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a x b of two 3-vectors (np.cross costs ten times this on small arrays)."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


@dataclass
class Volume:
    """A 3D texture: named channels on a grid placed in a world box, with its material.

    channels : a (nz, ny, nx) float32 array (the density), a dict {name: array} of
        CHANNELS ("density" >= 0, dimensionless, scales the material's constants;
        "temperature" in kelvin; "emission" (nz, ny, nx, 3) RGB radiance per world unit),
        a :class:`ChannelProvider` that builds them itself (metaball particles splatted on
        the device), or plain data of a kind in PROVIDERS (skyfire.phenomena.data), which
        brings its own box.
    bbox_min, bbox_max : world corners of the box before rotation (None: the provider's).
    rotation : optional rotation of the box about its centre (see :func:`rotation_matrix`).
    filter_type : how the channels are reconstructed between voxel centres (FILTERS):
        "trilinear" (8 voxels; exact for linear fields) or "catmull_rom" (tricubic, 64 voxels,
        clamped at 0; exact for quadratic fields: steep fields such as a black body's
        emission need fewer voxels). Rendered by "raytrace" (raytrace_density "grid", or a
        grid volume) and by "zbuffer" with either compositor (docs/explosion.md).
    """

    channels: object
    bbox_min: np.ndarray | None = None
    bbox_max: np.ndarray | None = None
    material: Material = field(default_factory=Material)
    rotation: np.ndarray | None = None
    name: str = "volume"
    filter_type: str = "trilinear"

    def __post_init__(self):
        if self.filter_type not in FILTERS:
            raise ValueError(f"{self.name}: 'filter_type' must be one of {list(FILTERS)}, got {self.filter_type!r}")
        kind = getattr(self.channels, "kind", None)
        if kind is not None and not isinstance(self.channels, ChannelProvider):
            if kind not in PROVIDERS:
                raise ValueError(f"{self.name}: no provider builds {kind!r} data (known: {sorted(PROVIDERS)})")
            self.channels = PROVIDERS[kind](self.channels)
        if isinstance(self.channels, ChannelProvider):
            if self.bbox_min is None and self.bbox_max is None and self.channels.bbox_min is not None:
                self.bbox_min, self.bbox_max = self.channels.bbox_min, self.channels.bbox_max
            names = tuple(self.channels.channels)
        else:
            grids = self.channels if isinstance(self.channels, dict) else {"density": self.channels}
            if not grids:
                raise ValueError(f"{self.name}: a volume needs at least one channel")
            grids = {k: _check_channel(k, g, self.name) for k, g in grids.items()}
            shapes = {g.shape[:3] for g in grids.values()}
            if len(shapes) != 1:
                raise ValueError(f"{self.name}: channels of different shapes: "
                                 f"{ {k: g.shape[:3] for k, g in grids.items()} }")
            self.channels = grids
            names = tuple(grids)
        missing = [c for c in self.material.emission.channels if c not in names]
        if missing:
            raise ValueError(f"{self.name}: emission type {self.material.emission.type!r} reads the "
                             f"{missing[0]} channel, which the volume does not have (it has {', '.join(names)})")
        self._validate_box()

    def _validate_box(self):
        if self.bbox_min is None or self.bbox_max is None:
            raise ValueError(f"{self.name}: 'bbox_min' and 'bbox_max' are needed")
        self.bbox_min = _vec3(self.bbox_min, "bbox_min")
        self.bbox_max = _vec3(self.bbox_max, "bbox_max")
        if np.any(self.bbox_max <= self.bbox_min):
            raise ValueError(f"{self.name}: box has zero or negative size: bbox_min {self.bbox_min.tolist()}, "
                             f"bbox_max {self.bbox_max.tolist()}")
        self.rotation = rotation_matrix(self.rotation)

    @property
    def provider(self) -> ChannelProvider | None:
        """The ChannelProvider that builds the channels, or None for arrays."""
        return self.channels if isinstance(self.channels, ChannelProvider) else None

    @property
    def channel_names(self) -> tuple:
        return tuple(self.channels.channels) if self.provider else tuple(self.channels)

    @property
    def shape(self) -> tuple[int, int, int]:
        if self.provider:
            return tuple(self.provider.shape)
        return next(iter(self.channels.values())).shape[:3]

    def arrays(self) -> dict:
        """{name: array} on the host (built by the provider's NumPy path if needed)."""
        if self.provider:
            return self.provider.to_arrays(self.world_to_index())
        return self.channels

    def density_array(self) -> np.ndarray:
        """(nz, ny, nx) float32 density on the host, zeros for a volume without one."""
        return self.arrays().get("density", np.zeros(self.shape, np.float32))

    @property
    def dims(self) -> np.ndarray:
        """(nx, ny, nz) int."""
        return np.array(self.shape[::-1])

    @property
    def voxel_size(self) -> np.ndarray:
        """World size of one voxel along x, y, z."""
        return (self.bbox_max - self.bbox_min) / self.dims

    @property
    def center(self) -> np.ndarray:
        return 0.5 * (self.bbox_min + self.bbox_max)

    def index_to_world(self) -> np.ndarray:
        """(3, 4) affine: continuous voxel index (x, y, z; centre of voxel i at i) -> world."""
        voxel, center = self.voxel_size, self.center
        m = np.empty((3, 4))
        m[:, :3] = self.rotation * voxel  # rotation @ diag(voxel)
        m[:, 3] = self.rotation @ (self.bbox_min + 0.5 * voxel - center) + center
        return m

    def world_to_index(self) -> np.ndarray:
        """(3, 4) affine: world -> continuous voxel index."""
        m = self.index_to_world()
        out = np.empty((3, 4))
        out[:, :3] = np.linalg.inv(m[:, :3])
        out[:, 3] = -out[:, :3] @ m[:, 3]
        return out

    def corners(self) -> np.ndarray:
        """(8, 3) world corners of the (rotated) box."""
        corners = self.bbox_min + _UNIT_CORNERS * (self.bbox_max - self.bbox_min)
        return (corners - self.center) @ self.rotation.T + self.center

    def world_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Axis-aligned world bounds of the (rotated) box."""
        corners = self.corners()
        return corners.min(0), corners.max(0)

    def distance(self, point) -> float:
        """World distance from `point` to the box's world bounds (0 inside)."""
        lo, hi = self.world_bounds()
        p = np.asarray(point, np.float64)
        return float(np.linalg.norm(p - np.clip(p, lo, hi)))


@dataclass
class DirectionalLight:
    """direction : the direction the light travels (normalised here).
    irradiance : RGB irradiance on a surface facing the light (Mitsuba 3 ``directional``)."""

    direction: np.ndarray
    irradiance: np.ndarray = field(default_factory=lambda: np.ones(3))
    type = "directional"

    def __post_init__(self):
        d = _vec3(self.direction, "direction")
        n = np.linalg.norm(d)
        if n == 0:
            raise ValueError("'direction' of a directional light must be non-zero")
        self.direction = d / n
        self.irradiance = _rgb(self.irradiance, "irradiance")


@dataclass
class PointLight:
    """position : world position. intensity : RGB radiant intensity. radius : world size
    of the light (>= 0): irradiance at distance d is intensity / (d**2 + radius**2), finite
    at the light (a cluster of a lightning channel's segments; 0: a point, intensity /
    d**2). Shadows are cast from its position."""

    position: np.ndarray
    intensity: np.ndarray = field(default_factory=lambda: np.ones(3))
    radius: float = 0.0
    type = "point"

    def __post_init__(self):
        self.position = _vec3(self.position, "position")
        self.intensity = _rgb(self.intensity, "intensity")
        if not (np.isfinite(self.radius) and self.radius >= 0):
            raise ValueError(f"'radius' of a point light must be a number >= 0, got {self.radius!r}")


@dataclass
class AmbientLight:
    """radiance : RGB radiance arriving uniformly from all directions, unshadowed (the
    paper's Ia); a medium scatters ``albedo * sigma_t * density * radiance`` of it."""

    radiance: np.ndarray = field(default_factory=lambda: np.zeros(3))
    type = "ambient"

    def __post_init__(self):
        self.radiance = _rgb(self.radiance, "radiance")


LIGHTS = {"directional": DirectionalLight, "point": PointLight, "ambient": AmbientLight, "sky": SkyLight}


@dataclass
class Camera:
    """Pinhole camera. fov_y : vertical field of view in degrees. Pixel (0, 0) is the
    top-left pixel; rays pass through pixel centres."""

    position: np.ndarray
    look_at: np.ndarray
    up: np.ndarray = field(default_factory=lambda: np.array([0.0, 1.0, 0.0]))
    fov_y: float = 30.0
    width: int = 500
    height: int = 424

    def __post_init__(self):
        self.position = _vec3(self.position, "position")
        self.look_at = _vec3(self.look_at, "look_at")
        self.up = _vec3(self.up, "up")
        if np.allclose(self.position, self.look_at):
            raise ValueError("camera 'look_at' equals 'position'")
        f = self.forward
        if np.linalg.norm(np.cross(f, self.up)) < 1e-9:
            raise ValueError("camera 'up' is parallel to the view direction")
        if not 0 < self.fov_y < 180:
            raise ValueError(f"camera 'fov_y' must be in (0, 180) degrees, got {self.fov_y}")
        for name in ("width", "height"):
            v = getattr(self, name)
            if int(v) != v or v < 1:
                raise ValueError(f"camera '{name}' must be a positive integer, got {v!r}")
            setattr(self, name, int(v))

    @property
    def forward(self) -> np.ndarray:
        f = self.look_at - self.position
        return f / np.linalg.norm(f)

    def basis(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(right, true_up, forward), orthonormal, right-handed image: +x right, +y up."""
        f = self.forward
        r = _cross(f, self.up)
        r /= np.sqrt(r @ r)
        return r, _cross(r, f), f

    def raster(self) -> np.ndarray:
        """(4, 4) float32 rows: origin, and the directions (unnormalised) of pixel (0,0)'s
        corner, one pixel step in x and one in y: dir(px, py) = d00 + px*dx + py*dy for the
        continuous pixel coordinate (centre of pixel (i, j) at (i + 0.5, j + 0.5))."""
        r, u, f = self.basis()
        th = np.tan(np.radians(self.fov_y) / 2)
        tw = th * self.width / self.height
        dx = r * (2 * tw / self.width)
        dy = -u * (2 * th / self.height)
        d00 = f - r * tw + u * th
        out = np.zeros((4, 4), np.float32)
        out[0, :3], out[1, :3], out[2, :3], out[3, :3] = self.position, d00, dx, dy
        return out

    def rays(self, px: np.ndarray, py: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Origin (3,) and unit directions (..., 3) for continuous pixel coordinates."""
        m = self.raster().astype(np.float64)
        d = m[1, :3] + np.asarray(px)[..., None] * m[2, :3] + np.asarray(py)[..., None] * m[3, :3]
        return m[0, :3], d / np.linalg.norm(d, axis=-1, keepdims=True)


@dataclass
class Scene:
    """Everything one frame needs. background : RGB radiance behind all volumes; with a
    sky light (at most one) the sky's radiance along each eye ray instead (render/sky.py),
    and this must be left black."""

    camera: Camera
    volumes: list[Volume] = field(default_factory=list)
    lights: list = field(default_factory=list)
    background: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def __post_init__(self):
        self.background = _rgb(self.background, "background")
        skies = sum(isinstance(l, SkyLight) for l in self.lights)
        if skies > 1:
            raise ValueError(f"a scene has at most one sky light, got {skies}")
        if skies and np.any(self.background != 0):
            raise ValueError(f"'background' is the sky's where there is a sky light (its radiance along each eye "
                             f"ray): leave it out, got {self.background.tolist()}")

    @property
    def sky(self) -> SkyLight | None:
        """The sky light, if any."""
        return next((l for l in self.lights if isinstance(l, SkyLight)), None)

    @property
    def ambient(self) -> np.ndarray:
        """Summed ambient radiance of all ambient lights and the sky's (SkyLight.ambient)."""
        return sum((l.radiance if isinstance(l, AmbientLight) else l.ambient for l in self.lights
                    if isinstance(l, (AmbientLight, SkyLight))), np.zeros(3))

    @property
    def direct_lights(self) -> list:
        """The lights that cast shadows: directional and point lights and the sky's sun."""
        return [l.sun_light() if isinstance(l, SkyLight) else l for l in self.lights if not isinstance(l, AmbientLight)]
