"""``skyfire bench``: speed against accuracy, measured side by side in one run.

``skyfire bench core`` renders a cloud-like 256^3 grid lit by one sun at 500x424 and
1600x1200 with the paper's method (``zbuffer``) and prints the time of each stage, the
time of the brute-force reference (``raytrace``) at matched sampling, their ratio, and the
relative RMS error of ``zbuffer`` against a converged ``raytrace``; then it charts time
against error over the settings that trade one for the other (PNG and JSON in --out).

The reference at matched sampling traces whole frames (its rays run 8 neighbours to a
work-item and share caches with the next, so the per-ray cost of a sparse subset of rays
overstates a frame). The converged reference traces a regular lattice of pixels, where
errors are measured and ``zbuffer``'s image is read at the same centres. The machine's
speed drifts over minutes (docs/pocl-notes.md, section 5), so the two sizes' zbuffer frames
take turns, and each raytrace frame's speed-up is taken against zbuffer frames timed just
before and after it.

``skyfire bench cloud`` does the same for the paper's cloud row (configs/cumulus.toml:
75,290 particles), with the particle generation timed apart and the splat in "upload".
Its reference is raytrace of the particles themselves (``raytrace_density = "exact"``:
what the paper's ray tracer rendered, and the error of the whole method, texture build
included); raytrace of the grid they are splatted into is timed and compared beside it.

``skyfire bench lightning`` does the same for its lightning row (configs/lightning.toml: a
bolt of 283 segments alone), ``skyfire bench storm`` for a bolt lighting a cumulus
(configs/storm.toml: the cloud's point lights swept every frame); their references are
raytrace of the segments themselves beside raytrace of the grid they are drawn into.

``skyfire bench explosion`` does the same for the paper's explosion row
(configs/explosion.toml: 13,896 particles carrying temperature and soot; zbuffer with the
config's [render] settings, the other benches with the defaults), and times an
animated detonation as ``skyfire render`` makes it (configs/explosion_anim.toml at
1600x1200: every frame's particles generated and splatted anew, each frame's EXR written
in a second thread while the next renders), and that shot's error frame by frame at 500x424
against a converged raytrace of its particles. Its raytrace frames take minutes (every eye
sample's shadow ray sums the particles), so they are timed on every ``--raytrace-stride``
th row (default 8) and scaled: the rows' 8-ray packets are a frame's, but neighbouring
rows no longer share the caches, so the frame's time is overstated a little.

``skyfire bench export`` times a frame's files: the EXR of one 1600x1200 frame written
by pipelines/exr.py and by OpenImageIO for every codec (RGBA, and RGBA with every AOV
layer), its PNG preview, and the files as the sequence writer writes them.

``skyfire bench paper`` sets the paper's timing table beside the rows of ``bench cloud``,
``lightning`` and ``explosion``; ``skyfire bench scaling`` charts how both methods' cost
grows with particles, grid resolution, pixels and suns (pipelines/bench_paper.py).

``skyfire bench stability`` runs the stability suite (skyfire.pipelines.stability: where
methods fail) at full size: every case's error at three qualities and raytrace's, the
checks of every frame, the flicker of a camera orbit and a moving sun over 48 frames with
the slice compositor's axes blended and without, a table and pictures of the worst cases
(docs/accuracy.md, "Where zbuffer fails").
"""
from __future__ import annotations

import argparse
import dataclasses
import functools
import json
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from skyfire.render.metrics import relative_rms as rrms

SIZES = ((500, 424), (1600, 1200))
BOLT_BLOCK = 4  # pixels a side of the blocks a bolt's error is measured over (bolt_errors)
RESOLUTION_FACTORS = (0.75, 0.875, 1.0, 1.125)  # of the config's cloud resolution (resolution_sweep)
CUMULUS = Path(__file__).resolve().parent.parent / "configs" / "cumulus.toml"
CUMULUS_WIND = CUMULUS.with_name("cumulus_wind.toml")  # 48 frames, every one splatted anew (bench batch)
EXPLOSION = CUMULUS.with_name("explosion.toml")
EXPLOSION_ANIM = CUMULUS.with_name("explosion_anim.toml")  # 60 frames, every one splatted anew
TARGETS = {"large_frame_s": 0.5, "large_over_small": 1.5, "speedup": 100.0, "rrms": 0.02}  # SIZES[1], SIZES[1] / SIZES[0]
EXPLOSION_STRIDE = 8  # raytrace rows timed by bench explosion (module doc)
ANIMATION_ERROR_FRAMES = 9  # frames of the animated explosion whose error is measured (animation_errors)


def lattice(width: int, height: int, count: int) -> np.ndarray:
    """(n, 2) float32 pixel centres on a regular lattice of about `count` pixels."""
    stride = max(1, int(np.sqrt(width * height / count)))
    y, x = np.mgrid[stride // 2:height:stride, stride // 2:width:stride]
    return np.stack([x.ravel() + 0.5, y.ravel() + 0.5], 1).astype(np.float32)


def at_pixels(rgba: np.ndarray, px: np.ndarray) -> np.ndarray:
    return rgba[px[:, 1].astype(int), px[:, 0].astype(int)]


@functools.lru_cache(maxsize=1)
def _core_grid(n: int) -> np.ndarray:
    # made once per run (about 2 s at 256^3): every size and the chart share it
    from skyfire.phenomena.fields import fractal_blob
    return fractal_blob((n, n, n), seed=1)


def core_scene(n: int, width: int, height: int):
    from skyfire.render import Camera, DirectionalLight, Material, Scene, Volume
    vol = Volume(_core_grid(n), [-1, -1, -1], [1, 1, 1],
                 Material(sigma_t=20.0, albedo=0.95, phase={"type": "hg", "g": 0.5}), name="cloud")
    return Scene(Camera([0, 0.3, -3.5], [0, 0, 0], fov_y=40, width=width, height=height), [vol],
                 [DirectionalLight([0.5, -1, 0.4], [3, 3, 3])], background=[0.3, 0.4, 0.6])


def overlap_scene(n: int, width: int, height: int, apart: bool = False):
    """core_scene with a second, denser volume of half its resolution, rotated, inside the
    first's box (interpenetrating: the two are swept as a group, render/sweep.py,
    sweep_groups) or, with `apart`, moved beside it (each swept on its own, the shadow
    carried between them by the global buffer)."""
    from skyfire.phenomena.fields import fractal_blob
    from skyfire.render import Material, Volume
    scene = core_scene(n, width, height)
    shift = np.array([2.2, 0.0, 0.0]) if apart else np.zeros(3)
    inner = Volume(fractal_blob((n // 2,) * 3, seed=2), np.array([-0.55, -0.4, -0.5]) + shift,
                   np.array([0.45, 0.5, 0.5]) + shift, Material(sigma_t=40.0, albedo=0.9, phase={"type": "hg", "g": 0.3}),
                   rotation=[20, 30, 10], name="inner")
    return dataclasses.replace(scene, volumes=[*scene.volumes, inner])


def timed_frames(renderer, scenes, settings, runs: int, export_dir: Path | None = None):
    """For each scene, the median stage times over `runs` frames (after one warm-up) and its
    last frame. The scenes take turns frame by frame, so that every size sees the machine
    alike (its speed drifts over minutes)."""
    from skyfire.pipelines.export import write_exr
    for scene in scenes:
        renderer.render(scene, settings)
    rows, last = [[] for _ in scenes], [None] * len(scenes)
    for i in range(runs):
        for j, scene in enumerate(scenes):
            f = last[j] = renderer.render(scene, settings)
            t = dict(f.timings)
            if export_dir is not None:
                t0 = time.perf_counter()
                write_exr(export_dir / f"bench.{j}.{i}.exr", f.rgba, metadata={"skyfire:bench": 1}, overwrite=True)
                t["export"] = time.perf_counter() - t0
                t["total"] += t["export"]
            rows[j].append(t)
    return [({k: float(np.median([r[k] for r in rs])) for k in rs[0]}, f) for rs, f in zip(rows, last)]


def matched_raytrace(zbuffer, raytrace_density: str = "exact"):
    """The raytrace settings at the sampling of ``zbuffer``'s (its step, shadow rays alike)."""
    return dataclasses.replace(zbuffer, method="raytrace", shadow_step=zbuffer.step, raytrace_density=raytrace_density)


def raytrace_frame(renderer, scene, settings, runs: int, stride: int = 1) -> float:
    """Seconds of a whole raytrace frame (upload and kernel), median of `runs`; with
    `stride` > 1, of every stride-th row of the frame, times stride (module doc)."""
    cam = scene.camera
    rows = np.arange(stride // 2, cam.height, stride)
    pixels = None if stride == 1 else np.stack(np.meshgrid(np.arange(cam.width) + 0.5, rows + 0.5), -1).reshape(
        -1, 2).astype(np.float32)
    scale = cam.height / len(rows)
    return scale * float(np.median([sum(renderer.render(scene, settings, pixels).timings[k]
                                        for k in ("upload", "raytrace")) for _ in range(runs)]))


def paired_speedup(renderer, scene, raytraces, ways, runs: int, frames: int = 3, stride: int = 1):
    """(per raytrace settings in `raytraces`: median seconds of a whole frame; per zbuffer
    settings in `ways`: median seconds of its frames around them; per raytrace, per way:
    median speed-up): each of `runs` rounds times a frame of each raytrace between two sets
    of `frames` frames of each way (timed_frames: render only), divided by their median, so
    a ratio never pairs two phases of the machine's drifting speed."""
    def zbuffer() -> list[float]:
        return [t["total"] for t, _ in (timed_frames(renderer, [scene], way, frames)[0] for way in ways)]

    times, around = [], []
    for _ in range(runs):
        before = zbuffer()
        times.append([raytrace_frame(renderer, scene, rt, 1, stride) for rt in raytraces])
        around.append(np.median([before, zbuffer()], axis=0))
    times, around = np.array(times), np.array(around)  # (runs, raytraces), (runs, ways)
    ratios = np.median(times[:, :, None] / around[:, None, :], axis=0)
    return np.median(times, axis=0).tolist(), np.median(around, axis=0).tolist(), ratios.tolist()


def measure(renderer, scene, zbuffer, args) -> dict:
    """One row of the report: zbuffer stage times and frame (from timed_frames), raytrace at
    matched sampling (a whole frame), zbuffer's error against a converged raytrace (on a
    lattice of pixels); the same ratio and error with light rays 2 voxels apart; and for a
    scene whose density is defined between voxel centres (particles), the raytrace of the
    particles themselves (the row's reference) and of the grid they are splatted into
    ("grid_reference")."""
    from skyfire.render import RenderSettings
    from skyfire.render.raytrace import has_field
    w, h = scene.camera.width, scene.camera.height
    default = args.settings or RenderSettings()
    t_zb, frame = zbuffer
    ref_px = lattice(w, h, args.reference_rays)
    densities = ["exact", "grid"] if any(has_field(v) for v in scene.volumes) else ["exact"]
    refs = [renderer.render(scene, RenderSettings(method="raytrace", step=args.converged_step,
                                                  shadow_step=args.converged_step, raytrace_density=d),
                            pixels=ref_px).rgba for d in densities]  # (also builds the raytrace kernel)
    spaced = dataclasses.replace(default, shadow_spacing=2)
    t_rt, (t_around, t_spaced), ratios = paired_speedup(renderer, scene, [matched_raytrace(default, d) for d in densities],
                                                        [default, spaced], args.raytrace_runs,
                                                        stride=args.raytrace_stride)
    spaced_frame = at_pixels(renderer.render(scene, spaced).rgba, ref_px)
    errors = [rrms(at_pixels(frame.rgba, ref_px), ref) for ref in refs]
    row = {"zbuffer": t_zb, "composite": frame.metadata["composite"], "shading": frame.metadata["shading"],
           "composite_resolution": frame.metadata["composite_resolution"], "raytrace_frame_s": t_rt[0],
           "rrms_vs_converged": errors[0], "reference_rays": len(ref_px),
           "zbuffer_around_raytrace_s": t_around, "speedup": ratios[0][0],
           "shadow_spacing_2": {"zbuffer_around_raytrace_s": t_spaced, "speedup": ratios[0][1],
                                "rrms_vs_converged": rrms(spaced_frame, refs[0])}}
    if len(densities) == 2:
        row["grid_reference"] = {"raytrace_frame_s": t_rt[1], "speedup": ratios[1][0], "rrms_vs_converged": errors[1],
                                 "shadow_spacing_2": {"speedup": ratios[1][1],
                                                      "rrms_vs_converged": rrms(spaced_frame, refs[1])}}
    stages = "  ".join(f"{k} {v * 1e3:.0f} ms" for k, v in t_zb.items())
    print(f"{w}x{h} zbuffer: {stages}  (composited by {row['composite']} at {row['composite_resolution'][0]}x"
          f"{row['composite_resolution'][1]}, shaded per {row['shading']}; upload includes building the texture)")
    for d, t, (speedup, speedup_spaced), err, ref in zip(densities, t_rt, ratios, errors, refs):
        what = "" if len(densities) == 1 else (f" of the {primitives(scene)} themselves" if d == "exact"
                                                else f" of the grid the {primitives(scene)} are built into")
        print(f"{w}x{h} raytrace{what} at matched sampling, whole frame: {t:.2f} s (median of {args.raytrace_runs}); "
              f"zbuffer (without export) is {speedup:.0f}x faster (median of the ratios to the zbuffer "
              f"frames timed around each: {t_around * 1e3:.0f} ms)")
        print(f"{w}x{h} zbuffer relative RMS error vs raytrace{what} (step {args.converged_step}): "
              f"{err * 100:.2f} % on {len(ref_px)} pixels")
        print(f"{w}x{h} zbuffer with shadow_spacing 2 (light rays 2 voxels apart): {t_spaced * 1e3:.0f} ms, "
              f"{speedup_spaced:.0f}x faster than the same raytrace frames, error {rrms(spaced_frame, ref) * 100:.2f} %")
    return row


def primitives(scene) -> str:
    """What raytrace samples itself in the scene: "particles", "segments" or both."""
    from skyfire.render.metaballs import MetaballSplat
    from skyfire.render.segments import SegmentSplat
    kinds = [name for name, cls in (("particles", MetaballSplat), ("segments", SegmentSplat))
             if any(isinstance(v.provider, cls) for v in scene.volumes)]
    return " and ".join(kinds) or "volumes"


def run_core(args) -> dict:
    """The core renderer on a cloud-like grid (targets of the core issue), and two
    interpenetrating volumes (overlaps)."""
    return run(args, "core", lambda w, h: core_scene(args.size, w, h), {}, TARGETS, overlaps)


def overlaps(renderer, args) -> dict:
    """What interpenetrating volumes cost where it is paid, at SIZES[0]: overlap_scene's
    zbuffer frame (its stages) beside the same boxes apart, frame by frame in turns;
    raytrace of the overlapping pair at matched sampling and the ratio; zbuffer's error
    against a converged raytrace (on a lattice of pixels)."""
    from skyfire.render import RenderSettings
    w, h = SIZES[0]
    scene, apart = (overlap_scene(args.size, w, h, a) for a in (False, True))
    (t, frame), (t_apart, _) = timed_frames(renderer, [scene, apart], RenderSettings(), args.runs)
    (t_rt,), (t_around,), ((speedup,),) = paired_speedup(renderer, scene, [matched_raytrace(RenderSettings())],
                                                         [RenderSettings()], args.raytrace_runs)
    ref_px = lattice(w, h, args.reference_rays)
    ref = renderer.render(scene, RenderSettings(method="raytrace", step=args.converged_step,
                                                shadow_step=args.converged_step), pixels=ref_px).rgba
    error = rrms(at_pixels(frame.rgba, ref_px), ref)
    sizes = " and ".join("x".join(map(str, v.shape[::-1])) for v in scene.volumes)
    print(f"{w}x{h}, two interpenetrating volumes ({sizes}, the second rotated inside the first): zbuffer "
          f"{t_around * 1e3:.0f} ms (sweep {t['sweep'] * 1e3:.0f} ms, composite {t['composite'] * 1e3:.0f} ms by "
          f"{frame.metadata['composite']}; the same boxes apart: sweep {t_apart['sweep'] * 1e3:.0f} ms), raytrace "
          f"{t_rt:.2f} s, {speedup:.0f}x; error {error * 100:.2f} % against raytrace step {args.converged_step} "
          f"on {len(ref_px)} pixels")
    return {"overlap": {"zbuffer": t, "zbuffer_apart": t_apart, "composite": frame.metadata["composite"],
                        "zbuffer_around_raytrace_s": t_around, "raytrace_frame_s": t_rt, "speedup": speedup,
                        "rrms_vs_converged": error, "reference_rays": len(ref_px)}}


def config_scenes(path):
    """The first frame of config `path` (its generation timed: seconds) and make(w, h), the
    same scene seen at w x h."""
    from skyfire.pipelines.config import load_config
    from skyfire.render import Camera, Scene
    t0 = time.perf_counter()
    base, _ = load_config(path).scene(1)   # generates the volumes (particles, noise tiles, bolts)
    generation = time.perf_counter() - t0

    def make(w, h):
        cam = base.camera
        return Scene(Camera(cam.position, cam.look_at, cam.up, cam.fov_y, w, h), base.volumes,
                     base.lights, base.background)
    return base, generation, make


def run_cloud(args) -> dict:
    """The paper's cloud row: 75,290 metaball particles (configs/cumulus.toml, or --config)."""
    base, generation, make = config_scenes(args.config)
    extra = {"generation_s": generation}
    print(f"generation of {len(base.volumes[0].provider.particles)} particles: {generation * 1e3:.0f} ms "
          "(once per animation; each frame then only moves them)")
    # the cloud issue's targets: 1.5 s per HD frame, flat in image size, 100x; no error bound
    return run(args, "cloud", make, extra, {k: v for k, v in {**TARGETS, "large_frame_s": 1.5}.items() if k != "rrms"},
               resolution_sweep)


def run_explosion(args) -> dict:
    """The paper's explosion row: 13,896 particles carrying temperature and soot
    (configs/explosion.toml, or --config), and an animated detonation (module doc)."""
    from skyfire.pipelines.config import load_config
    t0 = time.perf_counter()
    config = load_config(args.config)
    # makes the Explosion (labels, noise tile) and the frame's particles; the config's
    # [render] settings are the bench's (explosion.toml's pixels_per_voxel: docs/explosion.md)
    base, args.settings = config.scene(1)
    generation = time.perf_counter() - t0
    table = next(t for t in config.data["volumes"] if t.get("type") == "explosion")
    particles = len(base.volumes[0].provider.particles)
    # a frame's scene: the particles at its time (the Explosion is made once per table)
    frame_generation = float(np.median([_time(lambda: config.scene(1)) for _ in range(5)]))

    def make(w, h):
        cam = base.camera
        from skyfire.render import Camera, Scene
        return Scene(Camera(cam.position, cam.look_at, cam.up, cam.fov_y, w, h), base.volumes,
                     base.lights, base.background)

    extra = {"generation_s": generation, "frame_scene_s": frame_generation, "particles": particles,
             "resolution": table.get("resolution")}
    print(f"generation of {particles} particles: {generation * 1e3:.0f} ms (once per animation: labels and noise "
          f"tile); a frame's particles and scene: {frame_generation * 1e3:.1f} ms")
    # the targets: an animated HD frame with export under 0.1 s, 100x, 2 %
    targets = {"animated_frame_s": 0.1, **{k: v for k, v in TARGETS.items() if k != "large_frame_s"}}
    return run(args, "explosion", make, extra, targets,
               lambda renderer, args: {**resolution_sweep(renderer, args), **animation(renderer, args)})


def _time(f) -> float:
    t = time.perf_counter()
    f()
    return time.perf_counter() - t


def animation(renderer, args) -> dict:
    """configs/explosion_anim.toml at SIZES[1] as `skyfire render` makes it (every frame
    generated, splatted, rendered; each frame's files written in a second thread while the
    next renders), --runs rounds: seconds a frame and per stage; beside it the same frames
    rendered only (scenes built beforehand)."""
    from skyfire.pipelines.config import load_config
    from skyfire.pipelines.sequence import render_sequence
    config = load_config(args.animation)
    w, h = SIZES[1]
    config = dataclasses.replace(config, data={**config.data, "camera": {**config.data["camera"], "width": w,
                                                                         "height": h}})
    frames = config.frames
    walls, stages = [], {}
    with tempfile.TemporaryDirectory() as tmp:
        render_sequence(config, frames[:2], Path(tmp) / "warmup" / "f.####.exr", renderer=renderer, progress="quiet")
        for r in range(args.runs):
            t = time.perf_counter()
            summary = render_sequence(config, frames, Path(tmp) / f"run{r}" / "f.####.exr", renderer=renderer,
                                      progress="quiet")
            walls.append(time.perf_counter() - t)
            stages = {k: v / len(frames) for k, v in summary.stages.items()}
    scenes = [config.scene(f)[0] for f in frames]
    render_only = np.median([[_time(lambda s=s: renderer.render(s)) for s in scenes] for _ in range(args.runs)])
    frame = float(np.median(walls)) / len(frames)
    split = ", ".join(f"{k} {v * 1e3:.1f} ms" for k, v in stages.items())
    print(f"animated explosion ({len(frames)} frames of {Path(args.animation).name} at {w}x{h}, every frame "
          f"splatted, EXR written beside the next frame): {frame * 1e3:.1f} ms a frame (median of {args.runs} "
          f"runs; stages per frame: {split}); rendering alone {render_only * 1e3:.1f} ms a frame")
    return {"animation": {"frames": len(frames), "size": f"{w}x{h}", "frame_s": frame,
                          "stages_per_frame_s": stages, "render_only_frame_s": float(render_only),
                          **animation_errors(renderer, args, load_config(args.animation))}}


def animation_errors(renderer, args, config) -> dict:
    """The animated shot's error, frame by frame, at SIZES[0] with its own [render] settings:
    zbuffer against a converged raytrace of the particles themselves (on the lattice of
    pixels `measure` uses) at ANIMATION_ERROR_FRAMES frames spread geometrically over the
    shot (the young, hot fireball changes fastest)."""
    from skyfire.render import RenderSettings
    w, h = SIZES[0]
    config = dataclasses.replace(config, data={**config.data, "camera": {**config.data["camera"], "width": w,
                                                                         "height": h}})
    shot = config.frames
    picks = np.unique(np.rint(np.geomspace(1, len(shot), min(ANIMATION_ERROR_FRAMES, len(shot)))).astype(int))
    frames = [shot[i - 1] for i in picks]
    px = lattice(w, h, args.reference_rays)
    converged = RenderSettings(method="raytrace", step=args.converged_step, shadow_step=args.converged_step)
    errors = []
    for f in frames:
        scene, settings = config.scene(f)
        ref = renderer.render(scene, converged, pixels=px).rgba
        errors.append(rrms(at_pixels(renderer.render(scene, settings).rgba, px), ref))
    listed = ", ".join(f"{f}: {e * 100:.2f}" for f, e in zip(frames, errors))
    print(f"animated explosion at {w}x{h}, zbuffer relative RMS error vs raytrace of the particles (step "
          f"{args.converged_step}) by frame: {listed} %; worst {max(errors) * 100:.2f} %, mean "
          f"{np.mean(errors) * 100:.2f} %")
    return {"error_size": f"{w}x{h}", "error_frames": frames, "rrms_vs_converged": errors}
def run_lightning(args) -> dict:
    """The paper's lightning row: a bolt of 283 segments alone (configs/lightning.toml, or
    --config); the issue's target: under 20 ms at SIZES[1], rendered."""
    return run_bolts(args, "lightning", {"large_render_s": 0.02, "large_over_small": 1.5})


def run_storm(args) -> dict:
    """The paper's figure 7 and beyond: a bolt and a cumulus, the cloud lit by the bolt's
    point lights, every frame's lights swept (configs/storm.toml, or --config); the issue's
    target: under 0.3 s at SIZES[1] with export."""
    return run_bolts(args, "storm", {"large_frame_s": 0.3, "large_over_small": 1.5})


def run_bolts(args, name: str, targets: dict) -> dict:
    """A config with lightning (its first frame) through run(): what its generation costs,
    the bolts' segments and the lights they add, and the targets."""
    from skyfire.render import PointLight
    from skyfire.render.segments import SegmentSplat
    base, generation, make = config_scenes(args.config)
    bolts = [v.provider for v in base.volumes if isinstance(v.provider, SegmentSplat)]
    lights = sum(isinstance(l, PointLight) for l in base.lights)
    print(f"generation of the scene ({', '.join(f'a bolt of {len(b.start)} segments' for b in bolts)}"
          f"{', and its ' + str(lights) + ' point lights on the cloud' if lights else ''}): {generation * 1e3:.0f} ms")
    return run(args, name, make, {"generation_s": generation, "segments": [len(b.start) for b in bolts],
                                  "point_lights": lights}, targets, lambda renderer, args: bolt_errors(renderer, make, args))


def bolt_errors(renderer, make, args) -> dict:
    """A bolt's error at SIZES[0] where a lattice of pixels says little (a channel a few
    pixels wide, saturated, that a few lattice pixels hit or miss): against a converged
    raytrace of the whole frame (of the segments themselves), the image's flux (radiance
    summed over the pixels) and the relative RMS error of the images averaged over blocks
    of BOLT_BLOCK x BOLT_BLOCK pixels (the scale of the channel's width)."""
    from skyfire.render import RenderSettings
    scene = make(*SIZES[0])
    ref = renderer.render(scene, RenderSettings(method="raytrace", step=args.converged_step,
                                                shadow_step=args.converged_step)).rgba
    zb = renderer.render(scene, RenderSettings()).rgba

    def blocks(a):
        h, w = (n // BOLT_BLOCK * BOLT_BLOCK for n in a.shape[:2])
        return a[:h, :w, :3].reshape(h // BOLT_BLOCK, BOLT_BLOCK, w // BOLT_BLOCK, BOLT_BLOCK, 3).mean(axis=(1, 3))

    flux = float(zb[..., :3].sum() / ref[..., :3].sum())
    blurred = rrms(blocks(zb), blocks(ref))
    w, h = SIZES[0]
    print(f"{w}x{h} zbuffer against a whole converged raytrace frame (step {args.converged_step}): flux "
          f"{flux:.4f} of raytrace's, relative RMS error over {BOLT_BLOCK}x{BOLT_BLOCK}-pixel blocks "
          f"{blurred * 100:.2f} %, over pixels {rrms(zb, ref) * 100:.2f} %")
    return {"bolt_errors": {"size": f"{w}x{h}", "flux_over_raytrace": flux, "block": BOLT_BLOCK,
                            "rrms_blocks": blurred, "rrms_pixels": rrms(zb, ref)}}


def resolution_sweep(renderer, args) -> dict:
    """The cloud's (or explosion's) grid resolution, the knob between the texture build's
    cost and its error, at SIZES[0] (where the texture build is most of a frame): per resolution
    (RESOLUTION_FACTORS of the config's), the zbuffer frame, raytrace of the particles at
    matched sampling (its steps are that grid's voxels) and their ratio, and zbuffer's
    error against one converged raytrace of the particles (at the config's resolution:
    the particles are the same at every resolution)."""
    from skyfire.pipelines.config import load_config
    from skyfire.render import Camera, RenderSettings, Scene
    config = load_config(args.config)
    table = next(t for t in config.data["volumes"] if t.get("type") in ("cloud", "explosion"))
    base = np.asarray(table.get("resolution", 128))
    w, h = SIZES[0]
    ref_px = lattice(w, h, args.reference_rays)

    def scene_at(factor):
        table["resolution"] = np.maximum(np.rint(base * factor), 1).astype(int).tolist()
        s, _ = config.scene(1)
        cam = s.camera
        return Scene(Camera(cam.position, cam.look_at, cam.up, cam.fov_y, w, h), s.volumes, s.lights, s.background)

    ref = renderer.render(scene_at(1.0), RenderSettings(method="raytrace", step=args.converged_step,
                                                         shadow_step=args.converged_step), pixels=ref_px).rgba
    rows, settings = [], args.settings or RenderSettings()
    for factor in RESOLUTION_FACTORS:
        scene = scene_at(factor)
        (t, frame), = timed_frames(renderer, [scene], settings, args.runs)
        (t_rt,), (t_around,), ((speedup,),) = paired_speedup(renderer, scene, [matched_raytrace(settings)],
                                                             [settings], args.raytrace_runs,
                                                             stride=args.raytrace_stride)
        rows.append({"resolution": table["resolution"], "grid": list(scene.volumes[0].shape[::-1]),
                     "zbuffer": t, "zbuffer_around_raytrace_s": t_around, "raytrace_frame_s": t_rt,
                     "speedup": speedup, "rrms_vs_converged": rrms(at_pixels(frame.rgba, ref_px), ref)})
        r = rows[-1]
        print(f"{w}x{h}, {table['type']} resolution {r['resolution']} (grid {'x'.join(map(str, r['grid']))}): zbuffer "
              f"{t_around * 1e3:.0f} ms (upload {t['upload'] * 1e3:.0f} ms), raytrace of the particles "
              f"{t_rt:.2f} s, {speedup:.0f}x; error {r['rrms_vs_converged'] * 100:.2f} % "
              f"(against raytrace step {args.converged_step} at resolution {base.tolist()})")
    return {"resolution": rows}


def kept_frames(renderer, scenes, args, rows: dict, name: str) -> None:
    """A still volume (its texture built once, Renderer keep_unchanged) in frames that
    alternate between two suns (the sweep runs every frame) or between two camera positions
    (only the compositing runs), against raytrace frames (of the particles themselves, which
    need no texture); into rows[size]["kept"] and printed."""
    from skyfire.render import RenderSettings
    renderer.keep_unchanged = True
    settings = args.settings or RenderSettings()
    for scene in scenes:
        w, h = scene.camera.width, scene.camera.height
        sun = [dataclasses.replace(l, direction=l.direction + [0.1, 0.0, 0.0]) if hasattr(l, "direction") else l
               for l in scene.lights]
        cam = scene.camera
        others = {"sun_moving": dataclasses.replace(scene, lights=sun),
                  "camera_moving": dataclasses.replace(scene, camera=dataclasses.replace(
                      cam, position=cam.position + 0.02 * np.linalg.norm(cam.position - cam.look_at)))}
        row = rows[f"{w}x{h}"]["kept"] = {"raytrace_frame_s": raytrace_frame(renderer, scene, matched_raytrace(settings),
                                                                              args.raytrace_runs, args.raytrace_stride)}
        particles = "grid_reference" in rows[f"{w}x{h}"]
        for way, other in others.items():
            # the two scenes take turns, so every frame's sun or camera differs from the last's
            (t, f), _ = timed_frames(renderer, [scene, other], settings, args.runs)
            row[way] = t
            print(f"{w}x{h}, a still {name}, the {way.replace('_', ' ')}: zbuffer {t['total'] * 1e3:.0f} ms a frame "
                  f"(upload {t['upload'] * 1e3:.0f} ms, sweep {t.get('sweep', 0.0) * 1e3:.0f} ms; textures kept "
                  f"{f.metadata['textures_kept']}, shadows kept {f.metadata['shadows_kept']}), "
                  f"{row['raytrace_frame_s'] / t['total']:.0f}x the raytrace frame ({row['raytrace_frame_s']:.2f} s)"
                  f"{f' of the {primitives(scene)} themselves' if particles else ''}")
    renderer.keep_unchanged = False


def run(args, name: str, make_scene, extra: dict, targets: dict, more=None) -> dict:
    """The bench `name` on make_scene(w, h) at SIZES: stage times, ratios and errors per
    size, kept textures for a provider's volume, the chart, the targets; more(renderer,
    args) -> dict: further measurements for the report, made before the chart."""
    from skyfire.render import Renderer
    # every frame computes everything, as in an animation where the volumes change
    renderer = Renderer(args.device, keep_unchanged=False)
    print(f"device: {renderer.description}")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    report = {"device": renderer.description, "runs": args.runs, "sizes": {}, **extra}
    from skyfire.render import RenderSettings
    scenes = [make_scene(w, h) for (w, h) in SIZES]
    with tempfile.TemporaryDirectory() as tmp:
        zbuffer = timed_frames(renderer, scenes, args.settings or RenderSettings(), args.runs, Path(tmp))
    for (w, h), scene, zb in zip(SIZES, scenes, zbuffer):
        report["sizes"][f"{w}x{h}"] = measure(renderer, scene, zb, args)
    if any(v.provider.key() is not None for v in scenes[0].volumes if v.provider):
        kept_frames(renderer, scenes, args, report["sizes"], name)
    if more is not None:
        report.update(more(renderer, args))
    report["chart"] = chart(renderer, scenes[1], args, out / f"{name}_speed_accuracy.png")
    small, large = (f"{w}x{h}" for w, h in SIZES)
    sd, hd = report["sizes"][small], report["sizes"][large]

    def render_only(row):
        return row["zbuffer"]["total"] - row["zbuffer"]["export"]

    checks = {
        # the paper's claim: rendering time hardly grows with the image (the EXR write, which
        # grows with the pixels, is printed beside it)
        f"{large} frame at most {targets['large_over_small']}x the {small} frame (rendered)":
            render_only(hd) <= targets["large_over_small"] * render_only(sd),
    }
    if "large_frame_s" in targets:
        checks[f"zbuffer {large} under {targets['large_frame_s']} s with export"] = \
            hd["zbuffer"]["total"] < targets["large_frame_s"]
    if "animated_frame_s" in targets:
        checks[f"an animated frame at {large} under {targets['animated_frame_s']} s with export"] = \
            report["animation"]["frame_s"] < targets["animated_frame_s"]
    if "large_render_s" in targets:
        checks[f"zbuffer {large} under {targets['large_render_s'] * 1e3:.0f} ms rendered"] = \
            render_only(hd) < targets["large_render_s"]
    if "speedup" in targets:
        checks[f"at least {targets['speedup']:.0f}x faster than raytrace"] = \
            min(sd["speedup"], hd["speedup"]) >= targets["speedup"]
    if "rrms" in targets:
        checks[f"relative RMS error under {targets['rrms'] * 100:.0f} %"] = \
            max(sd["rrms_vs_converged"], hd["rrms_vs_converged"]) < targets["rrms"]
    if "rrms" in targets and "animation" in report:
        checks[f"the animated frames' relative RMS error under {targets['rrms'] * 100:.0f} % (the worst of "
               f"{len(report['animation']['error_frames'])} at {report['animation']['error_size']})"] = \
            max(report["animation"]["rrms_vs_converged"]) < targets["rrms"]
    print(f"{large} / {small} frame time: {hd['zbuffer']['total'] / sd['zbuffer']['total']:.2f} with export, "
          f"{render_only(hd) / render_only(sd):.2f} render only")
    if "grid_reference" in sd:
        print(f"speed-ups against raytrace of the {primitives(scenes[0])} themselves: {sd['speedup']:.0f}x at "
              f"{small}, {hd['speedup']:.0f}x at {large}; against raytrace of their grid: "
              f"{sd['grid_reference']['speedup']:.0f}x and {hd['grid_reference']['speedup']:.0f}x")
    for check, ok in checks.items():
        print(f"target: {check}: {'met' if ok else 'NOT met'}")
    report["targets"] = {k: bool(v) for k, v in checks.items()}
    (out / f"{name}.json").write_text(json.dumps(report, indent=2))
    print(f"wrote {out / (name + '.json')} and {out / (name + '_speed_accuracy.png')}")
    return report


def chart(renderer, scene, args, png: Path) -> list[dict]:
    """Time against error (at the scene's size) over zbuffer settings and raytrace steps."""
    from skyfire.render import RenderSettings
    w, h = scene.camera.width, scene.camera.height
    ref_px = lattice(w, h, args.reference_rays)
    ref = renderer.render(scene, RenderSettings(method="raytrace", step=args.converged_step,
                                                shadow_step=args.converged_step), pixels=ref_px).rgba
    points = []
    # zbuffer over its settings (compositing and shading "auto"), and at two of them the
    # ray compositor, the shading pass over the voxels and light rays 2 voxels apart
    knobs = [dict(pixels_per_voxel=ppv, step=step) for ppv in (0.5, 1.0, 1.5, 2.5) for step in (2.0, 1.0, 0.5)]
    knobs += [dict(pixels_per_voxel=ppv, step=1.0, **way)
              for way in (dict(composite="rays"), dict(shading="voxel"), dict(shadow_spacing=2)) for ppv in (1.0, 2.5)]
    for knob in knobs:
        (t, f), = timed_frames(renderer, [scene], RenderSettings(**knob), 1)
        points.append({"method": "zbuffer", "composite": f.metadata["composite"], "shading": f.metadata["shading"],
                       "pixels_per_voxel": knob["pixels_per_voxel"], "step": knob["step"],
                       "shadow_spacing": f.metadata["settings"]["shadow_spacing"], "seconds": t["total"],
                       "rrms": rrms(at_pixels(f.rgba, ref_px), ref)})
    for step in (2.0, 1.0):
        s = RenderSettings(method="raytrace", step=step, shadow_step=step)
        points.append({"method": "raytrace", "step": step, "rrms": rrms(renderer.render(scene, s, pixels=ref_px).rgba, ref),
                       "seconds": raytrace_frame(renderer, scene, s, 1, args.raytrace_stride)})
    print(f"speed against accuracy at {w}x{h} (one frame each):")
    for p in points:
        knobs = f"{p['composite']:<6} {p['shading']:<5} pixels_per_voxel {p['pixels_per_voxel']:<4} step {p['step']:<4}" \
                f"shadow_spacing {p['shadow_spacing']}" if p["method"] == "zbuffer" else f"step {p['step']}"
        print(f"  {p['method']:<8} {knobs:<68} {p['seconds']:8.3f} s  error {p['rrms'] * 100:6.2f} %")
    plot(points, png, f"{w}x{h}", args.converged_step)
    return points


def pyplot():
    """matplotlib.pyplot drawing to files. colour-science puts stand-ins for matplotlib into
    sys.modules when it is missing, so a successful import alone proves nothing: the module
    must be the real one."""
    import types

    import matplotlib
    if not isinstance(matplotlib, types.ModuleType):
        raise ModuleNotFoundError("matplotlib is not installed", name="matplotlib")
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def plot(points: list[dict], png: Path, size: str, converged_step: float) -> None:
    """The chart of chart()'s points: seconds (log) against error, a marker per way; zbuffer
    points at steps other than 1 are left unlabelled (the step barely moves the error)."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(7.5, 4.8))
    def way(p):
        return p.get("composite"), p.get("shading"), p.get("shadow_spacing")

    groups = {"zbuffer, slices, shaded per ray": ("o", lambda p: way(p) == ("slices", "ray", 1)),
              "zbuffer, slices, shaded per ray, light rays 2 apart": ("v", lambda p: way(p) == ("slices", "ray", 2)),
              "zbuffer, slices, shaded per voxel": ("D", lambda p: way(p)[:2] == ("slices", "voxel")),
              "zbuffer, rays": ("^", lambda p: p.get("composite") == "rays"),
              "raytrace": ("s", lambda p: p["method"] == "raytrace")}
    for name, (marker, member) in groups.items():
        pts = [p for p in points if member(p)]
        if not pts:
            continue
        ax.scatter([p["seconds"] for p in pts], [p["rrms"] * 100 for p in pts], marker=marker, label=name)
        for p in pts:
            if p["method"] == "zbuffer" and p["step"] != 1.0:
                continue
            label = f"ppv {p['pixels_per_voxel']}" if p["method"] == "zbuffer" else f"step {p['step']}"
            ax.annotate(label, (p["seconds"], p["rrms"] * 100), fontsize=7, xytext=(4, 4), textcoords="offset points")
    ax.set_xscale("log")
    ax.set_xlabel(f"seconds per {size} frame (render, no export)")
    ax.set_ylabel(f"relative RMS error vs raytrace step {converged_step} (%)")
    ax.set_title(f"speed against accuracy, {png.stem.split('_')[0]} scene (zbuffer: steps 0.5, 1, 2 at each ppv)")
    ax.legend()
    fig.tight_layout()
    fig.savefig(png, dpi=120)


def run_batch(args) -> dict:
    """Batch overhead: a sequence rendered as `skyfire render` does it (scene per frame,
    render, EXR and PNG export, header, resume checks) against its warm frames (the same
    scenes, built beforehand, rendered by the same warm renderer), and the same sequence
    on a local Dask cluster of --workers processes (cluster start, a renderer per worker).
    The ways take turns, --runs rounds of each (the machine's speed drifts)."""
    from skyfire.pipelines.config import load_config
    from skyfire.pipelines.sequence import render_sequence
    from skyfire.render import Renderer
    config = load_config(args.config)
    frames = config.frames[:args.frames]
    renderer = Renderer(args.device)
    print(f"device: {renderer.description}; {len(frames)} frames of {args.config}")
    scenes = [config.scene(f) for f in frames]
    rows = {"warm": [], "warm_export": [], "batch": [], f"workers_{args.workers}": []}
    with tempfile.TemporaryDirectory() as tmp:
        # once through everything (programs built, buffers sized, the preview's tables made)
        render_sequence(config, frames[:2], Path(tmp) / "warmup" / "f.####.exr", renderer=renderer, progress="quiet")
        for r in range(args.runs):
            t = time.perf_counter()
            timings = [renderer.render(scene, settings).timings for scene, settings in scenes]
            rows["warm"].append(time.perf_counter() - t)
            t = time.perf_counter()
            for f, (scene, settings) in zip(frames, scenes):
                rgba = renderer.render(scene, settings).rgba
                config.output.write(f, rgba, overwrite=True, precomputed=config.output.precompute(rgba, renderer.encoder))
            rows["warm_export"].append(time.perf_counter() - t)
            t = time.perf_counter()
            summary = render_sequence(config, frames, Path(tmp) / f"serial{r}" / "f.####.exr", renderer=renderer,
                                      progress="quiet")
            rows["batch"].append(time.perf_counter() - t)
            if args.workers:
                t = time.perf_counter()
                render_sequence(config, frames, Path(tmp) / f"dask{r}" / "f.####.exr", workers=args.workers,
                                device=args.device, progress="quiet")
                rows[f"workers_{args.workers}"].append(time.perf_counter() - t)
            print(f"round {r + 1}: warm frames {rows['warm'][-1]:.2f} s, with their export (one after the other) "
                  f"{rows['warm_export'][-1]:.2f} s, batch {rows['batch'][-1]:.2f} s"
                  + (f", --workers {args.workers} {rows[f'workers_{args.workers}'][-1]:.2f} s" if args.workers else "")
                  + f"; batch / warm frames {rows['batch'][-1] / rows['warm'][-1]:.3f}; load average "
                  f"{os.getloadavg()[0]:.1f} (other processes' share of the cores)")
    n = len(frames)
    warm, warm_export, batch = (np.median(rows[k]) for k in ("warm", "warm_export", "batch"))
    per = ", ".join(f"{k} {v / n * 1e3:.1f} ms" for k, v in summary.stages.items())
    stages = ", ".join(f"{k} {np.median([t[k] for t in timings]) * 1e3:.1f} ms" for k in timings[0] if k != "total")
    print(f"warm frame {warm / n * 1e3:.1f} ms (stages, median of the last round: {stages}; "
          f"{warm_export / n * 1e3:.1f} ms with its export after it); batch "
          f"frame {batch / n * 1e3:.1f} ms (stages; the scene built beside the frame before, the export beside "
          f"the frame after: {per})")
    print(f"batch / warm frames: {batch / warm:.3f} (target <= 1.1: {'met' if batch <= 1.1 * warm else 'NOT met'}); "
          f"batch / warm frames with export: {batch / warm_export:.3f}")
    report = {"frames": n, "runs": {k: v for k, v in rows.items() if v}, "batch_over_warm": batch / warm,
              "batch_over_warm_export": batch / warm_export,
              "stages_per_frame_s": {k: v / n for k, v in summary.stages.items()}}
    if args.workers:
        dask = np.median(rows[f"workers_{args.workers}"])
        print(f"--workers {args.workers}: {dask:.2f} s for the {n} frames, {dask / batch:.2f}x the batch in one "
              "process (cluster start and a renderer per worker included)")
        report["workers_over_batch"] = dask / batch
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "batch.json").write_text(json.dumps(report, indent=2))
    return report


def run_export(args) -> dict:
    """Frame export: the first frame of --config at SIZES[1] (default explosion_hd.toml),
    its EXR written by pipelines/exr.py and by OpenImageIO for every codec, beauty alone and
    with every AOV layer, half, its PNG preview, and the frame's files as the sequence writer
    writes them (header, EXR, PNG); the ways take turns, --runs rounds (median)."""
    from skyfire.pipelines import exr
    from skyfire.pipelines.export import (AOV_CHANNELS, EXR_COMPRESSIONS, OutputSettings, _save_exr, aov_layers,
                                          frame_metadata, write_exr, write_png)
    from skyfire.render import Renderer
    from skyfire.pipelines.config import load_config
    renderer = Renderer(args.device)
    scene, settings = load_config(args.config).scene(1)
    w, h = SIZES[1]
    scene = dataclasses.replace(scene, camera=dataclasses.replace(scene.camera, width=w, height=h))
    frame = renderer.render(scene, settings, aovs=True)
    md = frame_metadata(frame=1, time=0.0, scene=scene, settings=settings, device=renderer.description,
                        seconds=frame.timings["total"], timings=frame.timings, fps=24.0, config_hash="0" * 64,
                        config=str(args.config))
    layers = aov_layers(frame.aovs, list(AOV_CHANNELS), frame.rgba.shape[:2])
    print(f"device: {renderer.description}; a {w}x{h} frame of {args.config}; {exr.WORKERS} threads")
    ways = {}
    for name, aovs in (("RGBA", {}), ("RGBA+AOVs", layers)):
        for c in EXR_COMPRESSIONS:
            if c in exr.COMPRESSIONS:
                ways[f"{name} {c} ours"] = functools.partial(write_exr, rgba=frame.rgba, metadata=md, compression=c,
                                                             aovs=aovs, overwrite=True)
            ways[f"{name} {c} OpenImageIO"] = (lambda path, c=c, aovs=aovs: _save_exr(
                path, (frame.rgba, aovs, "half"), md, c, True))
    ways["PNG preview ours"] = functools.partial(write_png, rgba=frame.rgba, overwrite=True)
    ways["PNG preview OpenImageIO"] = functools.partial(_oiio_png, rgba=frame.rgba)
    seconds, sizes = {k: [] for k in ways}, {}
    with tempfile.TemporaryDirectory() as tmp:
        for way in ways:  # once each first: tables made, pages touched
            ways[way](Path(tmp) / "warm.exr" if "PNG" not in way else Path(tmp) / "warm.png")
        for _ in range(args.runs):
            for way, write in ways.items():
                path = Path(tmp) / ("f.png" if "PNG" in way else "f.exr")
                seconds[way].append(_time(lambda: write(path)))
                sizes[way] = path.stat().st_size
        out = OutputSettings(path=Path(tmp) / "s.####.exr", png=True, aovs=(), overwrite=True)
        for c in ("zip", "zips", "none"):
            o = dataclasses.replace(out, compression=c)
            seconds[f"frame files, {c} + PNG"] = [_time(lambda: o.write(1, frame.rgba, md)) for _ in range(args.runs)]
    rows = {k: {"s": float(np.median(v)), "bytes": sizes.get(k)} for k, v in seconds.items()}
    for way, row in rows.items():
        theirs = rows.get(way.replace(" ours", " OpenImageIO"))
        ratio = f", {theirs['s'] / row['s']:.2f}x as fast as OpenImageIO" if way.endswith(" ours") else ""
        size = f", {row['bytes'] / 1e6:.2f} MB" if row["bytes"] else ""
        print(f"{way}: {row['s'] * 1e3:.1f} ms{size}{ratio}")
    out_dir = Path(args.out)
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "export.json").write_text(json.dumps(rows, indent=2))
    return rows


def _oiio_png(path, rgba) -> None:
    """The preview as export wrote it before png_bytes: libpng through OpenImageIO, zlib
    level 1, every row filtered Up (bench export's baseline)."""
    import OpenImageIO as oiio
    from skyfire.pipelines.export import _oiio_write, srgb_preview
    pixels = srgb_preview(rgba)
    spec = oiio.ImageSpec(pixels.shape[1], pixels.shape[0], 3, "uint8")
    spec.attribute("png:compressionLevel", 1)
    spec.attribute("png:filter", 32)
    _oiio_write(str(path), spec, pixels)


def run_lod(args) -> dict:
    """Quality "auto" against the presets, or the error model's calibration (pipelines/lod_bench.py)."""
    from .lod_bench import run_lod as run_it  # it imports this module's helpers
    return run_it(args)


def run_multiscatter(args) -> dict:
    """Multiple-scattering octaves against full multiple scattering (pipelines/bench_multiscatter.py)."""
    from .bench_multiscatter import run_multiscatter
    return run_multiscatter(args)


def run_paper(args) -> dict:
    """The paper's table beside this machine's rows (pipelines/bench_paper.py)."""
    from .bench_paper import run_paper as run_it
    return run_it(args)


def run_scaling(args) -> dict:
    """How each method's cost grows with particles, resolution, pixels, suns (pipelines/bench_paper.py)."""
    from .bench_paper import run_scaling as run_it
    return run_it(args)


def run_stability(args) -> dict:
    """Where methods fail (skyfire.pipelines.stability.run)."""
    from skyfire.pipelines import stability
    return stability.run(args)


BENCHES = {"core": run_core, "cloud": run_cloud, "explosion": run_explosion, "batch": run_batch,
           "export": run_export,
           "lightning": run_lightning, "storm": run_storm, "lod": run_lod, "multiscatter": run_multiscatter,
           "stability": run_stability, "paper": run_paper, "scaling": run_scaling}
# the scene of each bench that reads a config (--config overrides)
CONFIGS = {"cloud": CUMULUS, "explosion": EXPLOSION, "batch": CUMULUS_WIND,
           "export": CUMULUS.with_name("explosion_hd.toml"), "lightning": CUMULUS.with_name("lightning.toml"),
           "storm": CUMULUS.with_name("storm.toml")}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="skyfire bench", description=__doc__.split("\n\n")[0])
    p.add_argument("name", choices=sorted(BENCHES))
    p.add_argument("--device", default=None)
    p.add_argument("--size", type=int, default=256, help="grid voxels per side")
    p.add_argument("--runs", type=int, default=3, help="timed frames per measurement (median)")
    p.add_argument("--raytrace-runs", type=int, default=3, help="whole raytrace frames timed (median)")
    p.add_argument("--reference-rays", type=int, default=400, help="pixels of the converged reference")
    p.add_argument("--converged-step", type=float, default=0.5, help="steps of the converged raytrace")
    p.add_argument("--out", default="bench-out", help="folder for the chart and the JSON report")
    p.add_argument("--config", default=None, help="the scene of 'bench cloud', 'explosion', 'lightning' or "
                                                   "'storm' (its first frame; default configs/cumulus.toml, "
                                                   "explosion.toml, lightning.toml, storm.toml) or of 'bench "
                                                   "batch' (default "
                                                   "configs/cumulus_wind.toml)")
    p.add_argument("--animation", default=str(EXPLOSION_ANIM), help="'bench explosion': the animated shot")
    p.add_argument("--raytrace-stride", type=int, default=None,
                   help=f"time raytrace frames on every Nth row, scaled by N (default 1; {EXPLOSION_STRIDE} for "
                        "'bench explosion' and 'scaling')")
    p.add_argument("--frames", type=int, default=48, help="'bench batch': frames of the sequence")
    p.add_argument("--workers", type=int, default=2, help="'bench batch': Dask workers (0: none)")
    p.add_argument("--calibrate", action="store_true", help="'bench lod': fit the error model of quality auto")
    p.add_argument("--grids-only", action="store_true",
                   help="'bench lod --calibrate': the grid scenes only, their terms fitted (the particles' kept)")
    p.add_argument("--no-chart", action="store_true", help="'bench lod': the table only")
    p.add_argument("--octaves", type=int, default=None, help="'bench multiscatter': the octaves a, b, c are "
                                                             "fitted for (default: the defaults')")
    p.add_argument("--stability-size", choices=("small", "full"), default="full",
                   help="'bench stability': the scenes' size (small: the tests')")
    p.add_argument("--pictures", type=int, default=4, help="'bench stability': PNGs of the worst cases")
    args = p.parse_args(argv)
    args.settings = None  # zbuffer's settings (None: the defaults); bench explosion takes its config's
    args.config = args.config or str(CONFIGS.get(args.name, CUMULUS))
    args.raytrace_stride = args.raytrace_stride or (EXPLOSION_STRIDE if args.name in ("explosion", "scaling") else 1)
    BENCHES[args.name](args)
    return 0
