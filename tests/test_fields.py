"""The benchmark's cloud-like test volume (phenomena/fields.py)."""
import numpy as np
import pytest

from skyfire.phenomena.fields import fractal_blob


@pytest.mark.parametrize("n", [24, 48, 96])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_fractal_blob_is_a_blob_at_every_size_and_seed(n, seed):
    d = fractal_blob((n, n, n), seed=seed)
    assert d.shape == (n, n, n) and d.dtype == np.float32 and d.min() >= 0
    # the ellipsoid of radius 0.8 (squashed 1.6x along y) fills about 13 % of the box; the
    # noise moves its edge but neither empties nor fills the box
    assert 0.05 < (d > 0).mean() < 0.4
    assert d[n // 2, n // 2, n // 2] > 0
    for face in (d[0], d[-1], d[:, 0], d[:, -1], d[:, :, 0], d[:, :, -1]):
        assert face.max() == 0
