"""Write configs/density.npy: a smooth, seeded cloud-like blob for configs/grid.toml.

A few large gaussian puffs with smaller puffs on their upper surfaces (the billows of a
small cumulus), flattened at the base, remapped by a smoothstep so the cloud has a soft
but definite edge, and zero in the outer 5% of the box so the box itself never shows.
Run ``python configs/make_density.py``; it writes density.npy beside this script.
"""
from pathlib import Path

import numpy as np


def _puff(x, y, z, centre, radius):
    return np.exp(-((x - centre[0]) ** 2 + (y - centre[1]) ** 2 + (z - centre[2]) ** 2) / (2 * radius ** 2))


def make_density(n: int = 64, puffs: int = 6, billows: int = 60, seed: int = 7) -> np.ndarray:
    """(n, n, n) float32 density in [0, 1], indexed (z, y, x) over the box [-1, 1]^3."""
    rng = np.random.default_rng(seed)
    c = (np.arange(n) + 0.5) / n * 2.0 - 1.0  # cell centres, as render/scene.py places them
    z, y, x = np.meshgrid(c, c, c, indexing="ij")
    field = np.zeros((n, n, n))
    for _ in range(puffs):
        centre = rng.uniform([-0.5, -0.15, -0.3], [0.5, 0.05, 0.3])  # x, y, z
        radius = rng.uniform(0.15, 0.22)
        field += _puff(x, y, z, centre, radius)
        for _ in range(billows // puffs):
            u = rng.normal(size=3)
            u[1] = abs(u[1])  # billows grow upward
            field += _puff(x, y, z, centre + 1.3 * radius * u / np.linalg.norm(u), rng.uniform(0.07, 0.13))
    field *= np.clip((y + 0.4) / 0.1, 0.0, 1.0)  # flat base
    t = np.clip((field - 0.5) / 0.5, 0.0, 1.0)
    density = t * t * (3 - 2 * t)
    edge = np.clip((0.95 - np.maximum.reduce([abs(x), abs(y), abs(z)])) / 0.05, 0.0, 1.0)
    return (density * edge).astype(np.float32)


if __name__ == "__main__":
    out = Path(__file__).with_name("density.npy")
    np.save(out, make_density())
    print(f"wrote {out}")
