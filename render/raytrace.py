"""Owner of kernels/raytrace.cl: the brute-force shadow-ray reference."""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .gpu_scene import PackedScene
from .settings import RenderSettings, aov_layers
from .metaballs import padded_tile
from .particle_field import ParticleField


PACKET = 8  # rays traced together by one work-item (kernels/raytrace.cl)

FIELD_DTYPE = np.dtype([  # struct Field in kernels/raytrace.cl
    ("noise", np.float32, (12,)), ("voxel", np.float32, (3,)), ("amplitude", np.float32),
    ("bins", np.int32, (3,)), ("particles", np.int32),
    ("records", np.int32), ("start", np.int32), ("items", np.int32), ("tile", np.int32),
    ("tile_shift", np.int32), ("bin", np.int32), ("pad", np.int32, (2,)),
])
assert FIELD_DTYPE.itemsize == 112


def all_pixels(width: int, height: int) -> np.ndarray:
    """(height * width, 2) float32 pixel-centre coordinates, row by row from the top left."""
    y, x = np.mgrid[0:height, 0:width]
    return np.stack([x.ravel() + 0.5, y.ravel() + 0.5], 1).astype(np.float32)


def has_field(vol) -> bool:
    """Whether the volume's density is defined between voxel centres other than by its
    grid, trilinear (ChannelProvider.has_field)."""
    return vol.provider is not None and vol.provider.has_field


def traces_field(vol, raytrace_density: str) -> bool:
    """Whether raytrace with this raytrace_density (RenderSettings) samples the volume's
    point field rather than its grid."""
    return raytrace_density == "exact" and has_field(vol)


def point_field(vol, raytrace_density: str):
    """What raytrace samples of the volume besides grids: its point field
    (ChannelProvider.field) where traces_field, else None (its grid, trilinear)."""
    return vol.provider.field(vol.world_to_index()) if traces_field(vol, raytrace_density) else None


class Fields(NamedTuple):
    """How raytrace samples each volume: records (nvol,) FIELD_DTYPE; the point fields'
    arrays concatenated (ParticleField's and SegmentField's records as float8 rows (N, 8)
    float32, start, items int32, the particles' tiles float32, each at least one element);
    occ : the scene's concatenated occupancy (uint8) with each field volume's part taken
    from its bins."""
    records: np.ndarray
    particles: np.ndarray
    start: np.ndarray
    items: np.ndarray
    tiles: np.ndarray
    occ: np.ndarray


def pack_fields(packed: PackedScene, occ: np.ndarray, raytrace_density: str) -> Fields:
    """The volumes' point fields (ChannelProvider.field) where raytrace_density is "exact"
    (RenderSettings), grids for the rest. occ : (bricks,) uint8, the occupancy of the
    volumes' grids (Compositor.occupancy)."""
    recs = np.zeros(len(packed.scene.volumes), FIELD_DTYPE)
    parts, starts, items, tiles = [], [], [], []
    occ = occ.copy()
    for i, v in enumerate(packed.scene.volumes):
        f = point_field(v, raytrace_density)
        if f is None:
            continue
        r = recs[i]
        r["voxel"], r["bins"], r["bin"], r["particles"] = f.voxel, f.bins, f.bin, f.kind
        r["records"], r["start"], r["items"] = (sum(len(a) for a in arrs) for arrs in (parts, starts, items))
        if f.kind == ParticleField.kind:  # the noise the particles' radii wobble by
            r["noise"], r["amplitude"] = f.noise.ravel(), f.amplitude
            r["tile"], r["tile_shift"] = sum(t.size for t in tiles), f.tile.shape[0].bit_length() - 1
            tiles.append(padded_tile(f.tile).ravel())
        parts.append(f.records.reshape(-1, 8))  # float8 rows: a particle's one, a segment's two
        starts.append(f.start)
        items.append(f.items)
        occ[packed.occ_offsets[i]:packed.occ_offsets[i + 1]] = f.occupancy().ravel()

    def cat(arrs, dtype, shape=(1,)):
        return np.ascontiguousarray(np.concatenate(arrs) if arrs else np.zeros(shape, dtype), dtype)

    return Fields(recs, cat(parts, np.float32, (1, 8)), cat(starts, np.int32), cat(items, np.int32),
                  cat(tiles, np.float32), occ)


class RayTracer:
    def __init__(self, gpu):
        self.gpu = gpu

    def run(self, packed: PackedScene, settings: RenderSettings, d_records, d_rho, occ: np.ndarray,
            pixels: np.ndarray | None = None, aovs: bool = False):
        """occ : (bricks,) uint8 occupancy of the grids (on the host). pixels : (n, 2)
        float32 continuous pixel coordinates, or None for the whole image. aovs : also
        keep the AOV layers (render/settings.py, aov_layers).
        Returns ((n, 4) float32 premultiplied RGBA, or (height, width, 4) for the image;
        the layers as Frame.aovs, or None)."""
        gpu, q = self.gpu, self.gpu.queue
        cam = packed.scene.camera
        whole = pixels is None
        px = all_pixels(cam.width, cam.height) if whole else np.ascontiguousarray(pixels, np.float32)
        n = len(px)
        f = pack_fields(packed, occ, settings.raytrace_density)
        fields = [gpu.to_device(a) for a in (f.records if len(f.records) else np.zeros(1, FIELD_DTYPE),
                                             f.particles, f.start, f.items, f.tiles)]
        d_occ = gpu.to_device(f.occ if len(f.occ) else np.zeros(1, np.uint8))
        d_px = gpu.to_device(px)
        out, d_out = gpu.output("raytrace.out", (n, 4))
        lights = packed.lights if len(packed.lights) else np.zeros((1, 2, 4), np.float32)
        d_lights, d_tables = gpu.to_device(lights), gpu.to_device(packed.tables)
        sums = settings.multiple_scattering.sum_table([v.material.phase for v in packed.scene.volumes])
        d_sums = gpu.to_device(sums if len(sums) else np.zeros(1, np.float32))  # (no volume: any buffer)
        c = packed.camera
        # built with the particle code only where a volume has particles (the kernel for
        # grids alone is faster without it); GPU.kernel builds each variant once
        k = gpu.kernel("raytrace.cl", "raytrace", {"PARTICLES": int(f.records["particles"].any()), "AOVS": int(aovs)})
        aov, d_aov = gpu.output("raytrace.aov", (n, 8)) if aovs else (None, gpu.kept("raytrace.no_aov", 4))
        # work-groups of one work-item (a packet of rays, independent of the others): one
        # compiled kernel for every image size (PoCL compiles a kernel anew, seconds for
        # this one, for each local size, and picks one per global size), no slower
        # (docs/pocl-notes.md, section 11)
        k(q, (-(-n // PACKET),), (1,), d_records, np.int32(len(packed.records)), d_occ, d_rho, *fields,
          d_tables, d_lights, np.int32(len(packed.lights)), packed.ambient, c[0], c[1], c[2], c[3], d_px, np.int32(n),
          np.float32(settings.step), np.float32(settings.shadow_step), np.float32(settings.min_transmittance),
          packed.background, settings.multiple_scattering.packed(), d_sums, d_out, d_aov)
        gpu.fetch(d_out, out)
        shape = (cam.height, cam.width) if whole else (n,)
        layers = aov_layers(gpu.fetch(d_aov, aov), shape) if aovs else None
        return out.reshape(*shape, 4), layers
