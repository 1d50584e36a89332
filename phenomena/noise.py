"""Periodic 3D gradient noise: a seeded fBm tile and its trilinear, wrapping lookup.

The tile is what the splat kernel (kernels/splat.cl) reads; :func:`sample_tile` is the
NumPy definition of that lookup, shared by the reference density build.

Tile coordinates are in tile cells: sample ``tile[k, j, i]`` (z, y, x) sits at
``u = (i, j, k)``, and ``u`` wraps modulo the tile size ``n`` on every axis.
"""
from __future__ import annotations

import numpy as np

MAX_OCTAVES = 6
MAX_SIZE = 128  # 8 MiB of float32: a bigger tile only fills caches and takes seconds to make


def _fade(t: np.ndarray) -> np.ndarray:
    # Perlin's quintic: C2 across lattice cells.
    return t * t * t * (t * (t * 6.0 - 15.0) + 10.0)


def _perlin_octave(rng: np.random.Generator, n: int, lattice: int) -> np.ndarray:
    """(n, n, n) float64 (z, y, x): improved-Perlin gradient noise with ``lattice`` cells
    per period (random unit gradients on a periodic lattice), at the n tile points per axis.

    Gradient noise is a sum over lattice corners of fade weights times (gradient . offset);
    on a regular grid both factors separate per axis, so each gradient component is one
    separable tensor contraction (fast BLAS) instead of 8 gathers per point."""
    g = rng.normal(size=(3, lattice, lattice, lattice))
    g /= np.linalg.norm(g, axis=0, keepdims=True)
    p = np.arange(n) * (lattice / n)
    c = np.floor(p).astype(np.int64)
    f = p - c
    w = _fade(f)
    rows = np.arange(n)
    W = np.zeros((n, lattice))  # interpolation weight of corner c for point p
    V = np.zeros((n, lattice))  # the same times the point's offset from that corner
    np.add.at(W, (rows, c), 1.0 - w)
    np.add.at(W, (rows, (c + 1) % lattice), w)
    np.add.at(V, (rows, c), (1.0 - w) * f)
    np.add.at(V, (rows, (c + 1) % lattice), w * (f - 1.0))
    # g[0], g[1], g[2] are the x, y, z components on the (z, y, x) lattice
    return (np.einsum("abc,za,yb,xc->zyx", g[0], W, W, V, optimize=True)
            + np.einsum("abc,za,yb,xc->zyx", g[1], W, V, W, optimize=True)
            + np.einsum("abc,za,yb,xc->zyx", g[2], V, W, W, optimize=True))


def fbm_tile(seed, size: int = 64, octaves: int = 4) -> np.ndarray:
    """(size, size, size) float32 periodic fBm of gradient noise, values in [-1, 1].

    seed : anything ``numpy.random.default_rng`` takes (same seed, same tile).
    size : cells per side, a power of two <= MAX_SIZE.
    octaves : 1..MAX_OCTAVES; lacunarity 2, gain 0.5. The finest octave has a lattice
        spacing of 2 cells (finer would alias under trilinear lookup), so the coarsest has
        ``2**octaves`` cells and one tile period holds ``size / 2**octaves`` coarse
        features: ``size >= 2**(octaves + 1)``.

    The sum is divided by its largest magnitude, so the extremes are exactly -1 or 1.
    """
    if not 1 <= octaves <= MAX_OCTAVES or int(octaves) != octaves:
        raise ValueError(f"'noise_octaves' must be an integer in 1..{MAX_OCTAVES}, got {octaves!r}")
    if int(size) != size or size < 2 or int(size) & (int(size) - 1) or size > MAX_SIZE:
        raise ValueError(f"'noise_size' must be a power of two up to {MAX_SIZE}, got {size!r}")
    if size < 2 ** (octaves + 1):
        raise ValueError(f"'noise_size' {size} is too small for {octaves} octaves: the coarsest "
                         f"octave needs two lattice cells of {2 ** octaves} tile cells, so "
                         f"noise_size >= {2 ** (octaves + 1)}")
    size, octaves = int(size), int(octaves)
    rng = np.random.default_rng(seed)
    out = np.zeros((size, size, size))
    for o in range(octaves):
        spacing = 2 ** (octaves - o)
        out += 0.5 ** o * _perlin_octave(rng, size, size // spacing)
    return (out / np.abs(out).max()).astype(np.float32)


def sample_tile(tile: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Trilinear lookup with wrap. tile : (n, n, n); u : (..., 3) tile cells (x, y, z).
    Returns (...,) float64."""
    n = tile.shape[0]
    u = np.asarray(u, np.float64)
    c = np.floor(u)
    f = u - c
    c = c.astype(np.int64) % n
    t = tile.astype(np.float64, copy=False)
    out = np.zeros(u.shape[:-1])
    for dz in (0, 1):
        wz = f[..., 2] if dz else 1.0 - f[..., 2]
        kz = (c[..., 2] + dz) % n
        for dy in (0, 1):
            wy = f[..., 1] if dy else 1.0 - f[..., 1]
            ky = (c[..., 1] + dy) % n
            for dx in (0, 1):
                wx = f[..., 0] if dx else 1.0 - f[..., 0]
                out += wz * wy * wx * t[kz, ky, (c[..., 0] + dx) % n]
    return out
