"""Multiple scattering approximated by octaves of single scattering (Wrenninge, Kulla and
Lundqvist 2013, "Oz: the great and volumetric"; Hillaire 2016, Frostbite).

Octave n (0 .. octaves - 1) scatters with the albedo times a^n, sees the extinction on its
way to the light times c^n (so its transmittance is T^(c^n), from the same light sweep: no
new sweep) and uses a phase whose lobes' g are times b^n. Octave 0 is single scattering, so
``octaves = 1`` is exactly the paper's first-order scattering whatever a, b, c are. The
kernels evaluate the octaves in kernels/shade.h (octave_sum, from a table of their sum,
and higher_octaves8 in the slice compositor's shading per ray); this module is their
NumPy twin and the settings' type (RenderSettings.multiple_scattering, the ``[render]
multiple_scattering`` table). The surface terms (Kd, Ks) stay on octave 0 only.

The default a, b, c are fitted to full multiple scattering (Mitsuba 3, unlimited depth) on
three clouds (``skyfire bench multiscatter``; docs/multiscatter.md has the fit and the
errors before and after).
"""
from __future__ import annotations

from dataclasses import asdict, dataclass
from functools import lru_cache

import numpy as np

from .phase import MAX_LOBES, Lobe, Phase

MAX_OCTAVES = 8
# fitted defaults (docs/multiscatter.md): a, b, c where a config gives only `octaves`,
# fitted with FITTED_OCTAVES octaves
FITTED_OCTAVES = 4
FITTED_A, FITTED_B, FITTED_C, FITTED_D = 0.817, 0.591, 0.489, 0.253
# the transmittance below which the octaves take it as this (kernels/shade.h, MIN_OCTAVE_T):
# its log must stay finite; T^(c^n) of it is invisible for any c^n >= 2^-7
MIN_OCTAVE_T = 1e-37
# floats per octave in octave_table (kernels/shade.h, OCTAVE_ROW): a^n, c^n, 2 unused, then
# each lobe's (A, C, E, F) (Phase.coefficients)
OCTAVE_ROW = 4 + 4 * MAX_LOBES
# The octaves beyond the first summed ahead of time, per volume (sum_table; kernels/shade.h,
# octave_sum), bilinear between samples, so that a point pays no log or exp for them. Along
# t = sign(mu) (1 - sqrt(1 - |mu|)) in [-1, 1], SUM_MU_CELLS cells: the octaves' forward and
# backward peaks get fine steps (a uniform mu needs 4x the samples there). Along T, the
# float32 bits of T shifted right by SUM_SHIFT: the exponent and the mantissa's top 2 bits,
# 4 cells an octave of T, each linear in T; cell k spans the floats whose bits >> SUM_SHIFT are
# SUM_KEY_MIN + k, from MIN_OCTAVE_T's cell to 1's (and one node past it). Measured against
# the sum itself (tests/tolerances.py, OCTAVE_SUM_TABLE_RTOL): 0.21 % at most for lobes of g
# b^n up to 0.6; not for b near 1 with g > 0.8 (docs/multiscatter.md).
SUM_MU_CELLS, SUM_SHIFT = 64, 21
SUM_KEY_MIN = int(np.float32(MIN_OCTAVE_T).view(np.int32)) >> SUM_SHIFT
SUM_T_NODES = (int(np.float32(1.0).view(np.int32)) >> SUM_SHIFT) + 2 - SUM_KEY_MIN
SUM_TABLE = (SUM_MU_CELLS + 1) * SUM_T_NODES  # floats per volume


@dataclass(frozen=True)
class MultipleScattering:
    """octaves : how many octaves, 1 (single scattering: off, the default) to MAX_OCTAVES.
    a : albedo factor per octave in [0, 1]: octave n scatters albedo * a^n.
    b : phase factor per octave in [0, 1]: octave n's lobes have g * b^n (more isotropic).
    c : extinction factor per octave in [0, 1]: octave n sees T^(c^n) toward the light (light
        that reaches deep into the cloud by many scatterings).
    d : world length >= 0 over which multiple scattering builds up: the octaves beyond the
        first are weighted by 1 - exp(-extinction d) at each point, the chance that light is
        scattered within d of it (a thin wisp scatters light once, not many times); 0 leaves
        them unweighted (the octave model of Wrenninge et al.)."""

    octaves: int = 1
    a: float = FITTED_A
    b: float = FITTED_B
    c: float = FITTED_C
    d: float = FITTED_D

    def __post_init__(self):
        if isinstance(self.octaves, bool) or int(self.octaves) != self.octaves or not 1 <= self.octaves <= MAX_OCTAVES:
            raise ValueError(f"'multiple_scattering.octaves' must be an integer from 1 to {MAX_OCTAVES}, "
                             f"got {self.octaves!r}")
        object.__setattr__(self, "octaves", int(self.octaves))
        for name in ("a", "b", "c"):
            v = getattr(self, name)
            if isinstance(v, bool) or not (np.isfinite(v) and 0.0 <= v <= 1.0):
                raise ValueError(f"'multiple_scattering.{name}' must be a number in [0, 1], got {v!r}")
            object.__setattr__(self, name, float(v))
        if isinstance(self.d, bool) or not (np.isfinite(self.d) and self.d >= 0.0):
            raise ValueError(f"'multiple_scattering.d' must be a world length >= 0, got {self.d!r}")
        object.__setattr__(self, "d", float(self.d))

    @classmethod
    def from_spec(cls, spec) -> "MultipleScattering":
        """From ``true`` (FITTED_OCTAVES octaves at the fitted defaults), ``false`` (single
        scattering), a config table ``{octaves = 3, a = 0.5, b = 0.5, c = 0.5, d = 0.1}``
        (a, b, c, d optional: the fitted defaults) or a MultipleScattering."""
        if isinstance(spec, MultipleScattering):
            return spec
        if isinstance(spec, bool):
            return cls(FITTED_OCTAVES) if spec else cls()
        if not isinstance(spec, dict):
            raise ValueError(f"'multiple_scattering' must be true, false or a table {{octaves = ..., a = ..., "
                             f"b = ..., c = ..., d = ...}}, got {spec!r}")
        unknown = sorted(set(spec) - {"octaves", "a", "b", "c", "d"})
        if unknown:
            raise ValueError(f"'multiple_scattering' has unknown key(s) {unknown} (known: octaves, a, b, c, d)")
        return cls(**spec)

    def as_dict(self) -> dict:
        return asdict(self)

    def packed(self) -> np.ndarray:
        """(8,) float32 (octaves, a, b, c, d, 0, 0, 0): the kernels' argument `ms` (kernels/shade.h)."""
        return np.array([self.octaves, self.a, self.b, self.c, self.d, 0, 0, 0], np.float32)

    def octave_table(self, phases: list[Phase]) -> np.ndarray:
        """(len(phases), MAX_OCTAVES - 1, OCTAVE_ROW) float32: per volume (its material's
        phase), row n - 1 holds octave n's constants (a^n, c^n, 0, 0, then its phase's lobes'
        coefficients, Phase.coefficients of octave_phase); rows from `octaves` on are zeros.
        Made on the host once a frame: the slice compositor's shading per ray takes each
        ray's phase ratios from it (kernels/composite.cl, composite_ray_light)."""
        out = np.zeros((len(phases), MAX_OCTAVES - 1, OCTAVE_ROW), np.float32)
        for n in range(1, self.octaves):
            out[:, n - 1, :2] = self.a ** n, self.c ** n
            for i, phase in enumerate(phases):
                out[i, n - 1, 4:] = self.octave_phase(phase, n).coefficients().ravel()
        return out

    def sum_table(self, phases: list[Phase]) -> np.ndarray:
        """(len(phases), SUM_TABLE) float32: per volume (its material's phase), the sum over
        octaves 1 .. octaves - 1 of a^n T^(c^n) p_n(mu) tabulated (SUM_MU_CELLS): row i
        (SUM_T_NODES floats) at t_i, node k at the T whose float32 bits are (SUM_KEY_MIN + k)
        << SUM_SHIFT; zeros where no octave adds light (a = 0). Made on the host (cached),
        so a point pays one lookup for every octave together (kernels/shade.h, octave_sum).
        With one octave no kernel reads it: (len(phases), 1) zeros, not 128 KB a volume to
        upload each frame."""
        if self.octaves == 1:
            return np.zeros((len(phases), 1), np.float32)
        out = np.zeros((len(phases), SUM_TABLE), np.float32)
        for i, phase in enumerate(phases):
            out[i] = _sum_table(self, phase)
        return out

    def higher(self, phase: Phase, mu: np.ndarray, T: np.ndarray, floor: float = MIN_OCTAVE_T) -> np.ndarray:
        """The sum over octaves 1 .. octaves - 1 of a^n T^(c^n) p_n(mu), exactly (float64), T
        below `floor` taken as it (the kernels' MIN_OCTAVE_T)."""
        log_t = np.log(np.maximum(T, floor))
        return sum(self.a ** n * np.exp(self.c ** n * log_t) * self.octave_phase(phase, n)(mu)
                   for n in range(1, self.octaves))

    def buildup(self, extinction: np.ndarray) -> np.ndarray:
        """The weight of the octaves beyond the first at extinction (sigma_t density) per world
        unit: 1 - exp(-extinction d), or 1 where d = 0 (shade.h, octave_buildup)."""
        e = np.asarray(extinction, np.float64)
        return 1.0 - np.exp(-e * self.d) if self.d > 0 else np.ones_like(e)

    def octave_phase(self, phase: Phase, n: int) -> Phase:
        """Octave n's phase: every lobe's g times b^n (isotropic and Rayleigh lobes have none)."""
        s = self.b ** n
        return Phase(tuple(Lobe(l.type, l.g * s, l.weight) for l in phase.lobes))

    def scattered(self, phase: Phase, mu: np.ndarray, T: np.ndarray, extinction: np.ndarray,
                  tabulated: bool) -> np.ndarray:
        """T p(mu) plus the buildup times the sum over the octaves beyond the first of a^n
        T^(c^n) p_n(mu) (..., float64): what single scattering's T p(mu) becomes, the sum
        from sum_table where `tabulated` (shade.h: shade_light_n, the shading per voxel and
        raytrace's) or exact (the slice compositor's per ray). mu : cosine between the
        direction light travels and the direction toward the eye; T : transmittance toward
        the light; extinction : the medium's per world unit there; all broadcast together."""
        mu, T = np.asarray(mu, np.float64), np.asarray(T, np.float64)
        out = T * phase(mu)
        if self.octaves > 1:
            higher = (tabulated_sum(_sum_table(self, phase), mu, T) if tabulated
                      else self.higher(phase, mu, T))
            out = out + self.buildup(extinction) * higher
        return out


@lru_cache(maxsize=64)
def _sum_table(ms: MultipleScattering, phase: Phase) -> np.ndarray:
    """One volume's row of MultipleScattering.sum_table (SUM_TABLE,) float32, read-only."""
    out = np.zeros(SUM_TABLE, np.float32)
    if ms.octaves > 1:
        t = np.linspace(-1.0, 1.0, SUM_MU_CELLS + 1)
        mu = np.sign(t) * (1.0 - (1.0 - np.abs(t)) ** 2)
        keys = np.arange(SUM_KEY_MIN, SUM_KEY_MIN + SUM_T_NODES, dtype=np.int32)
        T = (keys << SUM_SHIFT).view(np.float32).astype(np.float64)
        out[:] = ms.higher(phase, mu[:, None], T[None, :], floor=0.0).ravel()  # (the first node is below MIN_OCTAVE_T)
    out.flags.writeable = False
    return out


def tabulated_sum(table: np.ndarray, mu: np.ndarray, T: np.ndarray) -> np.ndarray:
    """The octaves' sum looked up in one volume's row of MultipleScattering.sum_table at mu
    and transmittance T (float64; the twin of kernels/shade.h, octave_sum)."""
    mu = np.asarray(mu, np.float64)
    am = np.minimum(np.abs(mu), 1.0)
    t = (np.sign(mu) * (1.0 - np.sqrt(1.0 - am)) + 1.0) * (SUM_MU_CELLS / 2)
    i = np.minimum(t.astype(np.int64), SUM_MU_CELLS - 1)
    bits = np.clip(np.asarray(T, np.float32), MIN_OCTAVE_T, 1.0).view(np.int32).astype(np.int64)
    j = (bits >> SUM_SHIFT) - SUM_KEY_MIN
    ft, fx = t - i, (bits & ((1 << SUM_SHIFT) - 1)) / float(1 << SUM_SHIFT)  # linear in T within a cell
    g = table.astype(np.float64).reshape(SUM_MU_CELLS + 1, SUM_T_NODES)
    l0 = g[i, j] + (g[i, j + 1] - g[i, j]) * fx
    l1 = g[i + 1, j] + (g[i + 1, j + 1] - g[i + 1, j]) * fx
    return l0 + (l1 - l0) * ft


SINGLE = MultipleScattering()  # octaves = 1: the paper's single scattering
