"""Owner of kernels/raytrace.cl: the brute-force shadow-ray reference."""
from __future__ import annotations

import numpy as np

from .gpu_scene import PackedScene
from .settings import RenderSettings


PACKET = 8  # rays traced together by one work-item (kernels/raytrace.cl)


def all_pixels(width: int, height: int) -> np.ndarray:
    """(height * width, 2) float32 pixel-centre coordinates, row by row from the top left."""
    y, x = np.mgrid[0:height, 0:width]
    return np.stack([x.ravel() + 0.5, y.ravel() + 0.5], 1).astype(np.float32)


class RayTracer:
    def __init__(self, gpu):
        self.gpu = gpu
        self.k_raytrace = gpu.kernel("raytrace.cl", "raytrace")

    def run(self, packed: PackedScene, settings: RenderSettings, d_records, d_occ, d_rho,
            pixels: np.ndarray | None = None) -> np.ndarray:
        """pixels : (n, 2) float32 continuous pixel coordinates, or None for the whole image.
        Returns (n, 4) float32 premultiplied RGBA, or (height, width, 4) for the image."""
        gpu, q = self.gpu, self.gpu.queue
        cam = packed.scene.camera
        whole = pixels is None
        px = all_pixels(cam.width, cam.height) if whole else np.ascontiguousarray(pixels, np.float32)
        n = len(px)
        d_px = gpu.to_device(px)
        out, d_out = gpu.output("raytrace.out", (n, 4))
        lights = packed.lights if len(packed.lights) else np.zeros((1, 2, 4), np.float32)
        d_lights = gpu.to_device(lights)
        c = packed.camera
        self.k_raytrace(q, (-(-n // PACKET),), None, d_records, np.int32(len(packed.records)),
                        d_occ, d_rho, d_lights, np.int32(len(packed.lights)), packed.ambient,
                        c[0], c[1], c[2], c[3], d_px, np.int32(n), np.float32(settings.step),
                        np.float32(settings.shadow_step), np.float32(settings.min_transmittance),
                        packed.background, d_out)
        gpu.fetch(d_out, out)
        return out.reshape(cam.height, cam.width, 4) if whole else out

