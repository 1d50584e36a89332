import numpy as np
import pytest


@pytest.fixture(scope="session")
def renderer():
    """One OpenCL context for the whole suite (programs build once, as in production)."""
    from skyfire.render import Renderer
    return Renderer()


def smooth_density(shape, seed=0, blobs=6):
    """(nz, ny, nx) float32: a sum of gaussian blobs, smooth at the voxel scale, zero-ish
    at the faces: a stand-in cloud with a known, reproducible shape."""
    rng = np.random.default_rng(seed)
    z, y, x = np.meshgrid(*[np.linspace(-1, 1, n) for n in shape], indexing="ij")
    d = np.zeros(shape)
    for _ in range(blobs):
        c = rng.uniform(-0.4, 0.4, 3)
        r = rng.uniform(0.2, 0.45)
        d += rng.uniform(0.5, 1.5) * np.exp(-((x - c[0]) ** 2 + (y - c[1]) ** 2 + (z - c[2]) ** 2) / r**2)
    return d.astype(np.float32)
