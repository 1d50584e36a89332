"""NumPy twins of the kernels (float64), for small grids: the oracles of the tests.

Each function follows its kernel step for step (kernels/sweep.cl, composite.cl,
raytrace.cl, shade.h), vectorised over voxels, slices or rays; they share the host-side
planning (slice order, global buffer geometry, composite resolution) with the owners.
"""
from __future__ import annotations

import numpy as np

from . import medium
from .composite import SlicePlan, composite_plan, composite_resolution, ray_shading
from .gpu_scene import OCC_BRICK, PackedScene, light_in_index_space, plane_axes, slice_order, sweep_passes
from .medium import eye_extinction, shadow_extinction
from .multiscatter import SINGLE
from .raytrace import all_pixels, point_field
from .settings import RenderSettings
from .sweep import (POINT_MARGIN, GlobalMap, column_steps, directional_sweeps, global_map, plane_texels, sweep_groups,
                    swept_by_lights)

# ---------------------------------------------------------------- sampling and shading


def cubic_weights(t: np.ndarray) -> list[np.ndarray]:
    """Catmull-Rom weights of the taps at -1, 0, 1, 2 for fractions t between taps 0 and 1
    (common.h, cubic_weights8)."""
    return [((-0.5 * t + 1) * t - 0.5) * t, (1.5 * t - 2.5) * t * t + 1, ((-1.5 * t + 2) * t + 0.5) * t,
            (0.5 * t - 0.5) * t * t]


def sample_grid(grid: np.ndarray, p: np.ndarray, filter_type: str = "trilinear") -> np.ndarray:
    """Lookup by a volume's filter_type (render/scene.py FILTERS): trilinear, or tricubic
    Catmull-Rom with taps past the edges clamped to it and the result clamped at 0
    (common.h, sample_grid8_cubic). grid : (nz, ny, nx[, c]); p : (..., 3) continuous index
    (x, y, z), clamped to the outermost centres. Returns (...) or (..., c)."""
    if filter_type == "catmull_rom":
        return _sample_cubic(grid, p)
    dims = np.array(grid.shape[:3][::-1])
    hi = dims - 1.0
    p = np.clip(p, 0.0, hi)
    fl = np.minimum(np.floor(p), np.maximum(hi - 1.0, 0.0))
    f = p - fl
    i = fl.astype(np.int64)
    j = np.minimum(i + 1, dims - 1)
    out = 0.0
    for cz in (0, 1):
        for cy in (0, 1):
            for cx in (0, 1):
                w = ((f[..., 0] if cx else 1 - f[..., 0]) * (f[..., 1] if cy else 1 - f[..., 1])
                     * (f[..., 2] if cz else 1 - f[..., 2]))
                val = grid[(j if cz else i)[..., 2], (j if cy else i)[..., 1], (j if cx else i)[..., 0]]
                out = out + (w[..., None] * val if grid.ndim == 4 else w * val)
    return out


def _sample_cubic(grid: np.ndarray, p: np.ndarray) -> np.ndarray:
    dims = np.array(grid.shape[:3][::-1])
    p = np.clip(p, 0.0, dims - 1.0)
    i = np.minimum(np.floor(p), np.maximum(dims - 2.0, 0.0)).astype(np.int64)
    w = [cubic_weights(p[..., a] - i[..., a]) for a in range(3)]
    at = [[np.clip(i[..., a] + k, 0, dims[a] - 1) for k in (-1, 0, 1, 2)] for a in range(3)]
    out = 0.0
    for kz in range(4):
        for ky in range(4):
            for kx in range(4):
                wt = w[2][kz] * w[1][ky] * w[0][kx]
                val = grid[at[2][kz], at[1][ky], at[0][kx]]
                out = out + (wt[..., None] * val if grid.ndim == 4 else wt * val)
    return np.maximum(out, 0.0)


def bilinear(m: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """m : (h, w[, c]); uv : (..., 2) continuous texel coordinates clamped to centres."""
    return sample_grid(m[None], np.concatenate([uv, np.zeros(uv.shape[:-1] + (1,))], -1))


def bicubic(m: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """m : (h, w); uv : (..., 2) continuous texel coordinates clamped to centres: Catmull-Rom,
    taps past the edges clamped to it, the result clamped to the four nearest texels'
    range (shadow_map.h: bicubic8)."""
    h, w = m.shape
    p = np.clip(uv, 0.0, [w - 1.0, h - 1.0])
    i = np.minimum(np.floor(p), np.maximum([w - 2.0, h - 2.0], 0.0)).astype(np.int64)
    f = p - i
    wu, wv = cubic_weights(f[..., 0]), cubic_weights(f[..., 1])
    cols = [np.clip(i[..., 0] + k, 0, w - 1) for k in (-1, 0, 1, 2)]
    rows = [np.clip(i[..., 1] + k, 0, h - 1) for k in (-1, 0, 1, 2)]
    value = sum(wv[a] * sum(wu[b] * m[rows[a], cols[b]] for b in range(4)) for a in range(4))
    near = np.stack([m[rows[a], cols[b]] for a in (1, 2) for b in (1, 2)])
    return np.clip(value, near.min(0), near.max(0))


def affine(m: np.ndarray, p: np.ndarray) -> np.ndarray:
    return p @ m[:, :3].T + m[:, 3]


def inside_box(p: np.ndarray, dims: np.ndarray) -> np.ndarray:
    return np.all((p >= -0.5) & (p <= dims - 0.5), axis=-1)


STEP_SLACK = 1e-4  # kernels/common.h


def step_count(x: np.ndarray) -> np.ndarray:
    """ceil(x) and at least 1, x within STEP_SLACK of a whole number taken as it (common.h,
    step_count)."""
    return np.maximum(np.ceil(x - STEP_SLACK), 1.0)


def box_hit(o: np.ndarray, d: np.ndarray, dims: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Entry/exit t of rays o + t d against [-0.5, n - 0.5]^3 (index space)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / d
        ta, tb = (-0.5 - o) * inv, (dims - 0.5 - o) * inv
    ta, tb = np.nan_to_num(ta, nan=-np.inf), np.nan_to_num(tb, nan=np.inf)
    return np.minimum(ta, tb).max(-1), np.maximum(ta, tb).min(-1)


def shade_base(vol, rho: np.ndarray, ambient: np.ndarray) -> np.ndarray:
    """Ambient light scattered per world unit (the paper's Kd Ia term, unshadowed)."""
    m = vol.material
    return rho[..., None] * (m.sigma_t * m.albedo * ambient[:3])


def light_at(light_row: np.ndarray, x: np.ndarray):
    """(direction light travels (..., 3), irradiance (..., 3)) at world points x."""
    pos, power = light_row.astype(np.float64)
    if pos[3] == 0:
        return np.broadcast_to(pos[:3], x.shape), np.broadcast_to(power[:3], x.shape)
    r = x - pos[:3]
    d2 = np.maximum((r * r).sum(-1, keepdims=True), 1e-12)
    return r / np.sqrt(d2), power[:3] / (d2 + power[3])  # power[3]: the light's radius squared


def density_gradient(vol, density, p: np.ndarray) -> np.ndarray:
    """World-space gradient by central differences half a voxel apart; density(p) -> (...)
    at continuous voxel indices p (..., 3)."""
    e = np.eye(3) * 0.5
    g = np.stack([density(p + e[i]) - density(p - e[i]) for i in range(3)], -1)
    return g @ vol.world_to_index()[:, :3]


def density_of(vol, raytrace_density: str):
    """density(p) at continuous voxel indices p (..., 3) as raytrace samples it: for
    raytrace_density "exact" a channel provider's point field where it has one (metaball
    particles), else the grid, by the volume's filter_type."""
    field = point_field(vol, raytrace_density)
    if field is not None:
        return field.density
    rho = vol.density_array().astype(np.float64)
    return lambda p: sample_grid(rho, p, vol.filter_type)


def channels_of(vol, raytrace_density: str):
    """channels(p) -> {name: values (...) or (..., 3)} at continuous voxel indices p (..., 3),
    as raytrace samples them for the medium's emission (render/medium.py): the point field
    where density_of takes it, else the grids by the volume's filter_type; "density"
    always there. From grids, a colour table's emission is the medium's at the voxels, then
    reconstructed, under "emitted" (kernels/medium.h, grid_emission8, volume_emission8)."""
    field = point_field(vol, raytrace_density)
    if field is not None:
        return field.channels
    grids = {k: np.asarray(a, np.float64) for k, a in vol.arrays().items()}
    grids.setdefault("density", np.zeros(vol.shape))
    if vol.material.emission.emits and ("temperature" in vol.material.emission.channels
                                        or vol.filter_type == "catmull_rom"):
        grids = {"density": grids["density"], "emitted": medium.emission(vol, grids)}
    return lambda p: {k: sample_grid(g, p, vol.filter_type) for k, g in grids.items()}


def emitted(vol, channels, p: np.ndarray) -> np.ndarray:
    """(..., 3) radiance emitted per world unit at continuous voxel indices p, channels as
    channels_of's (none sampled for a medium that does not emit)."""
    if not vol.material.emission.emits:
        return np.zeros(p.shape[:-1] + (3,))
    ch = channels(p)
    return ch["emitted"] if "emitted" in ch else medium.emission(vol, ch)


def shade_light(vol, ext, x, to_eye, light_row, T, grad, multiple_scattering=SINGLE, extinction=None):
    """Source per world unit from one light (shade.h: shade_light), with the octaves of
    multiple scattering (render/multiscatter.py; the surface terms on octave 0 alone) at
    the medium's extinction there (default ext)."""
    extinction = ext if extinction is None else extinction
    m = vol.material
    travel, E = light_at(light_row, x)
    w = multiple_scattering.scattered(m.phase, (travel * to_eye).sum(-1), T, extinction, tabulated=True)
    if m.Kd > 0 or m.Ks > 0:
        gl = np.linalg.norm(grad, axis=-1)
        ok = gl > 1e-20
        n = -grad / np.where(ok, gl, 1.0)[..., None]
        ndl = -(n * travel).sum(-1)
        r = travel - 2 * (travel * n).sum(-1, keepdims=True) * n
        rv = np.maximum((r * to_eye).sum(-1), 0.0)
        w = w + T * np.where(ok, m.Kd * np.maximum(ndl, 0) + np.where(ndl > 0, m.Ks * rv ** m.Shi, 0), 0)
    return (ext * w)[..., None] * m.albedo * E


THICK_FROM = 0.25          # shade.h: the centre chord's optical depth below which a voxel keeps T
THICK_MIN_T = 1e-37        # shade.h: transmittance below is taken as it (finite logs)
THICK_KAPPA_PER_EXT = 4.0  # shade.h: |kappa| at most this times the eye's extinction
THICK_MAX_B = 60.0         # and |kappa| L at most this
THICK_CLOSED = 1e-6        # shade.h: the weight of the centre's chord where no face is open


def _log_segment_weight(x: np.ndarray) -> np.ndarray:
    """ln((1 - exp(-x)) / x) for any x (shade.h: log2_segment_weight, in natural units)."""
    ax = np.abs(x)
    with np.errstate(divide="ignore", invalid="ignore"):
        w = np.where(ax > 1e-3, -np.expm1(-ax) / ax, 1 - 0.5 * ax)
    return np.log(w) + np.maximum(-x, 0.0)


def _toward(a: np.ndarray, axis: int, up: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(a's neighbour along array axis `axis`, one up where `up` else one down, clamped;
    whether it is inside the grid)."""
    n = a.shape[axis]
    idx = np.arange(n).reshape([-1 if k == axis else 1 for k in range(a.ndim)])
    j = np.where(up, idx + 1, idx - 1)
    inside = (j >= 0) & (j < n)
    return np.take_along_axis(a, np.clip(j, 0, n - 1), axis), inside


def eye_weighted_transmittance(vol, T: np.ndarray, rho: np.ndarray, to_eye: np.ndarray) -> np.ndarray:
    """The light's transmittance T (nz, ny, nx) at the voxel centres integrated along each
    voxel's chord from its open faces toward the eye against the eye's attenuation, the
    light's optical depth taken linear along it (shade.h: eye_weighted_transmittance, which
    derives it). to_eye (nz, ny, nx, 3) unit, world."""
    lt = np.log(np.maximum(T, THICK_MIN_T))
    grad = np.stack([np.gradient(lt, axis=a) if lt.shape[a] > 1 else np.zeros_like(lt) for a in (2, 1, 0)], -1)
    te = to_eye @ vol.world_to_index()[:, :3].T  # index units per world unit toward the eye
    at = np.abs(te)
    m = np.maximum(at.max(-1), 1e-30)  # the centre's chord: 1 / m world units
    ext = eye_extinction(vol, rho)
    opened = []
    for k, axis in enumerate((2, 1, 0)):  # x, y, z
        nb, inside = _toward(ext, axis, te[..., k] > 0)
        opened.append(np.where(inside, np.exp(-nb / m), 1.0))
    opened = np.stack(opened, -1)
    entry = 0.5 * (opened.sum(-1) + THICK_CLOSED) / ((at * opened).sum(-1) + THICK_CLOSED * m)
    w = -np.expm1(-np.maximum(ext / m - THICK_FROM, 0.0))  # the correction fades in above THICK_FROM
    de = (1 - w) * 0.5 / m + w * entry
    length = de + 0.5 / m
    kmax = np.minimum(THICK_KAPPA_PER_EXT * ext, THICK_MAX_B / length)
    kappa = np.clip((grad * te).sum(-1), -kmax, kmax)
    a, b = ext * length, kappa * length
    out = np.minimum(np.exp(lt + w * (kappa * de + _log_segment_weight(a + b) - _log_segment_weight(a))), 1.0)
    return np.where(w > 0, out, T)


def segment_weight(tau: np.ndarray) -> np.ndarray:
    tr = np.exp(-tau)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(tau > 1e-3, (1 - tr) / tau, 1 - 0.5 * tau)


# ---------------------------------------------------------------- the light sweep


def _compose(a: int, k, u, v):
    return [np.stack([k, u, v], -1), np.stack([u, k, v], -1), np.stack([u, v, k], -1)][a]


def _in_plane(a: int, p):
    return p[..., list(plane_axes(a))]


def gmap_read(gmap: np.ndarray, gm, lpos: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Global shadow buffer at world points q (sweep.cl: gmap_read)."""
    if gm.res[3] == 0:
        return np.ones(q.shape[:-1])
    w, h, faces = (int(x) for x in gm.res[:3])
    maps = gmap.reshape(faces, h, w)
    if lpos[3] == 0:
        r = q - gm.origin[:3]
        uv = np.stack([r @ gm.eu[:3], r @ gm.ev[:3]], -1) - 0.5
        out = bilinear(maps[0], uv)
        outside = np.any(uv < -0.5, -1) | (uv[..., 0] > w - 0.5) | (uv[..., 1] > h - 0.5)
        return np.where(outside, 1.0, out)
    wv = q - lpos[:3]
    aw = np.abs(wv)
    a = np.where((aw[..., 0] >= aw[..., 1]) & (aw[..., 0] >= aw[..., 2]), 0,
                 np.where(aw[..., 1] >= aw[..., 2], 1, 2))
    out = np.empty(q.shape[:-1])
    for ax in range(3):
        for s in (0, 1):
            sel = (a == ax) & ((np.take(wv, ax, -1) < 0) == bool(s))
            if not sel.any():
                continue
            ww = wv[sel]
            st = _in_plane(ax, ww) / np.abs(ww[:, ax:ax + 1])
            out[sel] = bilinear(maps[2 * ax + s], (st + 1) * (0.5 * w) - 0.5)
    return out


def _exit_transmittance(vol, T: np.ndarray, rho: np.ndarray, o, d, t0, t1) -> np.ndarray:
    """Transmittance where rays o + t d (index space, (m, 3)) leave the box at t1 (m,), from
    the grid T: at their last point in the box of voxel centres, times the half-voxel
    margin's beyond it (sweep.cl: exit_transmittance8)."""
    _, c1 = box_hit(o - 0.5, d, vol.dims - 1)
    s = np.maximum(t0, np.minimum(np.nan_to_num(c1, nan=np.inf), t1))
    ext = shadow_extinction(vol, sample_grid(rho, o + d * t1[:, None]))
    return sample_grid(T, o + d * s[:, None]) * np.exp(-ext * (t1 - s) * np.linalg.norm(d @ vol.index_to_world()[:, :3].T, axis=-1))


def _writeback(vol, T: np.ndarray, rho: np.ndarray, gmap: np.ndarray, gm, lpos: np.ndarray, multiply: bool = False):
    w, h, faces = (int(x) for x in gm.res[:3])
    j, i = np.mgrid[0:h, 0:w]
    maps = gmap.reshape(faces, h, w)
    for face in range(faces):
        if lpos[3] == 0:
            o = (gm.origin[:3] + (i[..., None] + 0.5) * gm.eu[:3] / (gm.eu[:3] @ gm.eu[:3])
                 + (j[..., None] + 0.5) * gm.ev[:3] / (gm.ev[:3] @ gm.ev[:3]))
            d = np.broadcast_to(lpos[:3], o.shape)
        else:
            a, s = face // 2, -1.0 if face & 1 else 1.0
            st = (np.stack([i, j], -1) + 0.5) * (2.0 / w) - 1.0
            d = _compose(a, np.full(i.shape, s), st[..., 0], st[..., 1])
            d = d / np.linalg.norm(d, axis=-1, keepdims=True)
            o = np.broadcast_to(lpos[:3], d.shape)
        w2i = vol.world_to_index()
        oi, di = affine(w2i, o), d @ w2i[:, :3].T
        t0, t1 = box_hit(oi, di, vol.dims)
        hit = (t0 < t1) & ((lpos[3] == 0) | (t1 > 0))
        start = t0[hit] if lpos[3] == 0 else np.maximum(t0[hit], 0.0)
        exit_T = _exit_transmittance(vol, T, rho, oi[hit], di[hit], start, t1[hit])  # (misses have t1 = inf)
        maps[face][hit] = maps[face][hit] * exit_T if multiply else exit_T


def _columns_pass(v, rho, a, sgn, lidx, gmap, gm, lpos, T_all, spacing):
    """A directional light's sweep: plane texels are rays `spacing` voxels apart that keep
    their place from slice to slice (sweep.cl: rays_directional, voxels_directional)."""
    i2w = v.index_to_world()
    ub, vb = plane_axes(a)
    nu, nv = int(v.dims[ub]), int(v.dims[vb])
    pw, ph = plane_texels(nu, spacing), plane_texels(nv, spacing)
    ks = slice_order(lpos.astype(np.float32), v, a, sgn)
    ti, tk = np.meshgrid(np.arange(pw), np.arange(ph))   # texels of the bordered plane
    uu, vv = np.meshgrid(np.arange(nu, dtype=float), np.arange(nv, dtype=float))
    depth = ext_prev = None
    for j, (k, carry, frac, seg) in enumerate(zip(ks, *column_steps(v, lidx, a, len(ks), spacing))):
        # frac as the kernel gets it (float32): a ray exactly on the half-voxel margin of a
        # face is in the box or not by its rounding, and then carries that in its depth
        frac = frac.astype(np.float32).astype(np.float64)
        p = _compose(a, np.full(uu.shape, float(k)), uu, vv)
        ip = p.astype(np.int64)
        plane_rho = rho[ip[..., 2], ip[..., 1], ip[..., 0]]           # (nv, nu)
        pu, pv = spacing * (ti - 1 + frac[0]), spacing * (tk - 1 + frac[1])
        inside = (pu >= -0.5) & (pv >= -0.5) & (pu <= nu - 0.5) & (pv <= nv - 0.5)
        ext = np.where(inside, shadow_extinction(v, bilinear(plane_rho, np.stack([pu, pv], -1))), 0.0)
        if j == 0:
            dprev, eprev = np.zeros(ext.shape), ext
        else:
            si, sk = ti - carry[0], tk - carry[1]
            src = (si >= 0) & (sk >= 0) & (si < pw) & (sk < ph)
            si, sk = np.clip(si, 0, pw - 1), np.clip(sk, 0, ph - 1)
            dprev = np.where(src, depth[sk, si], 0.0)
            eprev = np.where(src, ext_prev[sk, si], 0.0)
        depth, ext_prev = dprev + seg * 0.5 * (eprev + ext), ext
        d_vox = bilinear(depth, np.stack([uu / spacing + 1 - frac[0], vv / spacing + 1 - frac[1]], -1))
        T = np.exp(-d_vox) * gmap_read(gmap, gm, lpos, affine(i2w, p))
        T_all[ip[..., 2], ip[..., 1], ip[..., 0]] = T


def _point_pass(v, rho, a, sgn, lidx, gmap, gm, lpos, T_all, toward_eye: bool = False):
    """One pyramid of a point light's sweep: each voxel reads the bordered plane of the
    previous slice where its ray toward the light crosses it, clamped to that slice's window
    (its footprint and POINT_MARGIN texels around it; the first slice reads all of the
    plane before it) (point_sweep.cl: sweep_point_pyramids). toward_eye: the light is the
    eye, its rays seeing the eye extinction."""
    i2w = v.index_to_world()
    nu, nv = (int(v.dims[b]) for b in plane_axes(a))
    ks = slice_order(lpos.astype(np.float32), v, a, sgn)
    pu, pv = np.meshgrid(np.arange(-1, nu + 1, dtype=float), np.arange(-1, nv + 1, dtype=float))
    ring = np.ones(pu.shape, bool)
    ring[1:-1, 1:-1] = False

    def border(k):
        # optical depth on the bordered plane at coordinate k along a, from the
        # global buffer (planes interpolate depth: no bias from exp's convexity)
        T = gmap_read(gmap, gm, lpos, affine(i2w, _compose(a, np.full(pu.shape, float(k)), pu, pv)))
        return np.minimum(-np.log(np.maximum(T, 1e-37)), 88.0)

    prev = np.stack([border(ks[0] - 0.5 * sgn), np.zeros(pu.shape)], -1)
    uu, vv = pu[1:-1, 1:-1], pv[1:-1, 1:-1]
    f32 = np.float32
    lu, lv = (f32(lidx[b]) for b in plane_axes(a))
    window = (slice(None), slice(None))  # of the previous plane, in bordered texels
    for j, k in enumerate(ks):
        first = j == 0
        p = _compose(a, np.full(uu.shape, float(k)), uu, vv)
        ip = p.astype(np.int64)
        r = rho[ip[..., 2], ip[..., 1], ip[..., 0]]
        ext = eye_extinction(v, r) if toward_eye else shadow_extinction(v, r)
        back = 0.5 if first else 1.0
        d = p - lidx[:3]
        da = np.abs(d[..., a])
        at_light = (da <= back) | (first and -0.5 <= lidx[a] <= v.dims[a] - 0.5)  # a pyramid from inside the box
        with np.errstate(divide="ignore", invalid="ignore"):
            q = np.where(at_light[..., None], lidx[:3], lidx[:3] + d * ((da - back) / da)[..., None])
        seg = np.linalg.norm((p - q) @ i2w[:, :3].T, axis=-1)
        at = _in_plane(a, q) + 1.0 - [window[1].start or 0, window[0].start or 0]
        dprev = np.where(at_light, 0.0, bicubic(prev[window][..., 0], at))
        eprev = np.where(at_light | first, ext, bilinear(prev[window][..., 1], at))
        # this slice's window (as the kernel finds it, in float32), never empty
        reach = f32(np.abs(f32(k) - f32(lidx[a]))) + f32(POINT_MARGIN)
        (u0, u1), (w0, w1) = ((int(np.clip(np.ceil(c - reach), -1, n)) + 1, int(np.clip(np.floor(c + reach), -1, n)) + 1)
                              for c, n in ((lu, nu), (lv, nv)))
        window = (slice(w0, w1 + 1), slice(u0, u1 + 1))
        depth = dprev + seg * 0.5 * (eprev + ext)
        T = np.exp(-depth)
        prev = np.stack([np.where(ring, border(k), 0.0), np.zeros(pu.shape)], -1)
        prev[1:-1, 1:-1] = np.stack([depth, ext], -1)
        # the voxels of this pyramid: the sweep axis is their dominant axis from the light
        dd = np.abs(d)
        dom = np.where((dd[..., 0] >= dd[..., 1]) & (dd[..., 0] >= dd[..., 2]), 0,
                       np.where(dd[..., 1] >= dd[..., 2], 1, 2))
        mine = dom == a
        sel = ip[mine]
        T_all[sel[:, 2], sel[:, 1], sel[:, 0]] = T[mine]


def sweep_reference(packed: PackedScene, shade: bool = True, shadow_spacing: int = 1,
                    multiple_scattering=SINGLE, thick_voxels: bool = False) -> list[np.ndarray]:
    """Shaded grids, one (nz, ny, nx, 4) float64 per volume: radiance scattered toward the
    eye per unit extinction (rgb) and density (LightSweep.run with kernels/sweep.cl);
    shadow_spacing, multiple_scattering and thick_voxels (each light's transmittance
    eye_weighted_transmittance's) as RenderSettings'.
    shade=False (one light): the grids of transmittance toward it and density instead,
    (nz, ny, nx, 2), what the compositor shades per ray (RenderSettings.shading "ray")."""
    scene = packed.scene
    vols = scene.volumes
    eye = scene.camera.position
    rhos = [v.density_array().astype(np.float64) for v in vols]
    shaded = []
    for v, rho in zip(vols, rhos):
        s = np.zeros(rho.shape + (4,))
        s[..., :3] = v.material.albedo * packed.ambient[:3].astype(np.float64)
        s[..., 3] = rho
        shaded.append(s)
    occluders = [i for i, v in enumerate(vols) if v.material.occludes]
    swept = [i for i, v in enumerate(vols) if swept_by_lights(v)]
    use_global = len(swept) > 1 and bool(occluders)
    z = np.zeros(4)
    no_global = GlobalMap(z, z, z, np.array([1, 1, 1, 0]))
    for lpos, lpow in packed.lights.astype(np.float64):
        light_row = np.stack([lpos, lpow])
        gm = global_map(packed, lpos.astype(np.float32), occluders if use_global else [])
        gmap = np.ones(gm.size)

        def transmittance(vi, gmap, gm):
            v = vols[vi]
            T_all = np.zeros(rhos[vi].shape)
            lidx = light_in_index_space(lpos.astype(np.float32), v).astype(np.float64)
            if lidx[3] == 0:  # near a switch of axes, two sweeps blended (sweep.py, directional_sweeps)
                for (a, sgn), w in directional_sweeps(lpos.astype(np.float32), v):
                    T = np.zeros(rhos[vi].shape)
                    _columns_pass(v, rhos[vi], a, sgn, lidx, gmap, gm, lpos, T, shadow_spacing)
                    T_all += w * T
                return T_all
            for a, sgn in sweep_passes(lpos.astype(np.float32), v):
                _point_pass(v, rhos[vi], a, sgn, lidx, gmap, gm, lpos, T_all)
            return T_all

        lit = []  # (volume, its transmittance toward the light)
        for group in (sweep_groups(packed, lpos.astype(np.float32), swept) if use_global else [[i] for i in swept]):
            if len(group) == 1:
                vi, = group
                lit.append((vi, transmittance(vi, gmap, gm)))
                if use_global and vols[vi].material.occludes:
                    _writeback(vols[vi], lit[-1][1], rhos[vi], gmap, gm, lpos)
                continue
            # interpenetrating boxes (sweep.cl: sweep_partner): each swept alone, then each
            # voxel times the others' transmittance on its light ray and the global buffer's
            own = {vi: transmittance(vi, np.ones(1), no_global) for vi in group}
            for vi in group:
                x = affine(vols[vi].index_to_world(), _voxel_points(rhos[vi].shape))
                T = own[vi] * gmap_read(gmap, gm, lpos, x)
                for ci in group:
                    if ci != vi and vols[ci].material.occludes:
                        T = T * _partner_transmittance(vols[ci], own[ci], rhos[ci], lpos, x)
                lit.append((vi, T))
            for vi in group:
                if vols[vi].material.occludes:
                    _writeback(vols[vi], own[vi], rhos[vi], gmap, gm, lpos, multiply=True)
        for vi, T_all in lit:
            v, rho = vols[vi], rhos[vi]
            p = _voxel_points(rho.shape)
            x = affine(v.index_to_world(), p)
            to_eye = eye - x
            to_eye /= np.linalg.norm(to_eye, axis=-1, keepdims=True)
            T = eye_weighted_transmittance(v, T_all, rho, to_eye) if thick_voxels else T_all
            if not shade:  # (sweep.cl: sweep_eye_weighted)
                shaded[vi] = np.stack([T, rho], -1)
                continue
            # the shading pass over the grid (sweep.cl: shade_grid)
            grad = (density_gradient(v, lambda q: sample_grid(rho, q), p) if (v.material.Kd > 0 or v.material.Ks > 0)
                    else np.zeros_like(p))
            shaded[vi][..., :3] += shade_light(v, np.ones_like(rho), x, to_eye, light_row, T, grad,
                                               multiple_scattering, v.material.sigma_t * rho)
    return shaded


def _voxel_points(shape) -> np.ndarray:
    """(nz, ny, nx, 3) continuous index points (x, y, z) of a grid's voxel centres."""
    return np.moveaxis(np.indices(shape)[::-1], 0, -1).astype(float)


def _partner_transmittance(c, own: np.ndarray, rho: np.ndarray, lpos: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Volume c's own transmittance on the light rays through world points x (..., 3): 1
    where the ray meets c only beyond x, at x inside c, at c's exit past it (sweep.cl:
    sweep_partner)."""
    w2i = c.world_to_index()
    xi = affine(w2i, x).reshape(-1, 3)
    if lpos[3] == 0:
        o, d, tx, t_start = xi, np.broadcast_to(lpos[:3] @ w2i[:, :3].T, xi.shape), 0.0, -np.inf
    else:
        o = np.broadcast_to(affine(w2i, lpos[:3]), xi.shape)
        d, tx, t_start = xi - o, 1.0, 0.0
    t0, t1 = box_hit(o, d, c.dims)
    crossed = np.maximum(t0, t_start) < np.minimum(t1, tx)
    beyond = crossed & (t1 < tx)
    T = np.where(crossed, sample_grid(own, xi), 1.0)
    T[beyond] = _exit_transmittance(c, own, rho, o[beyond], d[beyond], np.maximum(t0[beyond], t_start), t1[beyond])
    return T.reshape(x.shape[:-1])


# ---------------------------------------------------------------- eye rays


def _ray_span(vols, o, d, step):
    t0 = np.full(d.shape[0], np.inf)
    t1 = np.zeros(d.shape[0])
    h = np.full(d.shape[0], np.inf)
    for v in vols:
        w2i = v.world_to_index()
        a, b = box_hit(affine(w2i, o), d @ w2i[:, :3].T, v.dims)
        a = np.maximum(a, 0.0)
        hit = a < b
        t0 = np.where(hit, np.minimum(t0, a), t0)
        t1 = np.where(hit, np.maximum(t1, b), t1)
        h = np.where(hit, np.minimum(h, v.voxel_size.min()), h)
    hit = t0 < t1
    with np.errstate(invalid="ignore"):
        n = np.where(hit, step_count((t1 - t0) / (step * h)), 0).astype(np.int64)
    dt = np.where(hit, (t1 - t0) / np.maximum(n, 1), 0.0)
    return np.where(hit, t0, 0.0), dt, n


def march(vols, o, d, step, min_t, background, sample):
    """Front-to-back integration along rays (march.h / composite.cl / raytrace.cl).
    sample(x (m, 3) world points, d (m, 3) their rays' directions) ->
    (source per world unit (m, 3), extinction (m,))."""
    t0, dt, n = _ray_span(vols, o, d, step)
    L = np.zeros(d.shape)
    T = np.ones(d.shape[0])
    for s in range(int(n.max(initial=0))):
        live = (s < n) & (T > min_t)
        if not live.any():
            break
        x = o + d[live] * (t0[live] + (s + 0.5) * dt[live])[:, None]
        src, ext = sample(x, d[live])
        tau = ext * dt[live]
        L[live] += (T[live] * dt[live] * segment_weight(tau))[:, None] * src
        T[live] *= np.exp(-tau)
    return np.concatenate([L + T[:, None] * background[:3], (1 - T)[:, None]], 1)


def occupancy_reference(vol) -> np.ndarray:
    """(nbz, nby, nbx) bool (Compositor.occupancy): a brick is occupied when any voxel of
    it grown by one voxel on every side has density > 0."""
    rho = vol.density_array()
    nb = -(-vol.dims // OCC_BRICK)
    occ = np.zeros(nb[::-1], bool)
    for bz, by, bx in np.ndindex(*occ.shape):
        lo = np.maximum(np.array([bz, by, bx]) * OCC_BRICK - 1, 0)
        occ[bz, by, bx] = (rho[lo[0]:(bz + 1) * OCC_BRICK + 1, lo[1]:(by + 1) * OCC_BRICK + 1,
                               lo[2]:(bx + 1) * OCC_BRICK + 1] > 0).any()
    return occ


def composite_slices_reference(packed: PackedScene, settings: RenderSettings, plan: SlicePlan,
                               grids: list[np.ndarray], ray_shaded: bool = False) -> np.ndarray:
    """(height, width, 4) premultiplied RGBA by shear-warp (composite_plane, warp_slices):
    every intermediate pixel's ray sampled (by the volume's filter_type) where it crosses each
    plane. grids: sweep_reference's, shaded, or with ray_shaded transmittance and density
    (the light scattered once per ray, composite_ray_light)."""
    vol, grid = packed.scene.volumes[0], grids[0]
    w, h = plan.size
    k, i = np.mgrid[0:h, 0:w].astype(np.float64)
    u0, du, v0, dv = plan.texel
    eu, ev, ea = plan.eye
    a, ub, vb = plan.axis, plan.ub, plan.vb
    # the ray of pixel (i, k), index space: from the eye through its base-plane point
    r = np.zeros((h, w, 3))
    r[..., ub], r[..., vb], r[..., a] = u0 + i * du - eu, v0 + k * dv - ev, plan.base - ea
    hstep = vol.dims[a] / len(plan.positions)
    world = r @ vol.index_to_world()[:, :3].T
    ds = np.linalg.norm(world, axis=-1) * hstep / abs(plan.base - ea)
    L, T = np.zeros((h, w, 3)), np.ones((h, w))
    m = vol.material
    channels = channels_of(vol, "grid")
    if ray_shaded:
        (lpos, lpow), = packed.lights.astype(np.float64)
        to_eye = -world / np.linalg.norm(world, axis=-1, keepdims=True)
        mu = (to_eye * lpos[:3]).sum(-1)
        light = m.albedo * lpow[:3]
        ambient = m.albedo * packed.ambient[:3].astype(np.float64)
    for pos in plan.positions:
        p = np.array([0.0, 0.0, 0.0]) + r * ((pos - ea) / (plan.base - ea))
        p[..., ub] += eu
        p[..., vb] += ev
        p[..., a] = pos
        ins = inside_box(p, vol.dims) & (T > settings.min_transmittance)  # as the ray march stops
        g = sample_grid(grid, p, vol.filter_type)
        rho = np.where(ins, g[..., -1], 0.0)
        scattered = (ambient + light * settings.multiple_scattering.scattered(m.phase, mu, g[..., 0],
                                                                              m.sigma_t * g[..., 1],
                                                                              tabulated=False)[..., None]
                     if ray_shaded else g[..., :3])
        src = rho[..., None] * m.sigma_t * scattered
        src[ins] += emitted(vol, channels, p[ins])
        tau = eye_extinction(vol, rho) * ds
        L += (T * ds * segment_weight(tau))[..., None] * src
        T = T * np.exp(-tau)
    cam = packed.scene.camera
    o, d = cam.rays(*all_pixels(cam.width, cam.height).astype(np.float64).T)
    di = d @ vol.world_to_index()[:, :3].T
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (plan.base - ea) / di[:, a]
    hit = np.isfinite(t) & (t > 0)
    t = np.where(hit, t, 0.0)
    uv = np.stack([(eu + t * di[:, ub] - u0) / du, (ev + t * di[:, vb] - v0) / dv], -1)
    c = bilinear(np.concatenate([L, T[..., None]], -1), uv)
    c[~hit] = [0, 0, 0, 1]
    bg = packed.background[:3].astype(np.float64)
    out = np.concatenate([c[:, :3] + c[:, 3:] * bg, 1 - c[:, 3:]], -1)
    return out.reshape(cam.height, cam.width, 4)


def composite_reference(packed: PackedScene, settings: RenderSettings, plan: SlicePlan | None,
                        shaded: list[np.ndarray], ray_shaded: bool = False) -> np.ndarray:
    """(height, width, 4) premultiplied RGBA from sweep_reference's grids (Compositor.prepare),
    by slices along `plan` (composite_plan) or by rays (None); `ray_shaded` as
    composite_slices_reference's."""
    if plan is not None:
        out = composite_slices_reference(packed, settings, plan, shaded, ray_shaded)
        if plan.blend is None:
            return out
        other, weight = plan.blend  # near an axis switch, both axes' (Compositor.prepare, blended)
        return (1 - weight) * out + weight * composite_slices_reference(packed, settings, other, shaded, ray_shaded)
    scene = packed.scene
    cam = scene.camera
    W, H = cam.width, cam.height
    w, h = composite_resolution(packed, settings)
    px = all_pixels(w, h).astype(np.float64) * [W / w, H / h]
    o, d = cam.rays(px[:, 0], px[:, 1])

    channels = [channels_of(v, "grid") for v in scene.volumes]

    def sample(x, _d):
        acc = np.zeros((len(x), 4))
        for v, s, ch in zip(scene.volumes, shaded, channels):
            p = affine(v.world_to_index(), x)
            ins = inside_box(p, v.dims)
            g = sample_grid(s, p[ins], v.filter_type)
            rho = g[:, 3:]
            acc[ins, :3] += rho * v.material.sigma_t * g[:, :3] + emitted(v, ch, p[ins])
            acc[ins, 3] += eye_extinction(v, rho[:, 0])
        return acc[:, :3], acc[:, 3]

    small = march(scene.volumes, o, d, settings.step, settings.min_transmittance,
                  packed.background.astype(np.float64), sample).reshape(h, w, 4)
    if (w, h) == (W, H):
        return small
    uv = all_pixels(W, H).astype(np.float64) * [w / W, h / H] - 0.5
    return bilinear(small, uv).reshape(H, W, 4)


def zbuffer_reference(packed: PackedScene, settings: RenderSettings) -> np.ndarray:
    plan = composite_plan(packed, settings)
    ray_shaded = ray_shading(packed, settings, plan)
    return composite_reference(packed, settings, plan, sweep_reference(packed, shade=not ray_shaded,
                                                                       shadow_spacing=settings.shadow_spacing,
                                                                       multiple_scattering=settings.multiple_scattering,
                                                                       thick_voxels=settings.thick_voxels),
                               ray_shaded)


def shadow_transmittance(vols, densities, x: np.ndarray, lpos: np.ndarray, shadow_step: float) -> np.ndarray:
    """Transmittance from world points x toward the light (raytrace.cl: shadow_rays);
    densities: per volume, its density_of."""
    if lpos[3] == 0:
        d = np.broadcast_to(-lpos[:3], x.shape)
        tmax = np.full(len(x), np.inf)
    else:
        r = lpos[:3] - x
        tmax = np.linalg.norm(r, axis=-1)
        d = r / tmax[:, None]
    tau = np.zeros(len(x))
    for v, density in zip(vols, densities):
        if not v.material.occludes:
            continue
        w2i = v.world_to_index()
        o, di = affine(w2i, x), d @ w2i[:, :3].T
        a, b = box_hit(o, di, v.dims)
        a, b = np.maximum(a, 0.0), np.minimum(b, tmax)
        hit = a < b
        span = np.zeros(len(x))
        span[hit] = b[hit] - a[hit]  # misses may span infinities
        n = np.where(hit, step_count(span / (shadow_step * v.voxel_size.min())), 0).astype(np.int64)
        dt = span / np.maximum(n, 1)
        for s in range(int(n.max(initial=0))):
            on = s < n
            pts = o[on] + di[on] * (a[on] + (s + 0.5) * dt[on])[:, None]
            tau[on] += shadow_extinction(v, density(pts)) * dt[on]
    return np.exp(-tau)


def raytrace_reference(packed: PackedScene, settings: RenderSettings,
                       pixels: np.ndarray | None = None) -> np.ndarray:
    """(n, 4) or (height, width, 4) premultiplied RGBA by brute-force shadow rays."""
    scene = packed.scene
    cam = scene.camera
    px = all_pixels(cam.width, cam.height) if pixels is None else pixels
    px = np.asarray(px, np.float64)
    o, d = cam.rays(px[:, 0], px[:, 1])
    vols = scene.volumes
    densities = [density_of(v, settings.raytrace_density) for v in vols]
    channels = [channels_of(v, settings.raytrace_density) for v in vols]
    lights = packed.lights.astype(np.float64)

    def sample(x, dl):
        to_eye = -dl
        src, ext = np.zeros((len(x), 3)), np.zeros(len(x))
        here = []
        for v, density, ch in zip(vols, densities, channels):
            p = affine(v.world_to_index(), x)
            ins = inside_box(p, v.dims)
            r = np.zeros(len(x))
            r[ins] = density(p[ins])
            ext += eye_extinction(v, r)
            src += shade_base(v, r, packed.ambient.astype(np.float64))
            src[ins] += emitted(v, ch, p[ins])
            grad = np.zeros_like(p)
            if v.material.Kd > 0 or v.material.Ks > 0:
                grad[ins] = density_gradient(v, density, p[ins])
            here.append((v, r, grad))
        for lrow in lights:  # one shadow ray per light, shared by overlapping volumes
            Tl = shadow_transmittance(vols, densities, x, lrow[0], settings.shadow_step)
            for v, r, grad in here:
                src += shade_light(v, v.material.sigma_t * r, x, to_eye, lrow, Tl, grad, settings.multiple_scattering)
        return src, ext

    out = march(vols, o, d, settings.step, settings.min_transmittance,
                packed.background.astype(np.float64), sample)
    return out.reshape(cam.height, cam.width, 4) if pixels is None else out



def eye_transmittance_reference(vol, eye: np.ndarray) -> np.ndarray:
    """Twin of LightSweep.eye_transmittance for one absorbing volume: its voxels'
    transmittance toward the eye at `eye` (3,) through its own density (eye extinction), by
    the point sweep with the eye as its light. (nz, ny, nx) float64."""
    rho = vol.density_array().astype(np.float64)
    lpos = np.array([*eye, 1.0], np.float32)
    lidx = light_in_index_space(lpos, vol).astype(np.float64)
    z = np.zeros(4)
    T = np.zeros(rho.shape)
    for a, sgn in sweep_passes(lpos, vol):
        _point_pass(vol, rho, a, sgn, lidx, np.ones(1), GlobalMap(z, z, z, np.array([1, 1, 1, 0])),
                    lpos.astype(np.float64), T, toward_eye=True)
    return T


def eye_seen(vols, grids, o: np.ndarray, d: np.ndarray, t: np.ndarray, far_T: np.ndarray) -> np.ndarray:
    """Twin of kernels/segments.h's eye_seen8: the transmittance from the eye o (3,) to the
    points at distances t (n, k) along unit directions d (n, 3): the product over the
    absorbing volumes `vols` of their grids (eye_transmittance_reference) read where the ray
    is in the box, at its exit beyond, 1 before; far_T (n,) beyond the last box's exit."""
    T, far = np.ones(t.shape), np.full(len(d), -np.inf)
    for v, g in zip(vols, grids):
        w2i = v.world_to_index()
        oi, di = affine(w2i, o), d @ w2i[:, :3].T
        t0, t1 = box_hit(oi[None], di, v.dims)
        hit = t0 < t1
        far = np.where(hit, np.maximum(far, t1), far)
        inside = (t > t0[:, None]) & hit[:, None]
        tt = np.minimum(t, t1[:, None])
        T = T * np.where(inside, sample_grid(g, oi + tt[..., None] * di[:, None, :]), 1.0)
    return np.where(t >= far[:, None], far_T[:, None], T)


GLOW_NODES = 6  # kernels/segments.h, GLOW_NODES: a glow's Gauss-Legendre nodes along a ray


def segment_line_integrals(rec: np.ndarray, o: np.ndarray, d: np.ndarray, seen=None) -> np.ndarray:
    """Twin of kernels/segments.h's segment_span8 and segment_line_integral8: record rec's
    (RECORD,) profile integrated along rays from the eye o (3,) along unit directions d
    (n, 3), over the span of its support in front of the eye, by Gauss-Legendre (on 8 nodes
    in tau for a core, on GLOW_NODES in v of tau = tau* + b sinh(v) for a glow), each node's value times
    seen(distances from the eye (n, 8)) where given (eye_seen). (n,) float64."""
    from .segments import profile
    r = np.asarray(rec, np.float64)
    e, length = r[4:7], r[3]
    rs = r[12] if r[9] > 0 else r[7]
    m = r[0:3] + 0.5 * length * e - o
    tm = d @ m
    q = tm[:, None] * d - m
    pe, de = q @ e, d @ e
    a = np.maximum(1.0 - de * de, 0.0)
    b = (q * d).sum(1) - pe * de
    c = (q * q).sum(1) - pe * pe
    disc = b * b - a * (c - rs * rs)
    sq = np.sqrt(np.maximum(disc, 0.0))
    oblique = a > 1e-9
    with np.errstate(divide="ignore", invalid="ignore"):
        lo = np.where(oblique, (-b - sq) / np.maximum(a, 1e-12), -np.inf)
        hi = np.where(oblique, np.where(disc <= 0, -np.inf, (-b + sq) / np.maximum(a, 1e-12)),
                      np.where(c > rs * rs, -np.inf, np.inf))
        inv = 1.0 / np.where(np.abs(de) < 1e-30, 1e-30, de)
    u0, u1 = (-(0.5 * length + rs) - pe) * inv, (0.5 * length + rs - pe) * inv
    tau0 = np.maximum(np.maximum(lo, np.minimum(u0, u1)), -tm)
    tau1 = np.minimum(hi, np.maximum(u0, u1))
    hit = tau0 < tau1
    tau0, tau1 = np.where(hit, tau0, 0.0), np.where(hit, tau1, 0.0)
    x, w = np.polynomial.legendre.leggauss(GLOW_NODES if r[9] > 0 else 8)
    if r[9] > 0:
        aa = np.maximum(a, 1e-12)
        mid = np.clip(-b / aa, tau0, tau1)
        bb = np.sqrt((np.maximum(c - b * b / aa, 0.0) + r[11]) / aa)
        v0, v1 = np.arcsinh((tau0 - mid) / bb), np.arcsinh((tau1 - mid) / bb)
        v = 0.5 * (v0 + v1)[:, None] + 0.5 * (v1 - v0)[:, None] * x
        tau = mid[:, None] + bb[:, None] * np.sinh(v)
        jac = 0.5 * (v1 - v0)[:, None] * bb[:, None] * np.cosh(v) * w
    else:
        tau = 0.5 * (tau0 + tau1)[:, None] + 0.5 * (tau1 - tau0)[:, None] * x
        jac = 0.5 * (tau1 - tau0)[:, None] * w
    p = q[:, None, :] + 0.5 * length * e + tau[..., None] * d[:, None, :]   # (n, 8, 3) from the start
    f = profile(r[None], p[..., None, :])[..., 0]
    if seen is not None:
        f = f * seen(tm[:, None] + tau)
    return np.where(hit, (f * jac).sum(1), 0.0)


def segment_image_reference(scene, settings: RenderSettings | None = None) -> np.ndarray:
    """Twin of Renderer.render's zbuffer with bolts drawn into the image (render/segments.py,
    SegmentImage; kernels/segments.cl, segments_image): the other volumes composited without
    them (zbuffer_reference, `settings`) where there are others; then every bolt's record at
    every pixel (no tiles), the glows on glow_grid at glow_scale, added bilinearly, each
    node dimmed by eye_seen with the absorbing volumes' eye_transmittance_reference and the
    composited 1 - alpha beyond them. (height, width, 4) float64."""
    import dataclasses
    from .gpu_scene import pack_scene
    from .segments import glow_grid, glow_scale, image_records, is_bolt
    cam = scene.camera
    bolts = [v for v in scene.volumes if is_bolt(v)]
    rest = [v for v in scene.volumes if not is_bolt(v)]
    rec = image_records(bolts).astype(np.float64)
    glow = rec[:, 9] > 0
    scale = glow_scale(rec, cam)
    raster = cam.raster().astype(np.float64)
    o = raster[0, :3]
    if rest:
        under = zbuffer_reference(pack_scene(dataclasses.replace(scene, volumes=rest)), settings or RenderSettings())
        absorbing = [v for v in rest if medium.absorbs(v)]
        grids = [eye_transmittance_reference(v, cam.position) for v in absorbing]

    def draw(records, k):
        # k: the glows' image (glow_grid) at that scale, None: the camera's
        w, h = (cam.width, cam.height) if k is None else glow_grid(cam, k)
        px = all_pixels(w, h).astype(np.float64)
        if k is not None:
            px = k * (px - 1.0)   # the camera's pixel coordinates of its centres
        d = raster[1, :3] + px[:, :1] * raster[2, :3] + px[:, 1:] * raster[3, :3]
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        seen = None
        if rest:
            far_T = 1.0 - bilinear(under[..., 3], px - 0.5)
            seen = lambda t: eye_seen(absorbing, grids, o, d, t, far_T)
        out = np.zeros((len(px), 3))
        for r in records:
            out += segment_line_integrals(r, o, d, seen)[:, None] * r[13:16]
        return out.reshape(h, w, 3)

    out = np.zeros((cam.height, cam.width, 4))
    if rest:
        out += under
    else:
        out[..., :3] = scene.background
    out[..., :3] += draw(rec[~glow], None)
    if glow.any():
        coarse = draw(rec[glow], scale)
        uv = all_pixels(cam.width, cam.height).astype(np.float64) / scale + 0.5
        out[..., :3] += bilinear(coarse, uv).reshape(cam.height, cam.width, 3)
    return out
