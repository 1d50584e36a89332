"""Emitters: what a medium emits per world unit, from its channels (pbrt-v4's Le of a
medium, Mitsuba 3's volumetric emission).

Every emission is one formula, evaluated by kernels/medium.h (``medium_emission8``) and by
its NumPy twin (render/medium.py)::

    j(x) = E(x) * (k0 + k1 * density(x))        RGB radiance per world unit

with ``E`` one of: 1 ("constant"), the colour table at the temperature channel
("blackbody"), the volume's ``emission`` channel ("channel"). The types, by ``type``:

- ``none``: no emission (k0 = k1 = 0).
- ``constant``: ``radiance`` RGB per world unit at density 1: j = radiance * density (the
  paper's Ie of a self-luminous voxel).
- ``blackbody``: from the ``temperature`` channel (kelvin) through a colour table
  (render/blackbody.py) made once per material: ``mode = "physical"`` is Kirchhoff's law,
  hot soot emitting j = sigma_a * B(T) with sigma_a = sigma_t * (1 - albedo) * density and
  B(T) Planck's radiance in the working colour space, times ``intensity`` (an exposure
  scale); ``mode = "chromaticity"`` keeps only B(T)'s colour at luminance 1, so j =
  intensity * colour(T), whatever the density (art direction: a hot voxel with no soot
  glows). A fuel (phenomena/fuels.py) multiplies the table by its colour multiplier at
  each temperature, and nothing below its ignition temperature emits.
- ``channel``: the volume's ``emission`` channel (RGB radiance per world unit, e.g. a
  lightning bolt's capsules) times ``scale``.
"""
from __future__ import annotations

import functools
from dataclasses import dataclass, field, fields

import numpy as np

# E(x) in kernels/medium.h, by code
SOURCES = {"none": 0, "constant": 1, "table": 2, "channel": 3}


def _rgb(value, name: str) -> np.ndarray:
    v = np.asarray([value] * 3 if np.isscalar(value) else value, np.float64).reshape(-1)
    if v.shape != (3,) or not np.all(np.isfinite(v)) or np.any(v < 0):
        raise ValueError(f"'{name}' must be a number >= 0 or 3 of them, got {value!r}")
    return v


@dataclass(frozen=True)
class Packed:
    """What a volume record holds of its emission (kernels/common.h): the source of E by
    code (SOURCES), k0 and k1 (3,) each, and the colour table ((n, 3) float32 sampled at
    t0 + i * dt kelvin, linear between samples, clamped at both ends) or None."""

    source: int
    k0: np.ndarray
    k1: np.ndarray
    table: np.ndarray | None = None
    t0: float = 0.0
    dt: float = 1.0


class Emission:
    """Base of the emission types (the module doc). ``channels``: the channels it reads."""

    type = "none"
    channels: tuple = ()

    def pack(self, sigma_t: float, albedo: np.ndarray) -> Packed:
        return Packed(SOURCES["none"], np.zeros(3), np.zeros(3))

    def thresholds(self) -> dict:
        """{channel: value}: where a channel is above its value the medium may emit (what the
        occupancy keeps); empty for no emission."""
        return {}

    @property
    def emits(self) -> bool:
        return bool(self.channels)


@dataclass(frozen=True)
class NoEmission(Emission):
    type = "none"


@dataclass(frozen=True)
class ConstantEmission(Emission):
    """radiance : RGB radiance emitted per world unit at density 1."""

    radiance: np.ndarray = field(default_factory=lambda: np.zeros(3))
    type = "constant"

    def __post_init__(self):
        object.__setattr__(self, "radiance", _rgb(self.radiance, "emission.radiance"))

    @property
    def channels(self) -> tuple:
        return ("density",) if np.any(self.radiance > 0) else ()

    def pack(self, sigma_t, albedo) -> Packed:
        return Packed(SOURCES["constant"], np.zeros(3), self.radiance.copy())

    def thresholds(self) -> dict:
        return {"density": 0.0} if self.channels else {}


@dataclass(frozen=True)
class ChannelEmission(Emission):
    """scale : multiplies the volume's ``emission`` channel (RGB radiance per world unit)."""

    scale: float = 1.0
    type = "channel"
    channels = ("emission",)

    def __post_init__(self):
        if not (np.isfinite(self.scale) and self.scale >= 0):
            raise ValueError(f"'emission.scale' must be a finite number >= 0, got {self.scale!r}")

    def pack(self, sigma_t, albedo) -> Packed:
        return Packed(SOURCES["channel"], np.full(3, float(self.scale)), np.zeros(3))

    def thresholds(self) -> dict:
        return {"emission": 0.0}


MODES = ("physical", "chromaticity")


@dataclass(frozen=True)
class BlackbodyEmission(Emission):
    """Emission from the temperature channel (kelvin) through a colour table (module doc).

    mode : "physical" (Kirchhoff: sigma_a * B(T), B in the working space's units, W/(sr m^2)
        per unit of the colour matching functions, render/blackbody.py) or "chromaticity"
        (B(T)'s colour at luminance 1, whatever the density).
    intensity : scale (exposure) of the emitted radiance.
    colour_space : the scene-linear working space of the table (render/blackbody.py).
    t_min, t_max : kelvin range of the table; below t_min nothing emits, above t_max the
        colour and radiance of t_max.
    fuel : None, or a fuel (phenomena/fuels.py, Fuel): its ``sampled(t_min, t_max, n)``
        gives the colour multiplier at the table's temperatures, 0 where it does not glow
        (below its ignition).
    """

    mode: str = "physical"
    intensity: float = 1.0
    colour_space: str = "rec709"
    t_min: float = 500.0
    t_max: float = 6500.0
    fuel: object = None
    type = "blackbody"

    def __post_init__(self):
        if self.mode not in MODES:
            raise ValueError(f"'emission.mode' must be one of {list(MODES)}, got {self.mode!r}")
        if not (np.isfinite(self.intensity) and self.intensity >= 0):
            raise ValueError(f"'emission.intensity' must be a finite number >= 0, got {self.intensity!r}")
        if not (0 < self.t_min < self.t_max < np.inf):
            raise ValueError(f"'emission.t_min' and 't_max' must satisfy 0 < t_min < t_max, got "
                             f"{self.t_min!r}, {self.t_max!r}")
        if self.fuel is not None and not callable(getattr(self.fuel, "sampled", None)):
            raise ValueError(f"'emission.fuel' must be a fuel with a sampled(t_min, t_max, n) method "
                             f"(skyfire.phenomena.fuels.fuel(name)), got {self.fuel!r}")
        from .blackbody import COLOUR_SPACES
        if self.colour_space not in COLOUR_SPACES:
            raise ValueError(f"'emission.colour_space' must be one of {sorted(COLOUR_SPACES)}, "
                             f"got {self.colour_space!r}")

    @property
    def channels(self) -> tuple:
        return ("temperature", "density") if self.mode == "physical" else ("temperature",)

    @functools.cached_property
    def table(self) -> tuple[np.ndarray, float, float]:
        """((n, 3) float32 emitted colour at each sample, t0, dt kelvin), made once: the
        black body's (render/blackbody.py) times the fuel's multiplier, 0 at and below the
        last temperature that does not glow (so interpolation emits nothing below it)."""
        from .blackbody import SAMPLES, blackbody_table
        rgb = blackbody_table(self.mode, self.colour_space, self.t_min, self.t_max, SAMPLES).values.copy()
        if self.fuel is not None:
            rgb *= self.fuel.sampled(self.t_min, self.t_max, SAMPLES).multiplier
        rgb[0] = 0.0  # nothing below t_min glows
        return rgb, float(self.t_min), (self.t_max - self.t_min) / (SAMPLES - 1)

    def pack(self, sigma_t, albedo) -> Packed:
        table, t0, dt = self.table
        if self.mode == "physical":
            k0, k1 = np.zeros(3), self.intensity * sigma_t * (1.0 - np.asarray(albedo, np.float64))
        else:
            k0, k1 = np.full(3, float(self.intensity)), np.zeros(3)
        return Packed(SOURCES["table"], k0, k1, table, t0, dt)

    def thresholds(self) -> dict:
        # the table is linear between samples: at and below its last zero sample before the
        # first that glows, nothing emits
        table, t0, dt = self.table
        lit = np.flatnonzero(table.any(axis=1))
        return {"temperature": t0 + dt * (max(int(lit[0]) - 1, 0) if len(lit) else len(table))}


EMISSIONS = {e.type: e for e in (NoEmission, ConstantEmission, BlackbodyEmission, ChannelEmission)}


def emission_from_spec(spec) -> Emission:
    """An Emission from the config's ``emission``: an RGB (a number or 3: "constant"), or a
    table ``{type = "blackbody", mode = ..., ...}`` of a type in EMISSIONS with its fields."""
    if isinstance(spec, Emission):
        return spec
    if spec is None:
        return NoEmission()
    if not isinstance(spec, dict):
        return ConstantEmission(spec) if np.any(_rgb(spec, "emission") > 0) else NoEmission()
    spec = dict(spec)
    kind = spec.pop("type", None)
    if kind not in EMISSIONS:
        raise ValueError(f"'emission.type' must be one of {sorted(EMISSIONS)}, got {kind!r}")
    cls = EMISSIONS[kind]
    known = {f.name for f in fields(cls)}
    unknown = sorted(set(spec) - known)
    if unknown:
        raise ValueError(f"'emission.{unknown[0]}' is not a key of emission type {kind!r} "
                         f"(known: {', '.join(sorted(known)) or 'none'})")
    return cls(**spec)
