"""A scene laid out for the kernels: the Volume records (kernels/common.h), the
concatenated density grids, lights and camera as float4 rows. Used by every kernel owner
and by the NumPy references, so host and device read one layout."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .scene import BLENDS, CHANNELS, FILTERS, DirectionalLight, PointLight, Scene, Volume

f3 = (np.float32, (3,))
VOLUME_DTYPE = np.dtype([
    ("w2i", np.float32, (12,)), ("i2w", np.float32, (12,)),
    ("wmin", f3), ("voxel", np.float32), ("wmax", f3), ("blend", np.float32),
    ("dims", np.int32, (3,)), ("offset", np.int32),
    ("albedo", f3), ("sigma_t", np.float32), ("emit_k0", f3), ("Kd", np.float32),
    ("Ks", np.float32), ("Shi", np.float32), ("atten_scale", np.float32), ("atten_exponent", np.float32),
    ("lobe_type", np.float32, (4,)), ("lobe_g", np.float32, (4,)), ("lobe_w", np.float32, (4,)),
    ("occ", np.int32, (3,)), ("occ_offset", np.int32),
    ("emit_k1", f3), ("emit_source", np.int32),
    ("temperature", np.int32), ("emission", np.int32), ("table", np.int32), ("table_count", np.int32),
    ("table_t0", np.float32), ("table_inv_dt", np.float32), ("filter", np.int32), ("pad", np.int32, (5,)),
])
assert VOLUME_DTYPE.itemsize == 320  # sizeof(Volume) in kernels/common.h
OCC_BRICK = 8  # kernels/common.h
OCC_SHIFT = 3  # log2(OCC_BRICK)


def occupancy_dims(vol: Volume) -> np.ndarray:
    """(nbx, nby, nbz): bricks of OCC_BRICK voxels covering the grid."""
    return -(-vol.dims // OCC_BRICK)


def volume_occupancy(packed: "PackedScene", occ: np.ndarray, vi: int) -> np.ndarray:
    """Volume vi's part of the concatenated occupancy occ (Compositor.occupancy, on the
    host), as (nbz, nby, nbx)."""
    return occ[packed.occ_offsets[vi]:packed.occ_offsets[vi + 1]].reshape(
        tuple(int(n) for n in packed.records[vi]["occ"][::-1]))


def brick_strides(v: Volume, axis: int) -> np.ndarray:
    """(4,) int32: the strides of v's occupancy grid (bricks (nbz, nby, nbx)) along the
    sweep or slice axis and the plane's u and v axes (common.h, occupied_row)."""
    nbx, nby, _ = (int(n) for n in occupancy_dims(v))
    s = (1, nbx, nbx * nby)
    ub, vb = plane_axes(axis)
    return np.array([s[axis], s[ub], s[vb], 0], np.int32)


def pack_volume(vol: Volume, offset: int, occ_offset: int, places: dict, emission, table: int) -> np.ndarray:
    """One VOLUME_DTYPE record; offset: index of voxel (0,0,0) among the scene's voxels (and
    of its density in the channel buffer), occ_offset: index of brick (0,0,0) in the
    concatenated occupancy grids, places: float offsets of its other channels in the
    channel buffer, emission: its material's emission packed (render/emission.py, Packed),
    table: index of that colour table's first sample in the scene's tables."""
    m = vol.material
    rec = np.zeros((), VOLUME_DTYPE)
    rec["w2i"] = vol.world_to_index().ravel()
    rec["i2w"] = vol.index_to_world().ravel()
    rec["wmin"], rec["wmax"] = vol.world_bounds()
    rec["voxel"] = vol.voxel_size.min()
    rec["blend"] = BLENDS[m.blend]
    rec["dims"], rec["offset"] = vol.dims, offset
    rec["albedo"], rec["sigma_t"] = m.albedo, m.sigma_t
    rec["Kd"], rec["Ks"], rec["Shi"] = m.Kd, m.Ks, m.Shi
    rec["atten_scale"], rec["atten_exponent"] = m.attenuation.scale, m.attenuation.exponent
    rec["lobe_type"], rec["lobe_g"], rec["lobe_w"] = m.phase.packed()
    rec["occ"], rec["occ_offset"] = occupancy_dims(vol), occ_offset
    e = emission
    rec["emit_k0"], rec["emit_k1"], rec["emit_source"] = e.k0, e.k1, e.source
    rec["temperature"], rec["emission"] = places.get("temperature", -1), places.get("emission", -1)
    rec["table"], rec["table_count"] = (table, len(e.table)) if e.table is not None else (0, 0)
    rec["table_t0"], rec["table_inv_dt"] = e.t0, 1.0 / e.dt
    rec["filter"] = FILTERS[vol.filter_type]
    return rec


def pack_light(light) -> np.ndarray:
    """(2, 4) float32: position row (w = 0 directional: direction of travel; w = 1 point)
    and power row (irradiance or intensity; w: a point light's radius squared)."""
    if isinstance(light, DirectionalLight):
        return np.array([[*light.direction, 0.0], [*light.irradiance, 0.0]], np.float32)
    if isinstance(light, PointLight):
        return np.array([[*light.position, 1.0], [*light.intensity, light.radius ** 2]], np.float32)
    raise TypeError(f"not a direct light: {light!r}")


@dataclass
class PackedScene:
    """records : (nvol,) VOLUME_DTYPE. offsets : (nvol + 1,) voxel offsets (total last),
    which are also the density channels' float offsets in the channel buffer; places :
    per volume, {channel: float offset} of its other channels there (after every density);
    nfloats : the channel buffer's size in floats. occ_offsets : as offsets, for occupancy
    bricks. tables : (n, 4) float32 the materials' colour tables (rgb, 0), concatenated.
    lights : (nlights, 2, 4) float32 (see pack_light). ambient, background : (4,) float32.
    camera : (4, 4) float32 (Camera.raster)."""

    scene: Scene
    records: np.ndarray
    offsets: np.ndarray
    places: list
    nfloats: int
    occ_offsets: np.ndarray
    tables: np.ndarray
    lights: np.ndarray
    ambient: np.ndarray
    background: np.ndarray
    camera: np.ndarray

    @property
    def nvox(self) -> int:
        return int(self.offsets[-1])


def pack_scene(scene: Scene) -> PackedScene:
    sizes = [int(np.prod(v.shape)) for v in scene.volumes]
    offsets = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
    # the other channels after every volume's density: voxel offsets stay density offsets
    places, end = [], int(offsets[-1])
    for v, n in zip(scene.volumes, sizes):
        own = {}
        for name in v.channel_names:
            if name != "density":
                own[name] = end
                end += n * CHANNELS[name]
        places.append(own)
    if end >= 2**31:
        raise ValueError(f"scene has {end} channel values; at most 2**31 - 1 fit one device buffer")
    bricks = [int(np.prod(occupancy_dims(v))) for v in scene.volumes]
    occ_offsets = np.concatenate([[0], np.cumsum(bricks)]).astype(np.int64)
    tables, records, first = [], [], 0
    for v, o, b, own in zip(scene.volumes, offsets[:-1], occ_offsets[:-1], places):
        e = v.material.emission.pack(v.material.sigma_t, v.material.albedo)
        records.append(pack_volume(v, int(o), int(b), own, e, first))
        if e.table is not None:
            tables.append(np.pad(e.table, ((0, 0), (0, 1))))
            first += len(e.table)
    records = np.array(records, VOLUME_DTYPE).reshape(-1)
    lights = np.array([pack_light(l) for l in scene.direct_lights], np.float32).reshape(-1, 2, 4)
    return PackedScene(scene, records, offsets, places, end, occ_offsets,
                       np.concatenate(tables).astype(np.float32) if tables else np.zeros((1, 4), np.float32),
                       lights, np.array([*scene.ambient, 0.0], np.float32),
                       np.array([*scene.background, 0.0], np.float32), scene.camera.raster())


def light_in_index_space(light_row: np.ndarray, vol: Volume) -> np.ndarray:
    """(4,) float32: a directional light's direction of travel (w = 0) or a point light's
    position (w = 1) in the volume's continuous voxel index space."""
    w2i = vol.world_to_index()
    p = light_row[:3].astype(np.float64)
    if light_row[3] == 0:
        return np.array([*(w2i[:, :3] @ p), 0.0], np.float32)
    return np.array([*(w2i[:, :3] @ p + w2i[:, 3]), 1.0], np.float32)


def plane_axes(axis: int) -> tuple[int, int]:
    """The in-plane axes (u, v) of slices across `axis`, in x, y, z order (kernels/sweep.cl)."""
    return tuple(b for b in range(3) if b != axis)


def sweep_passes(light_row: np.ndarray, vol: Volume) -> list[tuple[int, int]]:
    """The sweeps that cover a volume for one light: (axis, sign) each.

    Directional: one sweep along the index axis most aligned with the light, in its
    direction of travel. Point: one per pyramid (+-x, +-y, +-z around the light) that owns
    a voxel of the box; a voxel belongs to the pyramid of its dominant axis from the light.
    """
    li = light_in_index_space(light_row, vol)
    if li[3] == 0:
        a = int(np.argmax(np.abs(li[:3])))
        return [(a, 1 if li[a] > 0 else -1)]
    lo, hi = np.zeros(3), vol.dims - 1.0
    P = li[:3].astype(np.float64)
    near = np.abs(np.clip(P, lo, hi) - P)   # smallest |voxel - light| per axis
    passes = []
    for a in range(3):
        for s in (1, -1):
            far = (hi[a] - P[a]) if s > 0 else (P[a] - lo[a])
            others = [near[b] for b in range(3) if b != a]
            if far > 0 and far >= max(others):
                passes.append((a, s))
    return passes


def slice_order(light_row: np.ndarray, vol: Volume, axis: int, sign: int) -> list[int]:
    """Slices of one sweep, nearest the light first: all of them for a directional light,
    those on the pyramid's side of a point light otherwise."""
    n = int(vol.dims[axis])
    ks = np.arange(n) if sign > 0 else np.arange(n)[::-1]
    li = light_in_index_space(light_row, vol)
    if li[3] != 0:
        # the light's own slice goes to the + side, so every voxel has one pyramid
        rel = (ks - li[axis]) * sign
        ks = ks[rel >= 0] if sign > 0 else ks[rel > 0]
    return ks.tolist()
