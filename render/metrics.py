"""Image error metrics shared by the tests and the benchmarks."""
from __future__ import annotations

import numpy as np


def relative_rms(image: np.ndarray, reference: np.ndarray) -> float:
    """Relative RMS error of radiance: sqrt(mean((a - b)^2)) / sqrt(mean(b^2)) over RGB.
    image, reference : (..., 4) or (..., 3) float arrays of the same shape."""
    a, b = np.asarray(image)[..., :3], np.asarray(reference)[..., :3]
    return float(np.sqrt(((a - b) ** 2).mean()) / np.sqrt((b ** 2).mean()))
