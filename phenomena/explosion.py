"""Explosion fire as metaball particles carrying temperature and soot (the paper's 3.3).

A fireball that expands fast, rises by buoyancy, rolls, cools and leaves soot, moved by a
cheap procedural flow (no fluid solver). Every frame is a pure function of the parameters
and the time t in seconds, in closed form (no steps, no state between frames), seeded.

Particles. Each particle i has a label drawn once from the seed: a point xi_i of the unit
ball (uniform; q_i = |xi_i|, 0 at the core, 1 at the edge), a size and a heat. At time t
its centre is::

    x_i(t) = centre + h_i(t) * up + R(t) * F(t) roll(xi_i + A(t) u(xi_i, t), phi(t))

- R(t), the fireball's radius (world units): the blast's
  ``radius * (s0 + (1 - s0) (1 - exp(-t / expansion_time)))**(2/5)``, Sedov-Taylor's
  R ~ t^(2/5) early (fast, slowing), saturating at ``radius`` (s0 = 0.05**(5/2): R(0) is
  0.05 radius), plus ENTRAINMENT times the height risen: a rising thermal grows as it
  takes in air. Radial, homologous expansion.
- rise(t), the core's height: a buoyant thermal accelerating to ``rise_speed`` as the
  blast stalls, velocity ``rise_speed * (1 - exp(-t / tau_r))``, tau_r = duration / 4.
  Each particle rises by h_i(t): its velocity is the core's times
  1 - BUOYANCY_SHARE + BUOYANCY_SHARE * theta_i / theta_core (its buoyancy relative to the
  core's, integrated in closed form), so cooler gas lags below the fireball.
- roll: the vortex ring of a rising thermal (up through the middle, out over the top,
  down the sides, in under the bottom). In the fireball's frame, cylindrical (rho, height
  h) about the vertical, each point turns about the ring's core in the plane (s, h),
  s = rho^2, by ``-phi(t) * w(d)``, d its distance from the core (s, h) =
  (ROLL_CORE_S, ROLL_CORE_H), w(d) = (1 - (d / ROLL_CORE_S)^2)^2 inside that circle, 0
  outside (so s stays >= 0). Turning each circle about a centre by its own angle keeps
  area in (s, h), and volume is ds dh dazimuth / 2, so the roll keeps volume exactly (its
  flow is divergence-free). phi(t) = roll * rise(t) / radius: the ring turns as the
  thermal rises.
- F(t) = diag(f, 1 / f^2, f), f = 1 + FLATTENING * rise(t) / radius: the rising thermal
  spreads into a cap, keeping its volume.
- u: turbulence, a divergence-free random field (kinematic simulation, Fung et al. 1992):
  u(y, t) = sum_n a_n (e1_n cos(k_n . y + w_n t + p_n) + e2_n sin(...)), e1_n, e2_n unit
  vectors normal to k_n, so div u = -sum_n a_n k_n . (e1_n sin - e2_n cos) = 0 exactly:
  curl noise (the curl of a vector potential made of the same modes). TURBULENCE_MODES
  wave numbers log-spaced between 2 pi / 1 and 2 pi / 0.15 (in fireball radii), random
  directions, a_n^2 ~ k^(-5/3) dk (Kolmogorov), scaled to RMS |u| = 1; w_n grows as
  k^(2/3), the largest eddy turning once per ``duration``. A(t) = turbulence * R(t) / radius:
  the lumps grow with the fireball. Particles are displaced along u by A (volume kept to
  first order in A |grad u|), not integrated through it.

Temperature (kelvin) of particle i: ``T_amb + (T_core - T_amb) * theta_i(t)`` with
theta_i(t) = theta0_i * exp(-t / tau_i): Newton cooling toward the air, faster at the
edge, where the gas mixes with the air, tau_i = duration / (1 + EDGE_MIXING q_i^2);
theta0_i = clip(1 - EDGE_COOLING q_i^2 + HEAT_POCKETS n_i, THETA_MIN, 1), n_i in [-1, 1] the
noise tile at the label (pockets of hotter and cooler gas about HEAT_POCKET_SIZE radii
across). So the core starts at ``core_temperature`` and has lost 1/e of its excess at
t = duration (2400 K -> 1070 K by default); the edge starts near 1800 K and is mostly
below 1000 K by half the duration. Each particle's temperature only falls.

Soot (``density``, peak density, dimensionless, scaling the material's sigma_t):
``soot`` times the fuel's soot yield (``skyfire.phenomena.fuels``) at the particle's
temperature, through the largest yield of any temperature it has passed: soot once made
is kept as it cools (:func:`soot_formed`). Each particle's peak is divided by OVERLAP, the
mean number of particles' falloffs summed at a point inside (before the noise's change),
so that ``soot`` is about the density of the splatted field where the yield is 1. With
the sooty fuel, hot gas carries some incandescent soot (it is what glows: by Kirchhoff's
law a medium emits only as much as it absorbs) and cooling gas turns dark. Cooling
particles spread, radius times g = 1 + SMOKE_SPREAD (1 - theta / theta0), their peak
density divided by g^3 (the same soot in a bigger puff).

Noise (the splat's ``1 + a * noise(x)`` radius change): a periodic fBm tile
(:func:`skyfire.phenomena.noise.fbm_tile`) looked up in the fireball's own frame,
``u = 2**octaves * M (x - centre - rise(t) up) / (R(t) p) + u0`` with p the mean particle
radius in fireball radii, M a random rotation, u0 a random offset: one coarse noise cell
per particle radius, growing and rising with the fireball.

Box: at each time, the bounds of every particle's support (centre +- radius (1 + a)),
grown to the aspect of the grid so voxels are cubes: it moves and grows with the fireball
(with the defaults, radius 1: 0.13 across at t = 0, 1.8 at 0.1 s, 3.2 at 1 s, 5 at 3 s).
"""
from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

from .cloud import morton_order
from .data import Metaballs
from .fuels import Fuel, fuel as fuel_by_name
from .noise import fbm_tile, sample_tile

DEFAULT_COUNT = 13896        # the paper's explosion (section 4)
DEFAULT_RESOLUTION = 128
COLUMNS = ("x", "y", "z", "radius", "temperature", "soot")
UP = np.array([0.0, 1.0, 0.0])

INITIAL_RADIUS = 0.05        # R(0) / radius
EXPANSION_FRACTION = 0.08    # expansion_time / duration when not given
RISE_FRACTION = 0.25         # tau_r / duration
PARTICLE_RADIUS = 2.6        # mean particle radius * count^(1/3), fireball radii: ~1.6 spacings
SIZE_SPREAD = 0.25           # log-normal sigma of particle sizes
ROLL_CORE_S, ROLL_CORE_H = 0.6, 0.1   # the ring's core: rho = 0.77, a little above the middle
TURBULENCE_MODES = 16
TURBULENCE_WAVELENGTHS = (1.0, 0.15)  # fireball radii, largest and smallest eddy
EDGE_COOLING = 0.3           # theta0 falls to 0.7 at the edge
EDGE_MIXING = 1.0            # the edge cools 2x faster than the core
HEAT_POCKETS = 0.4           # amplitude of the noise in theta0
HEAT_POCKET_SIZE = 0.4       # coarse noise cell of the pockets, fireball radii
THETA_MIN = 0.05
SMOKE_SPREAD = 0.6
ENTRAINMENT = 0.25           # a thermal's radius grows by this much per height risen
FLATTENING = 0.1             # f - 1 per radius risen: width / height = f^3
BUOYANCY_SHARE = 0.5         # of a particle's rise, the part its own buoyancy drives
RISE_RADII = 2.0             # rise_speed / (radius / duration) when not given
# the mean sum of F over the particles at a point inside: number density N / (4/3 pi R^3)
# times a particle's integral of F, 4 pi r^3 * 16/315, with E[r^3] of the log-normal sizes
OVERLAP = (64.0 * np.pi / 315.0 * PARTICLE_RADIUS ** 3 * np.exp(3.0 * SIZE_SPREAD ** 2)
           / (4.0 / 3.0 * np.pi))


def _vec3(value, name: str) -> np.ndarray:
    v = np.asarray(value, np.float64).reshape(-1)
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        raise ValueError(f"explosion '{name}' must be 3 finite numbers, got {value!r}")
    return v


def _rotation(rng: np.random.Generator) -> np.ndarray:
    """A uniformly random proper rotation (3, 3)."""
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    rot = q * np.sign(np.diag(r))
    if np.linalg.det(rot) < 0:
        rot[:, 0] = -rot[:, 0]
    return rot


def soot_formed(fuel: Fuel, temperature) -> np.ndarray:
    """(...,) float64: the largest soot yield of ``fuel`` at or above ``temperature`` (K):
    the soot gas holds once it has cooled to there from hotter, soot being kept as it
    cools. Exact for the fuel's piecewise-linear yield: on a segment the largest value
    between T and the knot above is the larger end, so it is max(yield(T), the running
    maximum of the knots above T)."""
    t = np.asarray(temperature, np.float64)
    above = np.maximum.accumulate(fuel.soot_yield[::-1])[::-1]  # max over knots >= each knot
    k = np.searchsorted(fuel.temperature, t, side="right")      # first knot above t
    beyond = np.append(above, 0.0)[k]
    return np.maximum(fuel.soot(t), beyond)


@dataclass
class Explosion:
    """An explosion's fireball; the field names are the keys of ``[[volumes]] type = "explosion"``.

    count : particles (13,896: the paper's). seed : seeds labels, noise and turbulence.
    centre : world point of the detonation (3 numbers). radius : world radius the blast
        expands to (> 0); the rising thermal grows on by entraining air.
    duration : s, the fire's time scale: the core's excess temperature falls by 1/e in
        it; expansion, rise and turbulence scale with it (> 0).
    fuel : a ``skyfire.phenomena.fuels.FUELS`` name; fuel_file : its CSV for "custom".
    soot : density of the splatted field where the soot yield is 1 (>= 0, dimensionless:
        scales the material's sigma_t); each particle's peak is soot * yield / OVERLAP.
    core_temperature, ambient_temperature : K, the core's at t = 0 and the air's
        (0 < ambient < core).
    expansion_time : s, the blast's time constant; None = 0.08 * duration.
    rise_speed : world units per second the core rises at once the blast has stalled;
        None = 2 * radius / duration.
    turbulence : RMS turbulent displacement at full size, in fireball radii (>= 0).
    roll : radians the vortex ring turns per fireball radius risen (>= 0).
    noise_amplitude : a in [0, 1), the particles' relative radius change at noise +-1.
    noise_octaves, noise_size : fBm octaves and tile cells per side (power of two).

    The tile and the labels are made once per Explosion: keep one for every frame.
    """

    count: int = DEFAULT_COUNT
    seed: int = 1
    centre: tuple = (0.0, 0.0, 0.0)
    radius: float = 1.0
    duration: float = 3.0
    fuel: str = "hydrocarbon"
    fuel_file: str | None = None
    soot: float = 1.0
    core_temperature: float = 2400.0
    ambient_temperature: float = 300.0
    expansion_time: float | None = None
    rise_speed: float | None = None
    turbulence: float = 0.22
    roll: float = 1.5
    noise_amplitude: float = 0.5
    noise_octaves: int = 4
    noise_size: int = 64

    def __post_init__(self):
        if int(self.count) != self.count or self.count < 1:
            raise ValueError(f"explosion 'count' must be a positive integer, got {self.count!r}")
        if int(self.seed) != self.seed or self.seed < 0:
            raise ValueError(f"explosion 'seed' must be an integer >= 0, got {self.seed!r}")
        self.count, self.seed = int(self.count), int(self.seed)
        self.centre = _vec3(self.centre, "centre")
        for name in ("radius", "duration", "expansion_time"):  # None: derived
            v = getattr(self, name)
            if v is not None and not (np.isfinite(v) and v > 0):
                raise ValueError(f"explosion '{name}' must be a number > 0, got {v!r}")
        for name in ("soot", "turbulence", "roll", "rise_speed"):
            v = getattr(self, name)
            if v is not None and not (np.isfinite(v) and v >= 0):
                raise ValueError(f"explosion '{name}' must be a number >= 0, got {v!r}")
        if not (np.isfinite(self.ambient_temperature) and np.isfinite(self.core_temperature)
                and 0 < self.ambient_temperature < self.core_temperature):
            raise ValueError(f"explosion 'core_temperature' must exceed 'ambient_temperature' and that 0 K, got "
                             f"{self.core_temperature!r} and {self.ambient_temperature!r}")
        if not 0.0 <= self.noise_amplitude < 1.0:
            raise ValueError(f"explosion 'noise_amplitude' must be in [0, 1), got {self.noise_amplitude}")
        self._fuel = fuel_by_name(self.fuel, self.fuel_file)
        self._tile = fbm_tile([self.seed, 1], self.noise_size, self.noise_octaves)
        self._tile.flags.writeable = False  # one tile for every frame: renderers may keep what they made of it
        self._labels()

    @classmethod
    def keys(cls) -> tuple[str, ...]:
        """The config keys an Explosion takes."""
        return tuple(f.name for f in fields(cls))

    # -- labels (drawn once) --------------------------------------------------------------
    def _labels(self):
        rng = np.random.default_rng([self.seed, 0])
        n = self.count
        d = rng.normal(size=(n, 3))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        self._xi = d * rng.random(n)[:, None] ** (1.0 / 3.0)  # uniform in the unit ball
        self._xi32 = self._xi.astype(np.float32)
        q2 = np.einsum("ij,ij->i", self._xi, self._xi)
        self._mean_size = PARTICLE_RADIUS * n ** (-1.0 / 3.0)
        self._size = self._mean_size * np.exp(SIZE_SPREAD * rng.normal(size=n) - 0.5 * SIZE_SPREAD ** 2)
        pockets = 2.0 ** self.noise_octaves / HEAT_POCKET_SIZE * _rotation(rng)
        heat = sample_tile(self._tile, self._xi @ pockets.T + rng.uniform(0, self.noise_size, 3))
        self._theta0 = np.clip(1.0 - EDGE_COOLING * q2 + HEAT_POCKETS * heat, THETA_MIN, 1.0)
        self._rate = (1.0 + EDGE_MIXING * q2) / self.duration  # 1 / tau_i
        # turbulence modes (wave vectors in fireball radii)
        k = 2.0 * np.pi / np.geomspace(*TURBULENCE_WAVELENGTHS, TURBULENCE_MODES)
        direction = rng.normal(size=(TURBULENCE_MODES, 3))
        direction /= np.linalg.norm(direction, axis=1, keepdims=True)
        e1 = np.cross(direction, rng.normal(size=(TURBULENCE_MODES, 3)))
        e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
        amplitude = k ** (-1.0 / 3.0)  # sqrt(k^(-5/3) dk), dk ~ k on log spacing
        amplitude /= np.sqrt(np.sum(amplitude ** 2))
        self._wave = k[:, None] * direction
        # (2 M, 3): each mode's cos and sin directions, normal to its wave vector
        self._modes = np.concatenate([e1, np.cross(direction, e1)]) * np.tile(amplitude, 2)[:, None]
        self._omega = 2.0 * np.pi / self.duration * (k / k[0]) ** (2.0 / 3.0)
        self._phase = rng.uniform(0.0, 2.0 * np.pi, TURBULENCE_MODES)
        self._noise_frame = _rotation(rng), rng.uniform(0.0, self.noise_size, 3)

    # -- the flow ---------------------------------------------------------------------------
    @property
    def fuel_model(self) -> Fuel:
        """The :class:`skyfire.phenomena.fuels.Fuel` named by ``fuel`` (and ``fuel_file``)."""
        return self._fuel

    @property
    def _expansion_time(self) -> float:
        return EXPANSION_FRACTION * self.duration if self.expansion_time is None else float(self.expansion_time)

    @property
    def _rise_speed(self) -> float:
        return RISE_RADII * self.radius / self.duration if self.rise_speed is None else float(self.rise_speed)

    def fireball_radius(self, time) -> np.ndarray | float:
        """R(t), world units, at ``time`` s (a number or an array >= 0): the blast's
        radius plus what the rising thermal has entrained (module doc)."""
        s0 = INITIAL_RADIUS ** 2.5
        s = s0 + (1.0 - s0) * -np.expm1(-np.asarray(time, np.float64) / self._expansion_time)
        return self.radius * s ** 0.4 + ENTRAINMENT * self.rise(time)

    def rise(self, time) -> np.ndarray | float:
        """Height the fireball's centre has risen at ``time`` s, world units."""
        t = np.asarray(time, np.float64)
        tau = RISE_FRACTION * self.duration
        return self._rise_speed * (t + tau * np.expm1(-t / tau))

    @staticmethod
    def _flattening(risen: float) -> np.ndarray:
        """(3,) axis scales (f, 1 / f^2, f), f = 1 + FLATTENING * risen: a rising thermal
        spreads into a cap, keeping its volume."""
        f = 1.0 + FLATTENING * risen
        return np.array([f, 1.0 / (f * f), f])

    def _buoyant_rise(self, t: float) -> np.ndarray:
        """(N,) float64 world units each particle has risen at ``t``. Its velocity is the
        rise's times 1 - BUOYANCY_SHARE + BUOYANCY_SHARE * b_i, b_i its buoyancy relative to
        the core's, theta_i / theta_core = theta0_i exp(-mu_i t), mu_i = rate_i - 1 / duration
        (the rest is the thermal carrying it along), integrated in closed form: the core
        rises by :meth:`rise`, cooler gas lags."""
        tau = RISE_FRACTION * self.duration
        mu = self._rate - 1.0 / self.duration

        def decay(m):  # integral of exp(-m s) over [0, t]
            return np.where(m > 0, -np.expm1(-m * t) / np.where(m > 0, m, 1.0), t)

        own = self._rise_speed * self._theta0 * (decay(mu) - decay(mu + 1.0 / tau))
        return (1.0 - BUOYANCY_SHARE) * float(self.rise(t)) + BUOYANCY_SHARE * own

    def turbulence_velocity(self, y, time: float) -> np.ndarray:
        """(..., 3) u(y, t): the divergence-free turbulence field at points ``y`` (..., 3)
        of the fireball's frame (fireball radii), RMS |u| = 1 over space; computed in the
        dtype of ``y`` (float32 for the frames: NumPy's float32 cos and sin are several
        times faster, and 3e-5 of the field's size is far below a voxel). The phases are
        sums of products, not a matrix product: a (N, 3) x (3, M) product through a
        multithreaded BLAS took 3-4x longer on a busy machine (docs/explosion.md)."""
        y = np.asarray(y)
        if y.dtype != np.float32:
            y = y.astype(np.float64)
        wave, modes = self._wave.astype(y.dtype), self._modes.astype(y.dtype)
        theta = (self._omega * time + self._phase).astype(y.dtype) + y[..., 0:1] * wave[:, 0]
        theta += y[..., 1:2] * wave[:, 1]
        theta += y[..., 2:3] * wave[:, 2]
        waves = np.concatenate([np.cos(theta), np.sin(theta)], axis=-1)
        return np.stack([waves @ modes[:, 0], waves @ modes[:, 1], waves @ modes[:, 2]], axis=-1)

    def roll_map(self, y, angle: float) -> np.ndarray:
        """(..., 3) float64: points ``y`` (..., 3) of the fireball's frame turned by the
        vortex ring's roll through ``angle`` radians (volume-preserving; module doc)."""
        y = np.asarray(y, np.float64)
        s = y[..., 0] ** 2 + y[..., 2] ** 2
        ds, dh = s - ROLL_CORE_S, y[..., 1] - ROLL_CORE_H
        u2 = (ds * ds + dh * dh) / ROLL_CORE_S ** 2
        turn = -angle * np.where(u2 < 1.0, (1.0 - u2) ** 2, 0.0)
        c, sn = np.cos(turn), np.sin(turn)
        s_new = np.maximum(ROLL_CORE_S + c * ds - sn * dh, 0.0)  # >= 0 but for rounding
        out = np.empty_like(y)
        scale = np.sqrt(np.divide(s_new, s, out=np.ones_like(s), where=s > 0))
        out[..., 0], out[..., 2] = y[..., 0] * scale, y[..., 2] * scale
        out[..., 1] = ROLL_CORE_H + sn * ds + c * dh
        return out

    def _state(self, time: float):
        """Particles at ``time`` in label order: centres (N, 3), radius (N,), temperature
        (N,), soot (N,), float64."""
        t = float(time)
        if not (np.isfinite(t) and t >= 0):
            raise ValueError(f"explosion time must be a finite number of seconds >= 0, got {time!r}")
        r = float(self.fireball_radius(t))
        y = self._xi + self.turbulence * (r / self.radius) * self.turbulence_velocity(self._xi32, t)
        risen = float(self.rise(t)) / self.radius
        y = self.roll_map(y, self.roll * risen) * self._flattening(risen)
        cooled = np.exp(-t * self._rate)
        centres = self.centre + self._buoyant_rise(t)[:, None] * UP + r * y
        theta = self._theta0 * cooled
        temperature = self.ambient_temperature + (self.core_temperature - self.ambient_temperature) * theta
        spread = 1.0 + SMOKE_SPREAD * (1.0 - cooled)
        radius = r * self._size * spread
        # a spreading particle keeps its soot: its peak density falls as its volume grows
        soot = self.soot / OVERLAP * soot_formed(self._fuel, temperature) / spread ** 3
        return centres, radius, temperature, soot

    # -- data ----------------------------------------------------------------------------
    def particles(self, time: float = 0.0) -> np.ndarray:
        """(N, 6) float32 columns :data:`COLUMNS` (x, y, z, radius in world units,
        temperature K, soot peak density) at ``time`` s, in Z order of their centres."""
        centres, radius, temperature, soot = self._state(time)
        p = np.column_stack([centres, radius, temperature, soot])
        return p[morton_order(centres)].astype(np.float32)

    def peak_temperature(self, time: float = 0.0) -> float:
        """The hottest particle's temperature at ``time`` s, K."""
        theta = np.max(self._theta0 * np.exp(-float(time) * self._rate))
        return float(self.ambient_temperature + (self.core_temperature - self.ambient_temperature) * theta)

    def noise_tile(self) -> np.ndarray:
        """(n, n, n) float32 periodic fBm tile in [-1, 1], n = noise_size."""
        return self._tile

    def noise_to_tile(self, time: float = 0.0) -> np.ndarray:
        """(3, 4) float64 affine: world point -> tile cells at ``time`` (module doc)."""
        rot, u0 = self._noise_frame
        lin = 2.0 ** self.noise_octaves / (float(self.fireball_radius(time)) * self._mean_size) * rot
        origin = self.centre + float(self.rise(time)) * UP
        return np.hstack([lin, (u0 - lin @ origin)[:, None]])

    def metaballs(self, time: float = 0.0, resolution=DEFAULT_RESOLUTION) -> Metaballs:
        """The fireball at ``time`` s as :class:`skyfire.phenomena.data.Metaballs` with
        channels ``density`` (soot peak density) and ``temperature`` (K) per particle, in
        a box holding every particle's support (module doc) on a grid of ``resolution``:
        one count (a cube of that many cells a side) or [nx, ny, nz]; voxels are cubes."""
        try:
            r = np.asarray(resolution, np.float64).reshape(-1)
        except (TypeError, ValueError):
            r = np.zeros(0)
        if r.size not in (1, 3) or not np.all((r >= 1) & (r == np.round(r))):
            raise ValueError(f"explosion 'resolution' must be a positive integer or 3 of them [nx, ny, nz], "
                             f"got {resolution!r}")
        cells = np.broadcast_to(r, 3).astype(int)
        p = self.particles(time)
        centres, reach = p[:, :3].astype(np.float64), p[:, 3:4] * (1.0 + self.noise_amplitude)
        lo, hi = (centres - reach).min(axis=0), (centres + reach).max(axis=0)
        # 1e-6 wider than tight: the support stays inside through float32 box corners
        half = 0.5 * cells * np.max((hi - lo) / cells) * (1.0 + 1e-6)
        mid = 0.5 * (lo + hi)
        return Metaballs(p[:, :3], p[:, 3], {"density": p[:, 5], "temperature": p[:, 4]}, self._tile,
                         self.noise_to_tile(time), self.noise_amplitude, (cells[2], cells[1], cells[0]),
                         mid - half, mid + half)
