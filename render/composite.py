"""Owner of kernels/composite.cl: front-to-back compositing at the volumes' own resolution,
then the warp to the output image."""
from __future__ import annotations

import numpy as np

from .context import round_up
from .gpu_scene import PackedScene
from .settings import RenderSettings


def composite_resolution(packed: PackedScene, settings: RenderSettings) -> tuple[int, int]:
    """(w, h) of the composite: ``pixels_per_voxel`` samples per voxel footprint at the
    nearest point of the nearest box, never more than the output has pixels.

    A voxel of size s at distance z subtends s / z radians; an output pixel subtends about
    2 tan(fov_y / 2) / height. Compositing costs per sample, so this keeps frame time flat
    as the output grows past the volume's own resolution.
    """
    cam = packed.scene.camera
    if settings.pixels_per_voxel == 0 or not packed.scene.volumes:
        return cam.width, cam.height
    pixel = 2 * np.tan(np.radians(cam.fov_y) / 2) / cam.height
    voxel = np.inf
    for v in packed.scene.volumes:
        dist = v.distance(cam.position)
        if dist == 0:
            return cam.width, cam.height
        voxel = min(voxel, v.voxel_size.min() / dist)
    scale = min(1.0, settings.pixels_per_voxel * pixel / voxel)
    return max(1, int(np.ceil(cam.width * scale))), max(1, int(np.ceil(cam.height * scale)))


class Compositor:
    def __init__(self, gpu):
        self.gpu = gpu
        self.k_composite = gpu.kernel("composite.cl", "composite")
        self.k_warp = gpu.kernel("composite.cl", "warp")
        self.k_occupancy = gpu.kernel("composite.cl", "occupancy")

    def occupancy(self, packed: PackedScene, d_records, d_rho):
        """(total bricks,) uint8 on the device: which bricks of each volume hold density
        (empty-space skipping for compositing and the raytrace reference)."""
        d_occ = self.gpu.empty(int(packed.occ_offsets[-1]))
        for vi, rec in enumerate(packed.records):
            nb = [int(x) for x in rec["occ"]]
            self.k_occupancy(self.gpu.queue, (round_up(nb[0], 4), round_up(nb[1], 4), nb[2]), (4, 4, 1),
                             d_records, np.int32(vi), d_rho, d_occ)
        return d_occ

    def run(self, packed: PackedScene, settings: RenderSettings, d_records, d_occ, d_shaded):
        """Returns ((height, width, 4) float32 premultiplied RGBA, composite (w, h))."""
        gpu, q = self.gpu, self.gpu.queue
        cam = packed.scene.camera
        W, H = cam.width, cam.height
        w, h = composite_resolution(packed, settings)
        d_small = gpu.empty(16 * w * h)
        c = packed.camera
        self.k_composite(q, (round_up(w, 16), round_up(h, 4)), (16, 4), d_records,
                         np.int32(len(packed.records)), d_occ, d_shaded, c[0], c[1], c[2], c[3],
                         np.int32(w), np.int32(h), np.int32(W), np.int32(H),
                         np.float32(settings.step), np.float32(settings.min_transmittance),
                         packed.background, d_small)
        if (w, h) == (W, H):
            return gpu.to_host(d_small, (H, W, 4)), (w, h)
        d_out = gpu.empty(16 * W * H)
        self.k_warp(q, (round_up(W, 16), round_up(H, 4)), (16, 4), d_small, np.int32(w),
                    np.int32(h), d_out, np.int32(W), np.int32(H))
        return gpu.to_host(d_out, (H, W, 4)), (w, h)

