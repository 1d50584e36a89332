"""The colour of a black body: a temperature -> RGB table for self-luminous media (fire).

Each row is Planck's law at one temperature integrated against the CIE 1931 2-degree
colour matching functions (colour-science's table, 360-830 nm at 1 nm, summed at that
step as CIE 15:2004 recommends) to XYZ, then taken to a scene-linear working space by the
space's XYZ -> RGB matrix alone (no chromatic adaptation: the same light is the same
colour in every space; a 6504 K black body is near (1, 1, 1) in linear Rec.709, slightly
blue in ACEScg, whose white is D60).

Units: Planck's spectral radiance B(lambda, T) in W/(sr m^2 nm); integrated over
wavelength against the colour matching functions it gives XYZ in W/(sr m^2) (radiance
weighted by x, y, z bar). The 683 lm/W luminous efficacy is NOT applied: the renderer is
radiometric (lights' irradiance is W/m^2, emission W/(sr m^2) per unit length), so Y is
radiance weighted by the eye's sensitivity, not cd/m^2; multiply Y by 683 for nits.
Magnitudes (Y): 0.0039 at 1000 K, 11 at 1500 K, 680 at 2000 K, 8.2e3 at 2500 K,
4.5e6 at 6500 K: a material's ``intensity`` (exposure) near 1 / Y(T) of its hottest
gas brings that gas, where it is optically thick, to radiance about 1 - albedo.

Constants are CIE 15:2004's (colour-science's too): c1 = 2 pi h c^2 = 3.741771e-16 W m^2
and c2 = hc / k = 1.4388e-2 m K (the ITS-90 value colorimetry uses; the SI 2019 value
1.438777e-2 changes the 1000 K row by 0.04 %, the 2000 K row by 0.02 %).

Gamut: the Planckian locus below about 1900 K lies outside Rec.709 (its blue is negative,
down to -2 % of its red; below 1000 K its green too) and below about 600 K outside ACEScg.
A negative emission would subtract light, so negative components are clipped to 0.

Modes (:data:`MODES`), what a material's blackbody emission offers:

- ``physical``: the rows are the RGB radiance of a black body, growing steeply with T
  (about as T^4 in total, much faster in the visible at fire temperatures). By
  Kirchhoff's law a medium at temperature T emits per unit length
  ``sigma_a * B(T)``, sigma_a = sigma_t * density * (1 - albedo), scaled by ``intensity``.
- ``chromaticity``: only the colour of B(T), each row scaled to luminance Y = 1 (the
  working space's Y of the clipped RGB), for art direction: brightness comes from
  density and ``intensity``, colour from temperature.

Table layout, as a kernel samples it: ``values : (n, 3) float32`` at the n temperatures
``linspace(t_min, t_max, n)``; a temperature T reads
``x = clamp((T - t_min) / (t_max - t_min) * (n - 1), 0, n - 1)``, ``i = min(floor(x), n - 2)``,
``(1 - f) * values[i] + f * values[i + 1]`` with ``f = x - i`` (:meth:`BlackbodyTable.sample`
is that lookup in NumPy). Outside [t_min, t_max] the end rows are used.

Nothing here imports ``skyfire.phenomena``; colour-science is imported on the first
table (about 2 s) and each table is built once per (mode, space, range, n).
"""
from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Callable

import numpy as np

C1 = 3.741771e-16  # W m^2, 2 pi h c^2 (CIE 15:2004)
C2 = 1.4388e-2     # m K, hc / k (ITS-90, CIE 15:2004)
OBSERVER = "CIE 1931 2 Degree Standard Observer"

T_MIN = 500.0    # K: below ~800 K (the Draper point) nothing glows visibly
T_MAX = 6500.0   # K: about D65; hotter than any flame
SAMPLES = 2048   # 2.9 K a step: physical rows interpolate within 5e-4 above 1000 K, 1e-4 above 1500 K

# name -> colour-science RGB colourspace
COLOUR_SPACES: dict[str, str] = {"rec709": "ITU-R BT.709", "acescg": "ACEScg"}


def planck(wavelength, temperature) -> np.ndarray:
    """Spectral radiance of a black body, W/(sr m^2 nm), float64.

    wavelength : nm, temperature : K (> 0); arrays broadcast against each other."""
    lam = np.asarray(wavelength, np.float64) * 1e-9
    t = np.asarray(temperature, np.float64)
    return C1 / np.pi * lam ** -5 / np.expm1(C2 / (lam * t)) * 1e-9


@functools.lru_cache(maxsize=1)
def _observer() -> tuple[np.ndarray, np.ndarray]:
    """(wavelengths (m,) nm, colour matching functions times the wavelength step (m, 3),
    nm) of the CIE 1931 observer, read-only."""
    import colour  # slow to import: only when a table is first built

    cmfs = colour.MSDS_CMFS[OBSERVER]
    wl = np.array(cmfs.wavelengths, np.float64)
    weights = np.array(cmfs.values, np.float64) * cmfs.shape.interval
    wl.flags.writeable = weights.flags.writeable = False
    return wl, weights


def blackbody_xyz(temperature) -> np.ndarray:
    """(..., 3) float64 CIE XYZ of a black body at ``temperature`` (K, any shape > 0),
    W/(sr m^2): Planck's law summed against the observer at its 1 nm step."""
    t = np.asarray(temperature, np.float64)
    if not np.all(np.isfinite(t) & (t > 0)):
        raise ValueError("black body 'temperature' must be finite and > 0 K")
    wl, weights = _observer()
    return planck(wl, t[..., None]) @ weights


def _physical(rgb: np.ndarray, luminance: np.ndarray) -> np.ndarray:
    return rgb


def _chromaticity(rgb: np.ndarray, luminance: np.ndarray) -> np.ndarray:
    return rgb / luminance[:, None]


# name -> (clipped RGB (n, 3), its luminance Y (n,)) -> rows
MODES: dict[str, Callable[[np.ndarray, np.ndarray], np.ndarray]] = {
    "physical": _physical, "chromaticity": _chromaticity}


@dataclass(frozen=True)
class BlackbodyTable:
    """A black body's colour sampled on a temperature range (the module doc's layout).

    values : (n, 3) float32, read-only: RGB of the working space at
        ``linspace(t_min, t_max, n)`` kelvin; W/(sr m^2) for ``physical``, luminance 1
        for ``chromaticity``.
    t_min, t_max : K. mode : a :data:`MODES` name. colour_space : a :data:`COLOUR_SPACES` name.
    """

    values: np.ndarray
    t_min: float
    t_max: float
    mode: str
    colour_space: str

    @property
    def temperatures(self) -> np.ndarray:
        """(n,) float64 kelvin of the rows."""
        return np.linspace(self.t_min, self.t_max, len(self.values))

    def sample(self, temperature) -> np.ndarray:
        """(..., 3) float64: the kernel's linear interpolation at ``temperature`` (K, any
        shape), clamped to the end rows outside [t_min, t_max]."""
        n = len(self.values)
        x = (np.asarray(temperature, np.float64) - self.t_min) / (self.t_max - self.t_min) * (n - 1)
        x = np.clip(x, 0.0, n - 1)
        i = np.minimum(np.floor(x).astype(np.int64), n - 2)
        f = (x - i)[..., None]
        v = self.values.astype(np.float64)
        return (1.0 - f) * v[i] + f * v[i + 1]


def blackbody_table(mode: str = "physical", colour_space: str = "rec709", t_min: float = T_MIN,
                    t_max: float = T_MAX, n: int = SAMPLES) -> BlackbodyTable:
    """The :class:`BlackbodyTable` of ``mode`` in ``colour_space`` with ``n`` rows over
    [t_min, t_max] kelvin; built once per argument set (the same read-only object after)."""
    if mode not in MODES:
        raise ValueError(f"blackbody 'mode' must be one of {sorted(MODES)}, got {mode!r}")
    if colour_space not in COLOUR_SPACES:
        raise ValueError(f"'colour_space' must be one of {sorted(COLOUR_SPACES)}, got {colour_space!r}")
    if not (np.isfinite(t_min) and np.isfinite(t_max) and 0 < t_min < t_max):
        raise ValueError(f"blackbody range must satisfy 0 < t_min < t_max (K), got {t_min!r}, {t_max!r}")
    if int(n) != n or n < 2:
        raise ValueError(f"blackbody table needs an integer n >= 2 rows, got {n!r}")
    return _table(mode, colour_space, float(t_min), float(t_max), int(n))


@functools.lru_cache(maxsize=16)
def _table(mode: str, colour_space: str, t_min: float, t_max: float, n: int) -> BlackbodyTable:
    import colour

    space = colour.RGB_COLOURSPACES[COLOUR_SPACES[colour_space]]
    xyz = blackbody_xyz(np.linspace(t_min, t_max, n))
    rgb = np.maximum(xyz @ np.asarray(space.matrix_XYZ_to_RGB, np.float64).T, 0.0)
    luminance = rgb @ np.asarray(space.matrix_RGB_to_XYZ, np.float64)[1]
    values = MODES[mode](rgb, luminance).astype(np.float32)
    values.flags.writeable = False
    return BlackbodyTable(values, t_min, t_max, mode, colour_space)
