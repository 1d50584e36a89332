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
# octave_sum): log2 of the sum over (t, x), bilinear between samples. t = sign(mu) (1 - sqrt(1
# - |mu|)) in [-1, 1] in SUM_MU_CELLS cells: the octaves' forward and backward peaks get fine
# steps (a uniform mu needs 4x the samples there); x = -log2 T in steps of 1 over [0,
# SUM_X_CELLS], past -log2 MIN_OCTAVE_T = 122.9 (T^(c^n) is 2^(-c^n x): log2 of the sum is
# near linear in x, exactly so where one octave dominates). Measured against the sum itself
# (docs/multiscatter.md): at most 0.2 % for lobes with g b^n <= 0.6.
SUM_MU_CELLS, SUM_X_CELLS = 64, 128
SUM_HEADER = 4  # floats before the samples: the on flag (0: no octave adds light), 3 unused
SUM_TABLE = SUM_HEADER + (SUM_MU_CELLS + 1) * (SUM_X_CELLS + 1)  # floats per volume
assert -np.log2(MIN_OCTAVE_T) < SUM_X_CELLS - 1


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
        octaves 1 .. octaves - 1 of a^n T^(c^n) p_n(mu) tabulated (SUM_MU_CELLS): a header
        (1, 0, 0, 0), or all 0 where no octave adds light (one octave, a = 0), then log2 of
        the sum at (t_i, x_j), row i (SUM_X_CELLS + 1 floats) per t. Made on the host once a
        frame (cached), so a point pays one lookup and one exp2 for every octave together
        (kernels/shade.h, octave_sum)."""
        out = np.zeros((len(phases), SUM_TABLE), np.float32)
        for i, phase in enumerate(phases):
            out[i] = _sum_table(self, phase)
        return out

    def higher(self, phase: Phase, mu: np.ndarray, T: np.ndarray) -> np.ndarray:
        """The sum over octaves 1 .. octaves - 1 of a^n T^(c^n) p_n(mu), exactly (float64)."""
        log_t = np.log(np.maximum(T, MIN_OCTAVE_T))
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
    if ms.octaves > 1 and ms.a > 0:
        t = np.linspace(-1.0, 1.0, SUM_MU_CELLS + 1)
        mu = np.sign(t) * (1.0 - (1.0 - np.abs(t)) ** 2)
        x = np.arange(SUM_X_CELLS + 1, dtype=np.float64)
        # log2 of each octave, summed as logs (a^n underflows no float64 here)
        logs = [n * np.log2(ms.a) + np.log2(ms.octave_phase(phase, n)(mu))[:, None] - ms.c ** n * x
                for n in range(1, ms.octaves)]
        out[0] = 1.0
        out[SUM_HEADER:] = np.logaddexp2.reduce(logs).ravel()
    out.flags.writeable = False
    return out


def tabulated_sum(table: np.ndarray, mu: np.ndarray, T: np.ndarray) -> np.ndarray:
    """The octaves' sum looked up in one volume's row of MultipleScattering.sum_table at mu
    and transmittance T (float64; the twin of kernels/shade.h, octave_sum)."""
    mu, T = np.asarray(mu, np.float64), np.asarray(T, np.float64)
    am = np.minimum(np.abs(mu), 1.0)
    t = (np.sign(mu) * (1.0 - np.sqrt(1.0 - am)) + 1.0) * (SUM_MU_CELLS / 2)
    i = np.minimum(t.astype(np.int64), SUM_MU_CELLS - 1)
    x = -np.log2(np.maximum(T, MIN_OCTAVE_T))
    j = x.astype(np.int64)  # < SUM_X_CELLS - 1: T >= MIN_OCTAVE_T
    ft, fx = t - i, x - j
    g = table[SUM_HEADER:].astype(np.float64).reshape(SUM_MU_CELLS + 1, SUM_X_CELLS + 1)
    l0 = g[i, j] + (g[i, j + 1] - g[i, j]) * fx
    l1 = g[i + 1, j] + (g[i + 1, j + 1] - g[i + 1, j]) * fx
    return float(table[0]) * np.exp2(l0 + (l1 - l0) * ft)


SINGLE = MultipleScattering()  # octaves = 1: the paper's single scattering
