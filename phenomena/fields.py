"""Density fields built directly on a grid (NumPy only, seeded)."""
from __future__ import annotations

import numpy as np


def fractal_blob(shape: tuple[int, int, int], seed: int = 0, roughness: float = 0.3,
                 flatten: float = 1.6, density: float = 2.0) -> np.ndarray:
    """A cloud-like test volume: an ellipsoid (squashed by `flatten` along y) whose edge is
    displaced by band-limited fractal noise (spectrum k^-1.5 up to half the grid's Nyquist
    frequency, so it is smooth at the voxel scale).

    Returns density : (nz, ny, nx) float32, >= 0, up to about `density`, 0 at the faces.
    """
    rng = np.random.default_rng(seed)
    kz, ky = (np.fft.fftfreq(n).astype(np.float32) for n in shape[:2])
    kx = np.fft.rfftfreq(shape[2]).astype(np.float32)
    k = np.sqrt(kz[:, None, None] ** 2 + ky[None, :, None] ** 2 + kx[None, None, :] ** 2) + 1e-3
    # zero mean: the k^-1.5 weight of the constant term would shift the whole field by a
    # random offset (empty or solid blobs at some sizes)
    spectrum = np.fft.rfftn(rng.standard_normal(shape, dtype=np.float32)) * (k ** -1.5 * (k < 0.25) * (k > 1e-3 + 1e-6))
    noise = np.fft.irfftn(spectrum, s=shape, axes=(0, 1, 2)).astype(np.float32)
    noise /= noise.std()
    z, y, x = np.meshgrid(*[np.linspace(-1, 1, n, dtype=np.float32) for n in shape], indexing="ij")
    base = 1.0 - np.sqrt(x * x + (flatten * y) ** 2 + z * z) / 0.8
    # the displacement fades out toward the faces, where base < 0: the blob never touches them
    fade = 1.0 - np.maximum(np.maximum(np.abs(x), np.abs(y)), np.abs(z)) ** 4
    return (np.clip(base + roughness * fade * noise, 0.0, None) * density).astype(np.float32)
