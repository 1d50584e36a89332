"""Phase functions by name, normalised over the sphere (integral of p dOmega = 1).

``cos_theta`` is the cosine between the direction light travels and the direction
from the scattering point toward the eye, so ``g > 0`` scatters forward: a cloud is
brightest looking toward the sun (pbrt/Mitsuba convention).

A phase is a weighted sum of at most ``MAX_LOBES`` lobes; the OpenCL kernels evaluate
the same lobes (``kernels/phase.h``), so every name here has one code there.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

MAX_LOBES = 4
INV_4PI = 1.0 / (4.0 * np.pi)


def _isotropic(mu, g):
    return np.full_like(mu, INV_4PI)


def _hg(mu, g):
    d = 1.0 + g * g - 2.0 * g * mu
    return INV_4PI * (1.0 - g * g) / (d * np.sqrt(d))


def _rayleigh(mu, g):
    return 3.0 / (16.0 * np.pi) * (1.0 + mu * mu)


def _cornette_shanks(mu, g):
    # Cornette & Shanks (1992): an HG lobe reshaped by a Rayleigh-like (1 + mu^2) term,
    # normalised analytically; closer to Mie for cloud droplets than plain HG.
    d = 1.0 + g * g - 2.0 * g * mu
    return 3.0 / (8.0 * np.pi) * (1.0 - g * g) * (1.0 + mu * mu) / ((2.0 + g * g) * d * np.sqrt(d))


# name -> (kernel code, numpy evaluator, takes g)
LOBES = {
    "isotropic": (0, _isotropic, False),
    "hg": (1, _hg, True),
    "rayleigh": (2, _rayleigh, False),
    "cornette_shanks": (3, _cornette_shanks, True),
}


# name -> (amplitude, c) of g: every lobe is amplitude (1 + c mu^2) / (1 + g^2 - 2 g mu)^1.5
# (g = 0 for the isotropic and Rayleigh lobes), the form kernels/phase.h evaluates
FORMS = {
    "isotropic": lambda g: (INV_4PI, 0.0),
    "hg": lambda g: (INV_4PI * (1.0 - g * g), 0.0),
    "rayleigh": lambda g: (3.0 / (16.0 * np.pi), 1.0),
    "cornette_shanks": lambda g: (1.5 * INV_4PI * (1.0 - g * g) / (2.0 + g * g), 1.0),
}


@dataclass(frozen=True)
class Lobe:
    type: str
    g: float = 0.0
    weight: float = 1.0

    def __post_init__(self):
        if self.type not in LOBES:
            raise ValueError(f"unknown phase type {self.type!r}; known: {', '.join(sorted(LOBES))}")
        if not -0.99 <= self.g <= 0.99:
            raise ValueError(f"phase g must be in [-0.99, 0.99], got {self.g}")
        if not self.weight >= 0.0:
            raise ValueError(f"phase weight must be >= 0, got {self.weight}")


@dataclass(frozen=True)
class Phase:
    """A normalised mix of lobes; weights are renormalised to sum to 1."""

    lobes: tuple[Lobe, ...] = field(default_factory=lambda: (Lobe("isotropic"),))

    def __post_init__(self):
        if not 1 <= len(self.lobes) <= MAX_LOBES:
            raise ValueError(f"a phase mixes 1 to {MAX_LOBES} lobes, got {len(self.lobes)}")
        total = sum(l.weight for l in self.lobes)
        if total <= 0.0:
            raise ValueError("phase mix weights sum to zero")

    @property
    def weights(self) -> np.ndarray:
        w = np.array([l.weight for l in self.lobes], np.float64)
        return w / w.sum()

    def __call__(self, cos_theta) -> np.ndarray:
        mu = np.asarray(cos_theta, np.float64)
        return sum(w * LOBES[l.type][1](mu, l.g) for w, l in zip(self.weights, self.lobes))

    def packed(self) -> np.ndarray:
        """(3, MAX_LOBES) float32: kernel codes, g, normalised weights (unused lobes weight 0)."""
        out = np.zeros((3, MAX_LOBES), np.float32)
        for i, (w, l) in enumerate(zip(self.weights, self.lobes)):
            out[:, i] = (LOBES[l.type][0], l.g, w)
        return out

    def coefficients(self) -> np.ndarray:
        """(MAX_LOBES, 4) float64: lobe k as (A, C, E, F), its value A (1 + C mu^2) / (E + F
        mu)^1.5 with its weight in A (unused lobes (0, 0, 1, 0): 0): the octaves' phases in the form the
        kernels evaluate without a per-lobe branch (kernels/shade.h, octave_phase)."""
        out = np.tile([0.0, 0.0, 1.0, 0.0], (MAX_LOBES, 1))
        for i, (w, l) in enumerate(zip(self.weights, self.lobes)):
            amplitude, c = FORMS[l.type](l.g)
            out[i] = (w * amplitude, c, 1.0 + l.g * l.g, -2.0 * l.g)
        return out

    @classmethod
    def from_spec(cls, spec) -> "Phase":
        """Build from a config table: ``{type="hg", g=0.3}``, ``{type="rayleigh"}`` or
        ``{type="mix", lobes=[{type="hg", g=0.8, weight=0.7}, ...]}``."""
        if isinstance(spec, Phase):
            return spec
        if isinstance(spec, str):
            spec = {"type": spec}
        spec = dict(spec)
        kind = spec.pop("type", None)
        if kind == "mix":
            lobes = spec.pop("lobes", None)
            if spec:
                raise ValueError(f"unknown phase key(s) {sorted(spec)}")
            if not lobes:
                raise ValueError("phase type 'mix' needs a non-empty 'lobes' list")
            return cls(tuple(_lobe(dict(l)) for l in lobes))
        spec["type"] = kind
        if "weight" in spec:
            raise ValueError("'weight' belongs to lobes of a phase of type 'mix'")
        return cls((_lobe(spec),))


def _lobe(spec: dict) -> Lobe:
    kind = spec.pop("type", None)
    if kind is None:
        raise ValueError("phase needs a 'type'")
    takes_g = LOBES.get(kind, (None, None, True))[2]
    g = spec.pop("g", 0.0)
    weight = spec.pop("weight", 1.0)
    if spec:
        raise ValueError(f"unknown phase key(s) {sorted(spec)}")
    if not takes_g and g != 0.0:
        raise ValueError(f"phase type {kind!r} takes no 'g'")
    return Lobe(kind, float(g), float(weight))
