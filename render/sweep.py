"""Owner of kernels/sweep.cl: the paper's light sweep with local and global shadow buffers.

Allocates the buffers, orders volumes and slices, enqueues; the physics is in the kernels
(and in their NumPy twin, render/reference.py)."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .context import round_up
from .gpu_scene import PackedScene, light_in_index_space, plane_axes, slice_order, sweep_passes

MAX_GLOBAL_RES = 2048   # texels per side of a directional global buffer
MAX_CUBE_RES = 1024     # texels per side of each cube face of a point light's buffer


@dataclass
class GlobalMap:
    """Geometry of one light's global shadow buffer (see gmap_coords in sweep.cl).
    origin, eu, ev : (4,) float32; res : (4,) int32 = (w, h, faces, enabled)."""

    origin: np.ndarray
    eu: np.ndarray
    ev: np.ndarray
    res: np.ndarray

    @property
    def size(self) -> int:
        return int(self.res[0] * self.res[1] * self.res[2])


def perpendicular_basis(d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    helper = np.array([1.0, 0, 0]) if abs(d[0]) < 0.9 else np.array([0, 1.0, 0])
    u = np.cross(d, helper)
    u /= np.linalg.norm(u)
    return u, np.cross(d, u)


def global_map(packed: PackedScene, light_row: np.ndarray, occluders: list[int]) -> GlobalMap:
    """The buffer carrying shadow between boxes: covers every occluding box, with texels
    no larger than the smallest occluder voxel (capped in count)."""
    vols = packed.scene.volumes
    if not occluders:
        z = np.zeros(4, np.float32)
        return GlobalMap(z, z, z, np.array([1, 1, 1, 0], np.int32))
    texel = min(vols[i].voxel_size.min() for i in occluders)
    if light_row[3] == 0:
        d = light_row[:3].astype(np.float64)
        u, v = perpendicular_basis(d)
        corners = np.concatenate([_corners(vols[i]) for i in occluders])
        uu, vv = corners @ u, corners @ v
        span = max(uu.max() - uu.min(), vv.max() - vv.min())
        texel = max(texel, span / (MAX_GLOBAL_RES - 2))
        w = int(np.ceil((uu.max() - uu.min()) / texel)) + 2
        h = int(np.ceil((vv.max() - vv.min()) / texel)) + 2
        origin = (uu.min() - texel) * u + (vv.min() - texel) * v
        return GlobalMap(np.array([*origin, 0], np.float32), np.array([*(u / texel), 0], np.float32),
                         np.array([*(v / texel), 0], np.float32), np.array([w, h, 1, 1], np.int32))
    P = light_row[:3].astype(np.float64)
    # a texel near a face centre spans 2/res radians: match the nearest occluder's voxel
    dist = min(max(_box_distance(vols[i], P), vols[i].voxel_size.min()) for i in occluders)
    res = int(min(MAX_CUBE_RES, max(8, np.ceil(2.0 * dist / texel))))
    z = np.zeros(4, np.float32)
    return GlobalMap(z, z, z, np.array([res, res, 6, 1], np.int32))


def _corners(vol) -> np.ndarray:
    lo, hi = vol.world_bounds()
    c = np.array(np.meshgrid([0, 1], [0, 1], [0, 1], indexing="ij")).reshape(3, -1).T
    return lo + c * (hi - lo)


def _box_distance(vol, p: np.ndarray) -> float:
    lo, hi = vol.world_bounds()
    return float(np.linalg.norm(p - np.clip(p, lo, hi)))


def light_order(packed: PackedScene, light_row: np.ndarray) -> list[int]:
    """Volumes sorted along the light, nearest first (section 2.3, step 0-3)."""
    vols = packed.scene.volumes
    if light_row[3] == 0:
        key = [float(v.center @ light_row[:3]) for v in vols]
    else:
        key = [_box_distance(v, light_row[:3].astype(np.float64)) for v in vols]
    return sorted(range(len(vols)), key=lambda i: key[i])


class LightSweep:
    """Shades every voxel of every volume: emission + ambient, then for each light the
    sweep of section 2.1-2.3. Writes the (r, g, b, extinction) grid the compositor reads."""

    def __init__(self, gpu):
        self.gpu = gpu
        self.k_init = gpu.kernel("sweep.cl", "sweep_init")
        self.k_border = gpu.kernel("sweep.cl", "sweep_border")
        self.k_directional = gpu.kernel("sweep.cl", "sweep_slice_directional")
        self.k_point = gpu.kernel("sweep.cl", "sweep_slice_point")
        self.k_writeback = gpu.kernel("sweep.cl", "sweep_writeback")

    def run(self, packed: PackedScene, d_records, d_rho, d_shaded, eye: np.ndarray):
        """d_records : VOLUME_DTYPE records; d_rho : (nvox,) float32; d_shaded : (nvox, 4)
        float32, written. eye : (3,) camera position (the view direction of each voxel)."""
        import pyopencl as cl
        gpu, q = self.gpu, self.gpu.queue
        vols = packed.scene.volumes
        for vi, v in enumerate(vols):
            n = int(np.prod(v.shape))
            self.k_init(q, (round_up(n, 64),), (64,), d_records, np.int32(vi), d_rho, d_shaded,
                        packed.ambient)
        if len(packed.lights) == 0 or not vols:
            return
        occluders = [i for i, v in enumerate(vols) if v.material.occludes]
        # the global buffer only matters when one box can shadow another
        use_global = len(vols) > 1 and bool(occluders)
        plane = max((int(v.dims[b]) + 2) * (int(v.dims[c]) + 2) for v in vols for a in range(3)
                    for b, c in [plane_axes(a)])
        planes = [gpu.empty(4 * plane) for _ in range(4)]
        d_t = gpu.empty(4 * max(int(np.prod(vols[i].shape)) for i in occluders) if use_global else 4)
        eye4 = np.array([*eye, 1.0], np.float32)
        for lpos, lpow in packed.lights:
            gm = global_map(packed, lpos, occluders if use_global else [])
            d_g = gpu.empty(4 * gm.size)
            cl.enqueue_fill_buffer(q, d_g, np.float32(1.0), 0, 4 * gm.size)
            gargs = (d_g, gm.origin, gm.eu, gm.ev, gm.res)
            for vi in (light_order(packed, lpos) if use_global else range(len(vols))):
                v = vols[vi]
                write_t = use_global and v.material.occludes
                lidx = light_in_index_space(lpos, v)
                for axis, sign, owned in sweep_passes(lpos, v):
                    ub, vb = plane_axes(axis)
                    nu, nv = int(v.dims[ub]), int(v.dims[vb])
                    stride = np.array([1, v.dims[0], v.dims[0] * v.dims[1]])
                    e = np.eye(4, dtype=np.float32)
                    ties = int(ub < axis) | (int(vb < axis) << 1)
                    (pt, pe), (ct, ce) = planes[:2], planes[2:]
                    ks = slice_order(lpos, v, axis, sign)
                    full = (round_up((nu + 2) * (nv + 2), 64),)
                    # the plane before the first slice is the box face, all from the global buffer
                    self.k_border(q, full, (64,), d_records, np.int32(vi), pt, pe, np.int32(axis),
                                  np.float32(ks[0] - 0.5 * sign), np.int32(1), lpos, *gargs)
                    if not use_global:  # borders stay 1: fill the other plane once too
                        self.k_border(q, full, (64,), d_records, np.int32(vi), ct, ce, np.int32(axis),
                                      np.float32(0), np.int32(1), lpos, *gargs)
                    for j, k in enumerate(ks):
                        first = j == 0
                        strides = np.array([stride[ub], stride[vb], k * stride[axis], ties], np.int32)
                        ea = e[axis].copy()
                        ea[3] = k
                        common = (d_records, np.int32(vi), d_rho, d_shaded, d_t, np.int32(write_t),
                                  pt, pe, ct, ce, np.int32(first), strides, ea, e[ub], e[vb])
                        if lidx[3] == 0:
                            back = 0.5 if first else 1.0
                            la = abs(float(lidx[axis]))
                            seg = back * np.linalg.norm(v.index_to_world()[:, :3] @ lidx[:3]) / la
                            shift = np.array([-lidx[ub] * back / la, -lidx[vb] * back / la, seg, 0], np.float32)
                            self.k_directional(q, (nu, nv), None, *common, shift, lpos, lpow, eye4)
                        else:
                            self.k_point(q, (nu, nv), None, *common, lidx, lpos, lpow, eye4)
                        if use_global:
                            self.k_border(q, (round_up(2 * (nu + 2) + 2 * nv, 64),), (64,), d_records,
                                          np.int32(vi), ct, ce, np.int32(axis), np.float32(k), np.int32(0),
                                          lpos, *gargs)
                        pt, pe, ct, ce = ct, ce, pt, pe
                if write_t:
                    w, h, faces = (int(x) for x in gm.res[:3])
                    self.k_writeback(q, (round_up(w, 16), round_up(h, 4), faces), (16, 4, 1),
                                     d_records, np.int32(vi), d_t, d_g, lpos, gm.origin, gm.eu,
                                     gm.ev, gm.res)
