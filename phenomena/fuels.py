"""Fuels (the paper's figure 8): what a fire's temperature means for its colour and soot.

A fuel maps temperature (K) to
- a colour multiplier, RGB >= 0, multiplying the black body's colour at that temperature
  (``skyfire.render.blackbody``): emitted colour = multiplier(T) * B(T), per channel of
  the working space, so (1, 1, 1) is the black body itself in any space;
- a soot yield in [0, 1]: the fraction of an explosion's ``soot`` density that gas at
  that temperature carries (``skyfire.phenomena.explosion``);
- an ignition temperature: below it the fuel does not glow (multiplier 0).

Between its knots a fuel is linear in temperature and clamped beyond its first and last
knot (:meth:`Fuel.colour`, :meth:`Fuel.soot`). :meth:`Fuel.sampled` samples both on a
uniform temperature range for a kernel, as the black body table is laid out.

Fuels by name (:data:`FUELS`):
- ``hydrocarbon``: a sooty fire (kerosene, petrol). Soot glows as a grey body, so its
  colour is the black body's, fading in from ignition at 800 K (the Draper point, where
  hot matter starts to glow dull red) to full at 1000 K. Hot gas keeps some incandescent
  soot (yield 0.15 at 2400 K and above); cooling, it makes the rest (half of it by
  1400 K, all by 1000 K): the dark smoke.
- ``methane``: a clean flame with a blue base. Its hottest gas, the reaction zone at a
  flame's base (about 2000-2300 K in air), glows blue as CH* and C2 radicals do, not as a
  black body; cooler gas glows a faint orange; almost no soot (yield 0.02). A multiplier
  cannot add blue where B(T) has none (linear Rec.709 has none below about 1900 K: see
  ``render/blackbody.py``), so the blue sits at 2100 K and above; the multipliers are set
  for linear Rec.709 (there 2200 K comes out (0.23, 0.42, 0.91) at luminance 1; ACEScg is
  bluer).
- ``custom``: a CSV file (:func:`read_fuel_csv`).
"""
from __future__ import annotations

import csv
import functools
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

CSV_COLUMNS = ("temperature", "r", "g", "b", "soot_yield")


@dataclass(frozen=True)
class Fuel:
    """A fuel as knots in temperature.

    name : its :data:`FUELS` name (or the CSV's path for ``custom``).
    temperature : (k,) float64 kelvin, > 0, strictly increasing, k >= 2.
    multiplier : (k, 3) float64 RGB colour multipliers >= 0 at those temperatures.
    soot_yield : (k,) float64 in [0, 1] at those temperatures.
    ignition : K; below it :meth:`colour` is 0.
    """

    name: str
    temperature: np.ndarray
    multiplier: np.ndarray
    soot_yield: np.ndarray
    ignition: float

    def __post_init__(self):
        t = np.asarray(self.temperature, np.float64)
        m = np.asarray(self.multiplier, np.float64)
        y = np.asarray(self.soot_yield, np.float64)
        k = len(t)
        if t.shape != (k,) or k < 2 or m.shape != (k, 3) or y.shape != (k,):
            raise ValueError(f"fuel {self.name!r}: needs k >= 2 knots: temperature (k,), multiplier (k, 3), "
                             f"soot_yield (k,); got {t.shape}, {m.shape}, {y.shape}")
        if not (np.all(np.isfinite(t)) and np.all(np.isfinite(m)) and np.all(np.isfinite(y))):
            raise ValueError(f"fuel {self.name!r}: knots hold NaN or infinity")
        if t[0] <= 0 or np.any(np.diff(t) <= 0):
            raise ValueError(f"fuel {self.name!r}: temperatures must be > 0 K and strictly increasing")
        if m.min() < 0:
            raise ValueError(f"fuel {self.name!r}: colour multipliers must be >= 0")
        if y.min() < 0 or y.max() > 1:
            raise ValueError(f"fuel {self.name!r}: soot yields must be in [0, 1]")
        if not (np.isfinite(self.ignition) and self.ignition > 0):
            raise ValueError(f"fuel {self.name!r}: ignition must be a temperature > 0 K, got {self.ignition!r}")
        for name, a in (("temperature", t), ("multiplier", m), ("soot_yield", y)):
            a.flags.writeable = False
            object.__setattr__(self, name, a)
        object.__setattr__(self, "ignition", float(self.ignition))

    def colour(self, temperature) -> np.ndarray:
        """(..., 3) float64 colour multiplier at ``temperature`` (K, any shape): linear
        between knots, clamped beyond them, 0 below ignition."""
        t = np.asarray(temperature, np.float64)
        m = np.stack([np.interp(t, self.temperature, self.multiplier[:, c]) for c in range(3)], axis=-1)
        return np.where((t < self.ignition)[..., None], 0.0, m)

    def soot(self, temperature) -> np.ndarray:
        """(...,) float64 soot yield at ``temperature`` (K): linear between knots, clamped."""
        return np.interp(np.asarray(temperature, np.float64), self.temperature, self.soot_yield)

    def sampled(self, t_min: float, t_max: float, n: int) -> "FuelTable":
        """The fuel at ``linspace(t_min, t_max, n)`` kelvin, for a kernel's linear
        interpolation (the layout of ``render/blackbody.py``'s table). A multiplier row is
        0 unless the row below it is at or above ignition, so interpolated emission is
        exactly 0 at every temperature below ignition; it starts within one row above."""
        if not (np.isfinite(t_min) and np.isfinite(t_max) and 0 < t_min < t_max) or int(n) != n or n < 2:
            raise ValueError(f"fuel table needs 0 < t_min < t_max (K) and n >= 2 rows, got {t_min!r}, "
                             f"{t_max!r}, {n!r}")
        t = np.linspace(t_min, t_max, int(n))
        m = self.colour(t)
        lit = np.concatenate([[t_min >= self.ignition], t[:-1] >= self.ignition])
        m[~lit] = 0.0
        return FuelTable(m.astype(np.float32), self.soot(t).astype(np.float32), float(t_min), float(t_max),
                         self.ignition)


@dataclass(frozen=True)
class FuelTable:
    """A fuel sampled at ``linspace(t_min, t_max, n)`` kelvin (plain data for a kernel).

    multiplier : (n, 3) float32 colour multipliers (0 through ignition: :meth:`Fuel.sampled`).
    soot_yield : (n,) float32 in [0, 1]. t_min, t_max, ignition : K.
    """

    multiplier: np.ndarray
    soot_yield: np.ndarray
    t_min: float
    t_max: float
    ignition: float


def read_fuel_csv(path) -> Fuel:
    """A ``custom`` fuel from a CSV file of rows ``temperature, r, g, b, soot_yield``
    (kelvin, colour multiplier RGB >= 0, soot yield in [0, 1]), temperatures strictly
    increasing, at least two rows. An optional first row names the columns exactly so;
    blank lines and lines starting with '#' are skipped. The first row's temperature is
    the ignition temperature: below the table the fuel does not glow.

    Raises ValueError naming the file and line of the first bad row."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ValueError(f"fuel file {path}: no such file") from None
    except (OSError, UnicodeDecodeError) as e:
        raise ValueError(f"fuel file {path}: cannot read it ({e})") from None
    rows = []
    for number, cells in enumerate(csv.reader(text.splitlines()), start=1):
        cells = [c.strip() for c in cells]
        if not any(cells) or cells[0].startswith("#"):
            continue
        where = f"fuel file {path} line {number}"
        if not rows and tuple(c.lower() for c in cells) == CSV_COLUMNS:
            continue  # the header
        if len(cells) != len(CSV_COLUMNS):
            raise ValueError(f"{where}: expected {len(CSV_COLUMNS)} columns ({', '.join(CSV_COLUMNS)}), "
                             f"got {len(cells)}")
        values = []
        for name, cell in zip(CSV_COLUMNS, cells):
            try:
                v = float(cell)
            except ValueError:
                raise ValueError(f"{where}: {name} {cell!r} is not a number") from None
            if not np.isfinite(v):
                raise ValueError(f"{where}: {name} {cell!r} is not finite")
            values.append(v)
        t, r, g, b, y = values
        if t <= 0:
            raise ValueError(f"{where}: temperature must be > 0 K, got {cells[0]}")
        if rows and t <= rows[-1][0]:
            raise ValueError(f"{where}: temperatures must increase, {cells[0]} follows {rows[-1][0]:g}")
        if min(r, g, b) < 0:
            raise ValueError(f"{where}: colour multiplier r, g, b must be >= 0, got {r:g}, {g:g}, {b:g}")
        if not 0 <= y <= 1:
            raise ValueError(f"{where}: soot_yield must be in [0, 1], got {cells[4]}")
        rows.append(values)
    if len(rows) < 2:
        raise ValueError(f"fuel file {path}: needs at least 2 rows of {', '.join(CSV_COLUMNS)}, "
                         f"got {len(rows)}")
    a = np.array(rows)
    return Fuel(str(path), a[:, 0], a[:, 1:4], a[:, 4], ignition=a[0, 0])


# name -> (ignition K, knots: temperature K, multiplier r, g, b, soot yield)
KNOTS = {
    "hydrocarbon": (800.0, [
        [800.0, 0.0, 0.0, 0.0, 1.0],
        [1000.0, 1.0, 1.0, 1.0, 1.0],
        [1400.0, 1.0, 1.0, 1.0, 0.5],
        [1800.0, 1.0, 1.0, 1.0, 0.25],
        [2400.0, 1.0, 1.0, 1.0, 0.15]]),
    "methane": (1000.0, [
        [1000.0, 0.0, 0.0, 0.0, 0.02],
        [1300.0, 0.35, 0.35, 0.35, 0.02],
        [1800.0, 0.5, 0.5, 0.5, 0.02],
        [2100.0, 0.12, 0.6, 14.0, 0.02],
        [2300.0, 0.1, 0.6, 14.0, 0.02],
        [2600.0, 0.1, 0.6, 7.0, 0.02]]),
}


def _built_in(name: str, file) -> Fuel:
    ignition, rows = KNOTS[name]
    a = np.array(rows, np.float64)
    return Fuel(name, a[:, 0], a[:, 1:4], a[:, 4], ignition)


# name -> function(file or None) -> Fuel
FUELS: dict[str, Callable[[str | None], Fuel]] = {
    **{name: functools.partial(_built_in, name) for name in KNOTS}, "custom": read_fuel_csv}


def fuel(name: str = "hydrocarbon", file=None) -> Fuel:
    """The fuel ``name`` of :data:`FUELS`; ``file`` is the CSV of ``custom`` (and only of it)."""
    if name not in FUELS:
        raise ValueError(f"'fuel' must be one of {sorted(FUELS)}, got {name!r}")
    if (file is not None) != (name == "custom"):
        raise ValueError(f"'fuel_file' is given exactly when fuel = 'custom' (fuel {name!r}, fuel_file {file!r})")
    return FUELS[name](file)
