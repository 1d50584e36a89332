"""The medium at a point, for every NumPy twin: the twin of kernels/medium.h.

Extinction seen by eye rays, by shadow rays (the paper's attenuation curve), and the
radiance emitted from the channels (render/emission.py: j = E(x) (k0 + k1 density)).
Scattering is the material's albedo and phase (render/reference.py, shade_light).
"""
from __future__ import annotations

import numpy as np

from .emission import SOURCES


def eye_extinction(vol, rho: np.ndarray) -> np.ndarray:
    """sigma_t * density per world unit; 0 for "add" media, which do not absorb."""
    return np.zeros_like(rho) if vol.material.blend == "add" else vol.material.sigma_t * rho


def absorbs(vol) -> bool:
    """Whether eye rays see extinction in the volume (eye_extinction not always 0)."""
    return vol.material.blend != "add" and vol.material.sigma_t > 0


def shadow_extinction(vol, rho: np.ndarray) -> np.ndarray:
    """sigma_t * the attenuation curve of density: what shadow rays see (0 for media that
    do not occlude)."""
    if not vol.material.occludes:
        return np.zeros_like(rho)
    return vol.material.sigma_t * vol.material.attenuation(rho)


def emission(vol, channels: dict) -> np.ndarray:
    """(..., 3) float64 radiance emitted per world unit from the channels at some points:
    {name: (...) values, "emission": (..., 3)}, "density" always given."""
    m = vol.material
    rho = np.asarray(channels["density"], np.float64)
    e = m.emission.pack(m.sigma_t, m.albedo)
    if e.source == SOURCES["none"]:
        return np.zeros(rho.shape + (3,))
    if e.source == SOURCES["table"]:
        x = (np.asarray(channels["temperature"], np.float64) - e.t0) / e.dt
        i = np.clip(x, 0, len(e.table) - 1)
        lo = np.minimum(np.floor(i), len(e.table) - 2).astype(np.int64)
        f = (i - lo)[..., None]
        table = e.table.astype(np.float64)
        E = np.where((x < 0)[..., None], 0.0, table[lo] * (1 - f) + table[lo + 1] * f)
    elif e.source == SOURCES["channel"]:
        E = np.asarray(channels["emission"], np.float64)
    else:
        E = np.ones(rho.shape + (3,))
    return E * (e.k0 + e.k1 * rho[..., None])
