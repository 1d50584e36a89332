import importlib.util

import numpy as np
import pytest


def pytest_collection_modifyitems(config, items):
    """Tests marked mitsuba compare against Mitsuba 3, an optional extra: skipped, saying
    why, where it is not installed."""
    if importlib.util.find_spec("mitsuba") is not None:
        return
    skip = pytest.mark.skip(reason="needs Mitsuba 3 as reference: pip install -e '.[reference]' (mitsuba==3.9.1)")
    for item in items:
        if "mitsuba" in item.keywords:
            item.add_marker(skip)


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
