"""``skyfire bench lod``: quality "auto" against the presets, and the error model's calibration.

``skyfire bench lod`` renders the cloud bench's scene (configs/cumulus.toml at 500x424, or
``--config``) at quality "default", "high", "draft" and "auto" at tolerances
LOD_TOLERANCES, each timed (every frame built anew, as in an animation) and compared with
a converged ``raytrace`` (steps of half a voxel, on a lattice of pixels, as ``bench
cloud``); then the speed-against-accuracy chart of ``bench cloud`` with these points on it
(``lod_speed_accuracy.png``, ``lod.json`` beside it).

``skyfire bench lod --calibrate`` measures the error of ``zbuffer`` against a converged
``raytrace`` on CALIBRATION scenes over resolutions, pixels_per_voxel, steps and light-ray
spacings, fits render/lod.py's ErrorModel to them (least squares on the logarithm of the
error, then the margin that puts every measurement at or under its prediction) and prints
the constants to paste into render/lod.py, then measures the cost constants on the
cumulus at its own size (``costs``), writing the measurements to
``lod_calibration.json`` (docs/lod.md). The grids (GRIDS: down-sampled and at their own
voxels) have a fit of their own (``fit_grid``); ``--grids-only`` measures and fits them
alone, keeping render/lod.py's other constants. The scenes before a sky are left out of the fit:
they check the frame weights (render/lod.py, weights), which the others, on black or with
one volume, do not exercise; the margin covers every scene.
"""
from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np

from skyfire.render.metrics import relative_rms as rrms

from .bench import CUMULUS, EXPLOSION, at_pixels, lattice, pyplot, timed_frames

GRID = CUMULUS.with_name("grid.toml")
TWO_LIGHTS = CUMULUS.with_name("cloud_two_lights.toml")  # a sun and a point light

LOD_TOLERANCES = (0.01, 0.02, 0.05)
# x = h / detail of the calibration's grids: from a voxel 1.5 details wide to one a quarter
DETAIL_RATIOS = (1.5, 1.0, 0.7, 0.5, 0.35, 0.25)
CALIBRATION_PPV = (0.5, 1.0, 2.0)
CALIBRATION_MAX_RESOLUTION = 320
# a grid's resolutions measured, over its own (down-sampled: render/resample.py; auto does
# not up-sample, docs/lod.md), and the pixels_per_voxel beside CALIBRATION_PPV its cheap frames take
GRID_RESOLUTIONS = (0.35, 0.5, 0.7, 1.0)
GRID_PPV = (3.0,)
GRIDS = ("grid", "core grid", "core grid, coarse", "smooth grid")  # the calibration's grid scenes (their own fit)
# the scenes the fit is made on (module doc); the sparse cumulus's errors are 10 to 30 times
# under what the others' fit predicts for its packing (the heap's, on black, are not), and
# fitted it pulls the model off the others by that much (docs/lod.md)
FITTED = ("cumulus", "explosion", "thin cloud", "thick cloud", "heap", "small explosion", "two lights", *GRIDS)
SMALL_COUNTS = {"sparse cumulus": 4000, "small explosion": 1000, "two lights": 15000}  # particles of the configs' small versions


def calibration_scenes() -> dict:
    """name -> Scene: clouds of the kinds auto meets, at small images: a few particles
    apart, thin and thick, a heap of many sizes, one before a sky at two distances, and the
    cloud bench's cumulus (configs/cumulus.toml at half its size), and the explosion bench's
    fireball (configs/explosion.toml at a quarter of its size), each also with fewer
    particles (SMALL_COUNTS: the tests' small versions of the configs), grids (the density
    of configs/grid.toml, the core bench's at 96^3 and 48^3, and a smooth blob at 64^3 on
    black, its detail a tenth of its box), and a cloud under a sun and a point light
    (configs/cloud_two_lights.toml with fewer particles)."""
    from skyfire.phenomena import Cloud
    from skyfire.render import Camera, DirectionalLight, Material, Scene, Volume
    tiny = Cloud(count=400, seed=5, bbox_min=(-1, 0, -1), bbox_max=(1, 1, 1), levels=3)
    heap = Cloud(count=3000, seed=2, bbox_min=(-2, 0, -2), bbox_max=(2, 1.6, 2))
    look = np.array([0.0, 0.45, 0.0])
    away = np.array([0.3, 0.35, -3.5]) / np.linalg.norm([0.3, 0.35, -3.5])
    sun = [DirectionalLight([0.5, -1, 0.3], [3, 3, 3])]

    def cloud(c, sigma_t, g=0.4):
        return Volume(c.metaballs(resolution=64), material=Material(sigma_t=sigma_t, albedo=0.9,
                                                                    phase={"type": "hg", "g": g}), name="cloud")

    def cam(dist, w=64, h=48, at=look):
        return Camera(at + away * dist, at, fov_y=40, width=w, height=h)

    from skyfire.phenomena.fields import fractal_blob

    from .bench import core_scene
    smooth = Volume(fractal_blob((64,) * 3, seed=3, roughness=0.05), [-1] * 3, [1] * 3,
                    Material(sigma_t=8.0, albedo=0.9, phase={"type": "hg", "g": 0.3}), name="smooth")
    return {"cumulus": config_scene(CUMULUS, 250, 212)[0], "explosion": config_scene(EXPLOSION, 125, 106)[0],
            "sparse cumulus": config_scene(CUMULUS, 125, 106, SMALL_COUNTS["sparse cumulus"])[0],
            "small explosion": config_scene(EXPLOSION, 125, 106, SMALL_COUNTS["small explosion"])[0],
            "grid": config_scene(GRID, 125, 106)[0], "core grid": core_scene(96, 125, 106),
            "core grid, coarse": core_scene(48, 125, 106),
            "smooth grid": Scene(Camera([0, 0, -4], [0, 0, 0], fov_y=30, width=125, height=106), [smooth],
                                 [DirectionalLight([0.3, -1, 0.2], [3, 3, 3])]),
            "two lights": config_scene(TWO_LIGHTS, 125, 106, SMALL_COUNTS["two lights"])[0],
            "thin cloud": Scene(cam(3.5), [cloud(tiny, 2.0)], sun),
            "thick cloud": Scene(cam(3.5), [cloud(tiny, 8.0)], sun),
            "heap": Scene(cam(7.5, 80, 56, np.array([0, 0.7, 0])), [cloud(heap, 20.0, 0.6)], sun,
                          background=[0, 0, 0]),
            "thin cloud before a sky": Scene(cam(3.5), [cloud(tiny, 2.0)], sun, background=[0.3, 0.4, 0.6]),
            "thin cloud before a sky, far": Scene(cam(10.0), [cloud(tiny, 2.0)], sun, background=[0.3, 0.4, 0.6])}


def config_scene(path, width: int, height: int, count: int | None = None):
    """The first frame's (Scene, RenderSettings) of the config at `path` at width x height
    pixels (the same view; built at that size: a bolt's width floor is a pixel's), each
    volume's particles at most `count` where given."""
    from skyfire.pipelines.config import load_config
    cfg = load_config(path)
    cam = cfg.data["camera"]
    cam["width"], cam["height"] = width, height
    for v in cfg.data["volumes"]:
        if count is not None and "count" in v:
            v["count"] = min(v["count"], count)
    return cfg.scene(1)


def measure(renderer, name: str, scene, args) -> list[dict]:
    """The calibration's frames of one scene (module doc): its error against its converged
    raytrace at each resolution (a provider's built at DETAIL_RATIOS, a grid down-sampled to
    GRID_RESOLUTIONS of its own) and setting."""
    from skyfire.render import RenderSettings, lod
    ref = renderer.render(scene, RenderSettings(method="raytrace", step=args.converged_step,
                                                shadow_step=args.converged_step)).rgba
    vol = scene.volumes[0]
    hd = lod.holds(vol, scene)
    w = lod.weights(scene, [0])[0]
    ext = float((vol.bbox_max - vol.bbox_min).max())
    knobs = [(ppv, 1.0, 1) for ppv in CALIBRATION_PPV + (() if lod.resolvable(vol) else GRID_PPV)]
    knobs += [(1.0, step, 1) for step in (0.5, 2.0)] + [(1.0, 1.0, 2)]
    points = []
    if lod.resolvable(vol):
        sizes = [ext / n for n in (int(np.ceil(ext / (x * hd.detail))) for x in DETAIL_RATIOS)
                 if n <= CALIBRATION_MAX_RESOLUTION]
    else:  # a grid down-sampled, and at its own voxels
        sizes = [lod.own_step(vol) / f for f in GRID_RESOLUTIONS]
    for size in sizes:
        v = lod.resized(vol, size)
        for ppv, step, spacing in knobs:
            settings = RenderSettings(pixels_per_voxel=ppv, step=step, shadow_spacing=spacing)
            err = rrms(renderer.render(dataclasses.replace(scene, volumes=[v]), settings).rgba, ref)
            h = float(v.voxel_size.max())
            points.append({"scene": name, "shape": [int(s) for s in v.dims], "h_over_detail": h / hd.detail,
                           "tau": hd.tau, "packing": hd.packing, "fineness": hd.fineness,
                           "emissive": hd.emissive, "given": hd.given, "point": hd.point,
                           "weight": w, "fitted": name in FITTED, "pixels_per_voxel": ppv, "step": step,
                           "shadow_spacing": spacing, "rrms": err,
                           "x": {k: float(x) for k, x in lod.term_lengths(
                               h, hd.detail, ppv, step, spacing, None if lod.resolvable(vol) else lod.own_step(vol)).items()}})
    print(f"{name}: detail {hd.detail:.4f}, tau {hd.tau:.3f}, packing {hd.packing:.3f}, weight {w:.3f}, "
          f"{len(points)} frames", flush=True)
    return points


def calibrate(renderer, args) -> dict:
    """The calibration (module doc); with args.grids_only the grid scenes alone, their
    terms fitted and the particles' kept from render/lod.py's MODEL."""
    from skyfire.render import lod
    scenes = {k: v for k, v in calibration_scenes().items() if k in GRIDS or not args.grids_only}
    points = [p for name, scene in scenes.items() for p in measure(renderer, name, scene, args)]
    model = dataclasses.replace(lod.MODEL if args.grids_only else fit([p for p in points if not p["given"]]),
                                **fit_grid([p for p in points if p["given"]]))
    for p in points:
        p["predicted"] = np.sqrt(p["weight"]) * float(model.volume_error(
            p["x"], lod.Holds(1.0, p["tau"], p["packing"], p["fineness"], p["emissive"], p["given"], p["point"])))

    def terms(t):
        return "{" + ", ".join(f'"{k}": ({c:.4g}, {e:.3g})' for k, (c, e) in t.items()) + "}"

    print(f"fitted: MODEL = ErrorModel(terms={terms(model.terms)}, beta={model.beta:.3g}, gamma={model.gamma:.3g}, "
          f"delta={model.delta:.3g}, glow={model.glow:.3g}, grid_terms={terms(model.grid_terms)}, "
          f"grid_beta={model.grid_beta:.3g}, grid_delta={model.grid_delta:.3g}, grid={model.grid:.3g}, "
          f"point={model.point:.3g}, margin={model.margin:.3g})")
    for name in dict.fromkeys(p["scene"] for p in points):
        ratio = [p["rrms"] / p["predicted"] for p in points if p["scene"] == name]
        print(f"{name}{'' if name in FITTED else ' (not fitted)'}: measured / predicted {min(ratio):.2f} to {max(ratio):.2f}")
    print(f"{'scene':<30} {'shape':<14} ppv  step spacing  measured  predicted")
    for p in points:
        print(f"{p['scene']:<30} {'x'.join(map(str, p['shape'])):<14} {p['pixels_per_voxel']:<4} {p['step']:<4} "
              f"{p['shadow_spacing']:<7}  {p['rrms'] * 100:6.2f} %  {p['predicted'] * 100:6.2f} %")
    from skyfire.pipelines.config import load_config
    cost = {}
    if not args.grids_only:
        cumulus, _ = load_config(CUMULUS).scene(1)
        cost = costs(renderer, cumulus, args.runs)
        print(f"costs on {CUMULUS.name} at its size ({args.runs} rounds in turns, medians): " + ", ".join(
            f"{k} {v:.3g}" for k, v in cost.items() if k != "cases"))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    report = {"model": dataclasses.asdict(model), "costs": cost, "points": points}
    (out / "lod_calibration.json").write_text(json.dumps(report, indent=2))
    return report


COST_CASES = ((256, 1.0, 1.0), (256, 2.0, 1.0), (256, 1.0, 2.0), (256, 1.0, 0.5), (160, 1.0, 1.0),
              (160, 2.0, 1.0), (350, 1.0, 1.0), (200, 1.5, 1.0))  # (resolution, pixels_per_voxel, step)


def costs(renderer, scene, rounds: int) -> dict:
    """render/lod.py's cost constants measured on `scene` (its one provider volume at
    COST_CASES' resolutions and settings, the cases in turns, `rounds` rounds after a
    warm-up, medians): straight lines through the stage times, upload per voxel, sweep
    per voxel and light, composite per sample at step 1 and off the voxel centres,
    relative to the sweep's."""
    from skyfire.render import RenderSettings, lod
    vol, cam = scene.volumes[0], scene.camera
    times = {c: [] for c in COST_CASES}
    work = {}
    for r in range(rounds + 1):
        for c in COST_CASES:
            v = lod.resized(vol, float((vol.bbox_max - vol.bbox_min).max()) / c[0])
            f = renderer.render(dataclasses.replace(scene, volumes=[v]), RenderSettings(pixels_per_voxel=c[1], step=c[2]))
            work[c] = lod.work(v, float(v.voxel_size.max()), lod.screen_area(v, cam), lod.pixel_footprint(v, cam),
                               (c[1], c[2], 1))
            if r:
                times[c].append(f.timings)
    med = {c: {k: float(np.median([t[k] for t in times[c]])) for k in ("upload", "sweep", "composite")}
           for c in COST_CASES}

    def slope(cases, x, stage):
        a = np.vstack([[x(c) for c in cases], np.ones(len(cases))]).T
        return float(np.linalg.lstsq(a, [med[c][stage] for c in cases], rcond=None)[0][0])

    at_centres = [c for c in COST_CASES if c[2] == 1.0]
    nlights = len(scene.direct_lights)
    sweep = slope(COST_CASES, lambda c: work[c][0] * nlights, "sweep")
    composite = slope(at_centres, lambda c: work[c][1], "composite")
    off = [c for c in COST_CASES if c[2] != 1.0]
    # off-centre cases: their composite over what the line at the centres gives their samples
    line = np.polyfit([work[c][1] for c in at_centres], [med[c]["composite"] for c in at_centres], 1)
    trilinear = float(np.median([(med[c]["composite"] - line[1]) / (line[0] * work[c][1]) for c in off]))
    return {"upload_s_per_voxel": slope(COST_CASES, lambda c: work[c][0], "upload"),
            "sweep_s_per_voxel_light": sweep, "composite_s_per_sample": composite,
            "SPLAT_COST": slope(COST_CASES, lambda c: work[c][0], "upload") / sweep,
            "COMPOSITE_COST": composite / sweep, "TRILINEAR_COST": trilinear,
            "cases": {f"{c[0]} ppv {c[1]} step {c[2]}": {"voxels": work[c][0], "samples": work[c][1], **med[c]}
                      for c in COST_CASES}}


def _lengths(pts: list[dict], names: list) -> np.ndarray:
    """(points, terms) float64: each point's x of each term (render/lod.py, term_lengths)."""
    return np.array([[p["x"][k] for k in names] for p in pts])


def _rss(x: np.ndarray, params: np.ndarray, n: int) -> np.ndarray:
    """(points,): the root sum of squares of the n terms c * x**p, params[:n] the log c and
    params[n:2 n] the p (a term whose x is 0 adds nothing)."""
    c, e = np.exp(params[:n]), params[n:2 * n]
    terms = (c * np.where(x > 0, x, 1.0) ** e) * (x > 0)
    return np.sqrt((terms ** 2).sum(1))


TERM_START, TERM_LOWER, TERM_UPPER = (np.log(0.05), 1.5), (-12.0, 0.5), (2.0, 3.0)  # (log c, p) of each term's fit


def _term_bounds(n: int, extra_start, extra_lower, extra_upper):
    return tuple(np.concatenate([np.full(n, a[0]), np.full(n, a[1]), b])
                 for a, b in ((TERM_START, extra_start), (TERM_LOWER, extra_lower), (TERM_UPPER, extra_upper)))


def fit(points: list[dict]):
    """The ErrorModel through the fitted points of volumes built from particles, its margin
    over all of them (module doc); its grid fields are render/lod.py's MODEL's (fit_grid
    fits them)."""
    from scipy.optimize import least_squares

    from skyfire.render.lod import MODEL
    names = list(points[0]["x"])
    n = len(names)

    def columns(pts):
        return (_lengths(pts, names), *(np.array([p[k] for p in pts], np.float64)
                                      for k in ("tau", "packing", "fineness", "emissive", "point", "weight", "rrms")))

    def predict(params, pts):
        x, tau, packing, fineness, emissive, point, w, _ = columns(pts)
        beta, gamma, delta, log_glow, log_point = params[2 * n:]
        return np.sqrt(w) * (1 + tau) ** beta * packing ** gamma * (fineness / 0.01) ** delta * \
            np.exp(log_glow * emissive + log_point * point) * _rss(x, params, n)

    fitted = [p for p in points if p["fitted"]]
    measured = columns(fitted)[-1]
    start, lower, upper = _term_bounds(n, [0.0] * 5, [-1.0, -2.0, -2.0, -3.0, -5.0], [2.0, 2.0, 2.0, 5.0, 5.0])
    res = least_squares(lambda q: np.log(predict(q, fitted)) - np.log(measured), start, bounds=(lower, upper))
    q = res.x.copy()

    def worst(family):
        """The largest measured / predicted of a family of points (1 where it has none)."""
        pts = [p for p in points if family(p)]
        return float(np.max(columns(pts)[-1] / predict(q, pts))) if pts else 1.0

    # a margin per family: particles, self-luminous particles (glow), under a point light (point)
    margin = worst(lambda p: not (p["emissive"] or p["point"]))
    q[-2] += np.log(worst(lambda p: p["emissive"] and not p["point"]) / margin)
    q[-1] += np.log(worst(lambda p: p["point"]) / margin)
    c, e = np.exp(q[:n]), q[n:2 * n]
    beta, gamma, delta, log_glow, log_point = map(float, q[2 * n:])
    return dataclasses.replace(MODEL, terms={k: (float(ci), float(ei)) for k, ci, ei in zip(names, c, e)}, beta=beta,
                               gamma=gamma, delta=delta, glow=float(np.exp(log_glow)), point=float(np.exp(log_point)),
                               margin=margin)


def fit_grid(points: list[dict]) -> dict:
    """render/lod.py's ErrorModel's grid fields through the grids' points: grid_terms (with
    "resample"), grid_beta and grid_delta by least squares on the logarithm, and grid, the
    margin that puts every point at or under its prediction."""
    from scipy.optimize import least_squares
    names = list(points[0]["x"])
    n = len(names)
    x = _lengths(points, names)
    tau, fineness, w, measured = (np.array([p[k] for p in points], np.float64)
                                  for k in ("tau", "fineness", "weight", "rrms"))

    def predict(q):
        return np.sqrt(w) * (1 + tau) ** q[-2] * (fineness / 0.01) ** q[-1] * _rss(x, q, n)

    start, lower, upper = _term_bounds(n, [0.0, 0.0], [-2.0, -2.0], [2.0, 2.0])
    q = least_squares(lambda q: np.log(predict(q)) - np.log(measured), start, bounds=(lower, upper)).x
    return {"grid_terms": {k: (float(np.exp(q[i])), float(q[n + i])) for i, k in enumerate(names)},
            "grid_beta": float(q[-2]), "grid_delta": float(q[-1]), "grid": float(np.max(measured / predict(q)))}


def run_lod(args) -> dict:
    """The bench (module doc): --calibrate fits the model instead."""
    from skyfire.render import Renderer, RenderSettings
    renderer = Renderer(args.device, keep_unchanged=False)
    print(f"device: {renderer.description}")
    if args.calibrate:
        return calibrate(renderer, args)
    w, h = 500, 424
    scene, settings = config_scene(args.config or CUMULUS, w, h)
    ref_px = lattice(w, h, args.reference_rays)
    ref = renderer.render(scene, RenderSettings(method="raytrace", step=args.converged_step,
                                                shadow_step=args.converged_step), pixels=ref_px).rgba
    # the config's own settings (an explosion's pixels_per_voxel 2) at each quality
    ways = [(q, dataclasses.replace(settings, quality=q)) for q in ("default", "high", "draft")]
    ways += [(f"auto {tol:g}", dataclasses.replace(settings, quality="auto", tolerance=tol)) for tol in LOD_TOLERANCES]
    rows = []
    # the ways take turns, args.runs rounds (the machine's speed drifts)
    timed = {name: [] for name, _ in ways}
    frames = {}
    for _ in range(args.runs):
        for name, s in ways:
            (t, f), = timed_frames(renderer, [scene], s, 1)
            timed[name].append(t["total"])
            frames[name] = f
    print(f"quality at {w}x{h}, {args.config or CUMULUS} (render only, median of {args.runs} frames each, in turns; "
          f"error against raytrace at step {args.converged_step} on {len(ref_px)} pixels):")
    print(f"  {'quality':<12} {'seconds':>8} {'error':>8} {'predicted':>9}  voxels       ppv  step spacing")
    for name, _ in ways:
        f = frames[name]
        lod = f.metadata.get("lod", {})
        used = {k: lod.get(k, f.metadata["settings"][k]) for k in ("pixels_per_voxel", "step", "shadow_spacing")}
        voxels = lod.get("voxels", int(sum(np.prod(v.shape) for v in scene.volumes)))
        row = {"quality": name, "seconds": float(np.median(timed[name])), "rrms": rrms(at_pixels(f.rgba, ref_px), ref),
               "predicted": lod.get("predicted_rrms"), "voxels": voxels, **used,
               "shapes": {k: v["shape"] for k, v in lod.get("volumes", {}).items()}}
        rows.append(row)
        pred = f"{row['predicted'] * 100:8.2f}%" if row["predicted"] is not None else " " * 9
        print(f"  {name:<12} {row['seconds']:8.3f} {row['rrms'] * 100:7.2f}% {pred}  {voxels:<12} "
              f"{used['pixels_per_voxel']:<4} {used['step']:<4} {used['shadow_spacing']}")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    report = {"device": renderer.description, "size": f"{w}x{h}", "rows": rows}
    if not args.no_chart:
        from .bench import chart
        report["chart"] = chart(renderer, scene, args, out / "cloud_speed_accuracy.png")
        plot_lod(report["chart"], rows, out / "lod_speed_accuracy.png", f"{w}x{h}", args.converged_step)
    (out / "lod.json").write_text(json.dumps(report, indent=2))
    print(f"wrote {out / 'lod.json'}" + ("" if args.no_chart else f" and {out / 'lod_speed_accuracy.png'}"))
    return report


def plot_lod(points: list[dict], rows: list[dict], png: Path, size: str, converged_step: float) -> None:
    """The chart's zbuffer and raytrace points (grey) with the quality rows on them."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(7.5, 4.8))
    for method, marker in (("zbuffer", "o"), ("raytrace", "s")):
        pts = [p for p in points if p["method"] == method]
        ax.scatter([p["seconds"] for p in pts], [p["rrms"] * 100 for p in pts], marker=marker, color="0.7",
                   label=f"{method}, the chart's settings")
    for r in rows:
        auto = r["quality"].startswith("auto")
        ax.scatter([r["seconds"]], [r["rrms"] * 100], marker="*" if auto else "D", s=90 if auto else 40,
                   color="tab:red" if auto else "tab:blue")
        ax.annotate(r["quality"], (r["seconds"], r["rrms"] * 100), fontsize=7, xytext=(4, 4), textcoords="offset points")
    ax.set_xscale("log")
    ax.set_xlabel(f"seconds per {size} frame (render, no export)")
    ax.set_ylabel(f"relative RMS error vs raytrace step {converged_step} (%)")
    ax.set_title("quality presets and auto (stars) on the speed-against-accuracy chart")
    ax.legend()
    fig.tight_layout()
    fig.savefig(png, dpi=120)
