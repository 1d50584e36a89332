"""Mitsuba 3 as an independent reference: a skyfire Scene of voxel grids under directional
lights rendered by Mitsuba's volumetric path tracer, one ray through each pixel centre.

``volpath`` with ``max_depth = 2`` is single scattering (what skyfire renders); ``-1`` is
full multiple scattering (what real clouds do, and what the multiple-scattering octaves
approximate: render/multiscatter.py). Conventions that match skyfire's (docs/multiscatter.md):
a grid's texel i of n at (i + 0.5) / n of its box, as skyfire's cell centres; the medium
bounded by six rectangles (a ``cube``'s triangles are not watertight); rays built from
skyfire's own camera, so no sensor convention enters.

Needs the ``reference`` extra (``pip install -e '.[reference]'``: mitsuba==3.9.1), which
skyfire's default tests never need (the bench and tests marked mitsuba use it), and a
vectorised variant (rays of our own through ``integrator.sample``): ``llvm_ad_rgb``, which on
Debian needs ``apt-get install libllvm19`` (with the default libLLVM 15 every render aborts;
DRJIT_LIBLLVM_PATH is set to that library when it is unset and the library is there), or
``cuda_ad_rgb``. The scalar variant would trace one ray at a time from Python: too slow.
"""
from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

import numpy as np

LIBLLVM = ("/usr/lib/x86_64-linux-gnu/libLLVM-19.so", "/usr/lib/x86_64-linux-gnu/libLLVM.so.19.1")
VARIANTS = ("cuda_ad_rgb", "llvm_ad_rgb")  # vectorised variants (own rays through integrator.sample)
PASS_RAYS = 1 << 20  # rays per pass: a pass's path states fit memory on a small machine


def mitsuba():
    """The mitsuba module set to a vectorised RGB variant (CUDA where there is a GPU, else
    LLVM). Raises ModuleNotFoundError (install hint) or RuntimeError (no variant works)."""
    if "DRJIT_LIBLLVM_PATH" not in os.environ:
        found = [p for p in LIBLLVM if os.path.exists(p)]
        if found:
            os.environ["DRJIT_LIBLLVM_PATH"] = found[0]
    try:
        import mitsuba as mi
    except ModuleNotFoundError as e:
        raise ModuleNotFoundError("the Mitsuba 3 reference needs the reference extra: `pip install -e '.[reference]'` "
                                  "(mitsuba==3.9.1; for its "
                                  "llvm_ad_rgb variant on Debian `apt-get install libllvm19`)", name="mitsuba") from e
    if mi.variant() in VARIANTS:
        return mi
    problems = []
    for variant in VARIANTS:
        try:
            mi.set_variant(variant)
            return mi
        except Exception as e:  # noqa: BLE001 (drjit raises plain exceptions for a missing backend)
            problems.append(f"{variant}: {e}")
    raise RuntimeError("no vectorised Mitsuba variant works here (" + "; ".join(problems) + "); for llvm_ad_rgb "
                       "install Debian's libllvm19 and set DRJIT_LIBLLVM_PATH to its libLLVM-19.so")


def _phase(phase) -> dict:
    """A skyfire Phase as a Mitsuba phase: its lobes blended pairwise (``blendphase``
    weighs its second phase by ``weight``)."""
    names = {"isotropic": lambda l: {"type": "isotropic"}, "hg": lambda l: {"type": "hg", "g": l.g},
             "rayleigh": lambda l: {"type": "rayleigh"}}
    lobes, weights = phase.lobes, phase.weights
    for l in lobes:
        if l.type not in names:
            raise ValueError(f"Mitsuba has no {l.type!r} phase function (it has {', '.join(names)})")
    out, total = names[lobes[0].type](lobes[0]), weights[0]
    for l, w in zip(lobes[1:], weights[1:]):
        total += w
        out = {"type": "blendphase", "weight": float(w / total), "phase1": out, "phase2": names[l.type](l)}
    return out


# each face of the unit cube: (in-plane axes e1, e2 with e1 x e2 the outward normal, its centre)
_FACES = [((2, 1), (0.0, 0.5, 0.5)), ((1, 2), (1.0, 0.5, 0.5)), ((0, 2), (0.5, 0.0, 0.5)),
          ((2, 0), (0.5, 1.0, 0.5)), ((1, 0), (0.5, 0.5, 0.0)), ((0, 1), (0.5, 0.5, 1.0))]


def _box_matrix(vol) -> np.ndarray:
    """(4, 4): the unit cube to the volume's (rotated) world box."""
    size = vol.bbox_max - vol.bbox_min
    m = np.eye(4)
    m[:3, :3] = vol.rotation * size
    m[:3, 3] = vol.rotation @ (vol.bbox_min - vol.center) + vol.center
    return m


def scene_dict(scene, max_depth: int) -> dict:
    """The Mitsuba scene of a skyfire Scene: each volume a heterogeneous medium (its
    density grid times sigma_t, its albedo and phase) inside six null rectangles; each
    directional light a ``directional`` emitter. Only what Mitsuba's media can do: no
    emission, no attenuation curve, no surface terms, no ambient, no point lights."""
    from skyfire.render import DirectionalLight
    mi = mitsuba()
    out = {"type": "scene", "integrator": {"type": "volpath", "max_depth": max_depth, "rr_depth": 1 << 20 if
                                           max_depth > 0 else 10}}
    for i, light in enumerate(scene.lights):
        if not isinstance(light, DirectionalLight):
            raise ValueError(f"the Mitsuba reference takes directional lights only, got {light.type!r}")
        out[f"light{i}"] = {"type": "directional", "direction": light.direction.tolist(),
                            "irradiance": {"type": "rgb", "value": light.irradiance.tolist()}}
    for i, vol in enumerate(scene.volumes):
        m = vol.material
        if m.emission.emits or m.Kd > 0 or m.Ks > 0 or m.blend != "over" or \
                (m.attenuation.scale, m.attenuation.exponent) != (1.0, 1.0):
            raise ValueError(f"{vol.name}: the Mitsuba reference takes scattering media only (no emission, surface "
                             "terms, 'add' blend or attenuation curve)")
        box = _box_matrix(vol)
        grid = np.ascontiguousarray(vol.density_array()[..., None], np.float32)
        out[f"medium{i}"] = {"type": "heterogeneous", "scale": float(m.sigma_t),
                             "sigma_t": {"type": "gridvolume", "data": mi.TensorXf(grid),
                                         "to_world": mi.ScalarTransform4f(box.tolist())},
                             "albedo": {"type": "constvolume", "value": {"type": "rgb", "value": m.albedo.tolist()}},
                             "phase": _phase(m.phase)}
        for f, ((a, b), centre) in enumerate(_FACES):
            face = np.zeros((4, 4))
            face[:3, 0], face[:3, 1] = 0.5 * np.eye(3)[a], 0.5 * np.eye(3)[b]
            face[:3, 2] = np.cross(np.eye(3)[a], np.eye(3)[b])
            face[:3, 3], face[3, 3] = centre, 1.0
            out[f"box{i}_{f}"] = {"type": "rectangle", "to_world": mi.ScalarTransform4f((box @ face).tolist()),
                                  "bsdf": {"type": "null"}, "interior": {"type": "ref", "id": f"medium{i}"}}
    return out


def render(scene, pixels: np.ndarray, max_depth: int, spp: int, passes: int = 8,
           seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Radiance along the rays of scene's camera through `pixels` ((n, 2) continuous pixel
    coordinates, as Renderer.render's): (mean (n, 3), standard error of that mean (n, 3)),
    from `passes` independent passes of spp / passes samples a pixel (their spread is the
    noise)."""
    mi = mitsuba()
    import drjit as dr
    px = np.asarray(pixels, np.float64)
    o, d = scene.camera.rays(px[:, 0], px[:, 1])
    mscene = mi.load_dict(scene_dict(scene, max_depth))
    integrator = mscene.integrator()
    per_pass = max(1, spp // passes)
    chunk = max(1, min(per_pass, PASS_RAYS // len(px)))  # samples a pixel per launch
    means = []
    for p in range(passes):
        total, done = np.zeros((len(px), 3)), 0
        while done < per_pass:
            k = min(chunk, per_pass - done)
            dirs = np.repeat(d, k, axis=0)
            sampler = mi.load_dict({"type": "independent"})
            sampler.seed(seed * 100003 + p * 1009 + done, len(dirs))
            ray = mi.RayDifferential3f(mi.Point3f(*(np.full(len(dirs), c, np.float32) for c in o)),
                                       mi.Vector3f(*(dirs[:, c].astype(np.float32) for c in range(3))))
            spec, _, _ = integrator.sample(mscene, sampler, ray, None, True)
            dr.eval(spec)
            rgb = np.stack([np.asarray(spec[c]) for c in range(3)], -1).reshape(len(px), k, 3)
            total += rgb.sum(1)
            done += k
        means.append(total / per_pass)
    means = np.array(means)
    return means.mean(0), means.std(0, ddof=1) / np.sqrt(passes)


def noise_rrms(mean: np.ndarray, error: np.ndarray) -> float:
    """The reference's own relative RMS noise (as skyfire.render.metrics.relative_rms
    measures errors): RMS of the per-pixel standard errors over the RMS radiance."""
    return float(np.sqrt((error ** 2).mean()) / np.sqrt((mean ** 2).mean()))


def scene_key(scene, max_depth: int, spp: int, passes: int, seed: int) -> str:
    """A hash of everything a reference depends on but its pixels: grids, boxes, materials,
    lights, camera, the sampling and Mitsuba's version (the file name of its cached result,
    which keeps its pixels)."""
    mi = mitsuba()  # its version is part of the key
    h = hashlib.sha256()
    cam = scene.camera
    h.update(json.dumps({"max_depth": max_depth, "spp": spp, "passes": passes, "seed": seed,
                         "mitsuba": mi.__version__, "camera": [cam.position.tolist(), cam.look_at.tolist(),
                                                               cam.up.tolist(), cam.fov_y, cam.width, cam.height],
                         "lights": [[l.direction.tolist(), l.irradiance.tolist()] for l in scene.lights]}).encode())
    for v in scene.volumes:
        m = v.material
        h.update(json.dumps([v.bbox_min.tolist(), v.bbox_max.tolist(), v.rotation.tolist(), float(m.sigma_t),
                             m.albedo.tolist(), [(l.type, l.g) for l in m.phase.lobes],
                             m.phase.weights.tolist()]).encode())
        h.update(np.ascontiguousarray(v.density_array(), np.float32).tobytes())
    return h.hexdigest()[:16]


def cached_render(folder: Path, name: str, scene, pixels, max_depth: int, spp: int, passes: int = 8,
                  seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray, float, bool]:
    """render(), kept with its pixels in folder/name-<key>.npz (scene_key): a reference
    costs minutes, and the same scene and sampling give the same file. `pixels`: (n, 2)
    pixel coordinates, or a function of nothing returning them, called only when the
    reference is made (pixels chosen from a render would otherwise tie the file to every
    float of that render). Returns (pixels, mean, error, seconds it took to render, whether
    it came from the cache)."""
    import time
    folder = Path(folder)
    path = folder / f"{name}-{scene_key(scene, max_depth, spp, passes, seed)}.npz"
    if path.exists():
        with np.load(path) as f:
            return f["pixels"], f["mean"], f["error"], float(f["seconds"]), True
    px = np.asarray(pixels() if callable(pixels) else pixels, np.float32)
    t = time.perf_counter()
    mean, error = render(scene, px, max_depth, spp, passes, seed)
    seconds = time.perf_counter() - t
    folder.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp.npz")
    np.savez(tmp, pixels=px, mean=mean, error=error, seconds=seconds)
    tmp.replace(path)  # never a half-written reference under the final name
    return px, mean, error, seconds, False
