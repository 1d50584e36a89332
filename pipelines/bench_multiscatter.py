"""``skyfire bench multiscatter``: single scattering, the multiple-scattering octaves and the
attenuation curve against full multiple scattering (Mitsuba 3, render/multiscatter.py).

Three clouds (multiscatter_scenes): a smooth sun-lit blob, a dense back-lit cloud and the
cumulus of configs/cumulus.toml splatted into a grid, each on a 96^3 grid at 128x96-ish
pixels, lit by the sun alone (no ambient: the ambient term is what multiple scattering
replaces). Mitsuba's volpath with unlimited depth renders each through skyfire's own
pixel centres (pipelines/mitsuba_reference.py), cached in --out (minutes each on 2 cores),
its noise measured from independent passes.
"""
from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

REFERENCE_GRID = 96          # voxels a side of the reference clouds
REFERENCE_SIZE = (128, 96)   # pixels of the blob and the back-lit cloud


def blob_scene(width: int, height: int, n: int = REFERENCE_GRID):
    """A smooth sun-lit blob: an ellipsoid whose density falls linearly from 2 at its centre
    to 0 at its edge (optical radius 13 across its middle), HG g = 0.5, albedo 0.95, the sun
    over the camera's shoulder."""
    from skyfire.phenomena.fields import fractal_blob
    from skyfire.render import Camera, DirectionalLight, Material, Scene, Volume
    vol = Volume(fractal_blob((n, n, n), roughness=0.0), [-1, -1, -1], [1, 1, 1],
                 Material(sigma_t=16.0, albedo=0.95, phase={"type": "hg", "g": 0.5}), name="blob")
    return Scene(Camera([0, 0.3, -3.5], [0, 0, 0], fov_y=40, width=width, height=height), [vol],
                 [DirectionalLight([0.4, -0.7, 0.6], [3, 3, 3])])


def backlit_scene(width: int, height: int, n: int = REFERENCE_GRID):
    """A dense back-lit cloud: the benchmark's fractal blob (bench core) with sigma_t 40,
    HG g = 0.8, albedo 0.95, the sun behind it and a little above, shining toward the
    camera (the silver lining is single scattering's; the glow through the body is not)."""
    from skyfire.phenomena.fields import fractal_blob
    from skyfire.render import Camera, DirectionalLight, Material, Scene, Volume
    vol = Volume(fractal_blob((n, n, n), seed=1), [-1, -1, -1], [1, 1, 1],
                 Material(sigma_t=40.0, albedo=0.95, phase={"type": "hg", "g": 0.8}), name="backlit")
    return Scene(Camera([0, 0.3, -3.5], [0, 0, 0], fov_y=40, width=width, height=height), [vol],
                 [DirectionalLight([0.25, -0.3, -1.0], [3, 3, 3])])


# The cumulus at a quarter of its size (sigma_t 60 -> 15: the same grid in a box a quarter
# as large, seen from the same place): at full size its columns reach an optical depth of
# 166 and Mitsuba's paths take hours to converge on 2 cores (256 samples on 30 pixels: 42 s
# and 67 % noise); at a quarter, minutes.
CUMULUS_SCALE = 0.25


def cumulus_scene(width: int, height: int, n: int = REFERENCE_GRID):
    """configs/cumulus.toml's cloud splatted into a grid of n voxels along its longest side
    (its particles' grid, as zbuffer renders it), its material with sigma_t times
    CUMULUS_SCALE and its sun, no ambient or background, the camera's aspect kept at
    `width` pixels across."""
    from skyfire.pipelines.bench import CUMULUS
    from skyfire.pipelines.config import load_config
    from skyfire.render import Camera, Scene, Volume, DirectionalLight
    config = load_config(str(CUMULUS))
    table = next(t for t in config.data["volumes"] if t.get("type") == "cloud")
    table["resolution"] = n
    base, _ = config.scene(1)
    cloud = base.volumes[0]
    material = dataclasses.replace(cloud.material, sigma_t=cloud.material.sigma_t * CUMULUS_SCALE)
    grid = Volume(cloud.density_array(), cloud.bbox_min, cloud.bbox_max, material, cloud.rotation, name="cumulus")
    cam = base.camera
    h = max(1, round(width * cam.height / cam.width)) if height is None else height
    return Scene(Camera(cam.position, cam.look_at, cam.up, cam.fov_y, width, h), [grid],
                 [l for l in base.lights if isinstance(l, DirectionalLight)])


SCENES = {"blob": blob_scene, "backlit": backlit_scene, "cumulus": cumulus_scene}

# pixels on each cloud where the reference is traced (a lattice): the cumulus's paths cost
# several times the others' (its grid reaches an optical depth of 18 a voxel)
REFERENCE_PIXELS = {"blob": 400, "backlit": 400, "cumulus": 150}
# samples per pixel of each full multiple-scattering reference: about 3 % noise per pixel
# (median) on these pixels (measured: docs/multiscatter.md); the back-lit cloud's paths
# must cross it to reach the eye, the cumulus's NEE crosses a grid of optical depth 18 a voxel
REFERENCE_SPP = {"blob": 4096, "backlit": 8192, "cumulus": 4096}


def reference_pixels(renderer, scene, count: int) -> np.ndarray:
    """(n, 2) float32 pixel centres on a lattice over the image where the cloud is (single
    scattering's alpha above 1 %), about `count` of them: pixels of background are 0 in
    every renderer, and the reference costs per pixel."""
    from skyfire.pipelines.bench import lattice
    from skyfire.render import RenderSettings
    cam = scene.camera
    alpha = renderer.render(scene, RenderSettings()).rgba[..., 3]
    cover = float((alpha > 0.01).mean())
    px = lattice(cam.width, cam.height, int(count / max(cover, 1e-3)))
    return px[alpha[px[:, 1].astype(int), px[:, 0].astype(int)] > 0.01]


def with_attenuation(scene, scale: float, exponent: float):
    """The scene with every material's attenuation curve (the paper's artist handle on
    self-shadowing) set to scale * density ** exponent."""
    from skyfire.render import Attenuation
    vols = [dataclasses.replace(v, material=dataclasses.replace(v.material, attenuation=Attenuation(scale, exponent)))
            for v in scene.volumes]
    return dataclasses.replace(scene, volumes=vols)


class Case:
    """One reference cloud: its scene, pixels, Mitsuba reference (mean (n, 3), standard error,
    seconds) and a renderer of its own, which keeps the cloud's texture and light sweep
    while only the shading changes (a fit renders each cloud hundreds of times)."""

    def __init__(self, name, scene, pixels, reference, error, seconds, cached, renderer):
        self.name, self.scene, self.pixels = name, scene, pixels
        self.reference, self.error, self.seconds, self.cached = reference, error, seconds, cached
        self.renderer = renderer

    @property
    def noise(self) -> float:
        from skyfire.pipelines.mitsuba_reference import noise_rrms
        return noise_rrms(self.reference, self.error)

    def render(self, settings, scene=None):
        """zbuffer's Frame of the cloud (or of `scene`, the cloud changed)."""
        return self.renderer.render(scene or self.scene, settings)

    def at_pixels(self, frame) -> np.ndarray:
        from skyfire.pipelines.bench import at_pixels
        return at_pixels(frame.rgba, self.pixels)[:, :3]

    def rrms(self, settings, scene=None) -> float:
        """zbuffer's relative RMS error against full multiple scattering, on the pixels."""
        from skyfire.render.metrics import relative_rms
        return relative_rms(self.at_pixels(self.render(settings, scene)), self.reference)

    def measure(self, settings, scene=None, runs: int = 3) -> dict:
        """rrms, the total-brightness ratio (sum of the pixels over the reference's sum) and
        the median frame seconds of `runs` renders at the reference's view."""
        from skyfire.render.metrics import relative_rms
        frames = [self.render(settings, scene) for _ in range(runs)]
        img = self.at_pixels(frames[0])
        return {"rrms": relative_rms(img, self.reference), "brightness": float(img.sum() / self.reference.sum()),
                "frame_s": float(np.median([f.timings["total"] for f in frames]))}


def cases(args) -> list[Case]:
    """The reference clouds, their Mitsuba references made (or read from --out/multiscatter)."""
    from skyfire.pipelines import mitsuba_reference as mr
    from skyfire.render import Renderer
    folder = Path(args.out) / "multiscatter"
    out = []
    for name, make in SCENES.items():
        renderer = Renderer(args.device)
        scene = make(*REFERENCE_SIZE)
        choose = lambda: reference_pixels(renderer, scene, REFERENCE_PIXELS[name])  # noqa: B023 (called at once)
        px, mean, error, seconds, cached = mr.cached_render(folder, name, scene, choose, -1, REFERENCE_SPP[name])
        out.append(Case(name, scene, px, mean, error, seconds, cached, renderer))
        c = out[-1]
        print(f"{name}: Mitsuba volpath, unlimited depth, {REFERENCE_SPP[name]} samples on {len(px)} pixels "
              f"({'cached' if cached else 'rendered'}, {seconds:.0f} s): noise {c.noise * 100:.1f} % relative RMS")
    return out


def fit(objective, starts, bounds) -> tuple[np.ndarray, float]:
    """The minimum of objective(x) over the box `bounds` ((lo, hi) per coordinate) by
    Nelder-Mead from each start (x clipped into the box)."""
    from scipy.optimize import minimize
    lo, hi = np.array(bounds, np.float64).T
    best = None
    for x0 in starts:
        r = minimize(lambda x: objective(np.clip(x, lo, hi)), x0, method="Nelder-Mead",
                     options={"xatol": 2e-3, "fatol": 1e-5, "maxfev": 250})
        if best is None or r.fun < best[1]:
            best = (np.clip(r.x, lo, hi), float(r.fun))
    return best


def rms_over(cases, error_of) -> float:
    """The RMS over the clouds of each one's relative RMS error (what the fits minimise)."""
    return float(np.sqrt(np.mean([error_of(c) ** 2 for c in cases])))


def conventions(args, blob: Case) -> dict:
    """Mitsuba's single scattering (volpath, max_depth 2) against skyfire's converged raytrace
    of the same grid on the blob's pixels: the two set up alike agree within the noise."""
    from skyfire.pipelines import mitsuba_reference as mr
    from skyfire.render import RenderSettings
    from skyfire.render.metrics import relative_rms
    _, mean, error, seconds, cached = mr.cached_render(Path(args.out) / "multiscatter", "blob-single", blob.scene,
                                                    blob.pixels, 2, 4096)
    traced = blob.renderer.render(blob.scene, RenderSettings(method="raytrace", raytrace_density="grid", step=0.5,
                                                             shadow_step=0.5), pixels=blob.pixels).rgba
    row = {"rrms": relative_rms(traced, mean), "noise": mr.noise_rrms(mean, error), "seconds": seconds}
    print(f"conventions: Mitsuba's single scattering (max_depth 2, 4096 samples, {seconds:.0f} s) against skyfire's "
          f"raytrace on the blob's pixels: {row['rrms'] * 100:.2f} % relative RMS, its noise {row['noise'] * 100:.2f} %")
    return row


def frame_times(args, ways: dict) -> dict:
    """configs/cumulus.toml's frame (500x424, its 256-voxel grid; every frame computed anew,
    as in an animation) for each of `ways` (name -> (settings change, scene change or None)),
    shaded per ray (its default) and per voxel, all in turns frame by frame (the machine's
    speed drifts): median seconds of each."""
    from skyfire.pipelines.bench import CUMULUS
    from skyfire.pipelines.config import load_config
    from skyfire.render import Renderer
    scene, settings = load_config(str(CUMULUS)).scene(1)
    renderer = Renderer(args.device, keep_unchanged=False)
    runs = {f"{shading}, {name}": (dataclasses.replace(settings, shading=shading, **change),
                                   scene if change_scene is None else change_scene(scene))
            for shading in ("ray", "voxel") for name, (change, change_scene) in ways.items()}
    for s, sc in runs.values():
        renderer.render(sc, s)  # builds
    times = {k: [] for k in runs}
    for _ in range(args.runs):
        for k, (s, sc) in runs.items():
            times[k].append(renderer.render(sc, s).timings["total"])
    return {k: float(np.median(v)) for k, v in times.items()}


WAYS = ("single scattering", "attenuation curve", "octaves")  # the rows of the report and chart
FIT_BOUNDS = [(0.0, 1.0)] * 3 + [(0.0, 2.0)]  # a, b, c, d


def run_multiscatter(args) -> dict:
    """The report: per cloud, the reference's noise and zbuffer's error (relative RMS and the
    total-brightness ratio) against full multiple scattering and its frame time, for single
    scattering, the attenuation curve (its scale and exponent fitted to all three clouds, the
    best one setting of the paper's handle does) and the octaves at their defaults; the
    octaves' a, b, c, d refitted to the three clouds (the defaults' source) and to each alone
    (what the model can do at best); the cumulus's full frame time with and without them;
    the chart."""
    import json
    from skyfire.render import MultipleScattering, RenderSettings
    from skyfire.render import multiscatter as ms
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    cs = cases(args)
    report = {"device": cs[0].renderer.description, "conventions": conventions(args, cs[0]),
              "references": {c.name: {"pixels": len(c.pixels), "samples_per_pixel": REFERENCE_SPP[c.name],
                                      "seconds": c.seconds, "noise_rrms": c.noise} for c in cs}}
    n = args.octaves or ms.FITTED_OCTAVES
    octaves = lambda x: RenderSettings(multiple_scattering=MultipleScattering(n, *(float(v) for v in x)))
    single = RenderSettings()
    defaults = MultipleScattering(ms.FITTED_OCTAVES)
    fitted = (ms.FITTED_A, ms.FITTED_B, ms.FITTED_C, ms.FITTED_D)
    joint, _ = fit(lambda x: rms_over(cs, lambda c: c.rrms(octaves(x))), [fitted, (0.8, 0.6, 0.5, 0.25)], FIT_BOUNDS)
    alone = {c.name: fit(lambda x: c.rrms(octaves(x)), [tuple(joint)], FIT_BOUNDS)[0] for c in cs}  # noqa: B023
    curve, _ = fit(lambda y: rms_over(cs, lambda c: c.rrms(single, with_attenuation(c.scene, *y))),
                   [(0.5, 1.0), (0.3, 0.7)], [(0.0, 1.0), (0.2, 2.0)])
    report["fit"] = {"octaves": n, "abcd": joint.tolist(), "per_cloud": {k: v.tolist() for k, v in alone.items()},
                     "attenuation": {"scale": float(curve[0]), "exponent": float(curve[1])},
                     "defaults": defaults.as_dict()}
    abcd = lambda x: f"a {x[0]:.3f}, b {x[1]:.3f}, c {x[2]:.3f}, d {x[3]:.3f}"
    print(f"fitted to the three clouds, {n} octaves: {abcd(joint)} (the defaults: {ms.FITTED_OCTAVES} octaves, "
          f"{abcd(fitted)}); each cloud alone: " + "; ".join(f"{k} ({abcd(x)})" for k, x in alone.items()))
    print(f"attenuation curve fitted to the three clouds: scale {curve[0]:.3f}, exponent {curve[1]:.3f}")
    rows = {}
    for c in cs:
        m = {"single scattering": c.measure(single, runs=args.runs),
             "attenuation curve": c.measure(single, with_attenuation(c.scene, *curve), runs=args.runs),
             "octaves": c.measure(RenderSettings(multiple_scattering=defaults), runs=args.runs),
             "octaves fitted to this cloud": c.measure(octaves(alone[c.name]), runs=1)}
        # the reference's noise adds to every error in quadrature: without it
        rows[c.name] = {**m, "noise": c.noise,
                        "rrms_less_noise": {k: float(np.sqrt(max(v["rrms"] ** 2 - c.noise ** 2, 0.0)))
                                            for k, v in m.items()}}
    report["clouds"] = rows
    report["frame_s"] = frame_times(args, {
        "single": ({}, None), "octaves": ({"multiple_scattering": defaults}, None),
        "curve": ({}, lambda sc: with_attenuation(sc, *curve))})
    print(f"\nagainst full multiple scattering (Mitsuba 3 volpath, unlimited depth), {REFERENCE_SIZE[0]}x"
          f"{REFERENCE_SIZE[1]} views of {REFERENCE_GRID}^3 grids: relative RMS error (less the reference's noise in "
          f"quadrature) / total brightness ratio / frame ms at that view, median of {args.runs}:")
    names = [*WAYS, "octaves fitted to this cloud"]
    print(f"  {'cloud':<9}{'noise':>7}" + "".join(f"{w:>34}" for w in names))
    for name, row in rows.items():
        print(f"  {name:<9}{row['noise'] * 100:6.1f}%" + "".join(
            f"{row[w]['rrms'] * 100:11.1f}% ({row['rrms_less_noise'][w] * 100:4.1f}%) {row[w]['brightness']:5.2f}x "
            f"{row[w]['frame_s'] * 1e3:5.0f} ms" for w in names))
    t = report["frame_s"]
    print(f"cumulus frame (500x424, configs/cumulus.toml, everything computed each frame, the ways in turns), median "
          f"of {args.runs}: " + ", ".join(f"{k} {v * 1e3:.0f} ms" for k, v in t.items()))
    for shading in ("ray", "voxel"):
        extra = t[f"{shading}, octaves"] / t[f"{shading}, single"] - 1
        print(f"  shaded per {shading}: the octaves cost {extra * 100:+.1f} % frame time")
    halved = all(r["octaves"]["rrms"] <= 0.5 * r["single scattering"]["rrms"] for r in rows.values())
    report["targets"] = {
        "octaves at least halve single scattering's error on every cloud": halved,
        "under 10 % on every cloud": all(r["octaves"]["rrms"] < 0.1 for r in rows.values()),
        "under 10 % on every cloud less the reference's noise": all(r["rrms_less_noise"]["octaves"] < 0.1
                                                                    for r in rows.values()),
        "under 20 % more frame time (the cumulus, shaded per ray)": t["ray, octaves"] <= 1.2 * t["ray, single"],
        "under 20 % more frame time (the cumulus, shaded per voxel)": t["voxel, octaves"] <= 1.2 * t["voxel, single"]}
    for k, ok in report["targets"].items():
        print(f"target: {k}: {'met' if ok else 'NOT met'}")
    plot(report, out / "multiscatter.png")
    (out / "multiscatter.json").write_text(json.dumps(report, indent=2))
    print(f"wrote {out / 'multiscatter.json'} and {out / 'multiscatter.png'}")
    return report


def plot(report: dict, png: Path) -> None:
    """Error per cloud and way (bars), and the cumulus's frame time per way."""
    from skyfire.pipelines.bench import pyplot
    plt = pyplot()
    fig, (ax, at) = plt.subplots(1, 2, figsize=(11, 4.2), gridspec_kw={"width_ratios": [2, 1.2]})
    clouds = list(report["clouds"])
    width = 0.8 / len(WAYS)
    for i, way in enumerate(WAYS):
        errs = [report["clouds"][c][way]["rrms"] * 100 for c in clouds]
        bars = ax.bar(np.arange(len(clouds)) + (i - (len(WAYS) - 1) / 2) * width, errs, width, label=way)
        ax.bar_label(bars, labels=[f"{e:.0f}%\n{report['clouds'][c][way]['brightness']:.2f}x"
                                   for e, c in zip(errs, clouds)], fontsize=7)
    noise = [report["clouds"][c]["noise"] * 100 for c in clouds]
    ax.scatter(np.arange(len(clouds)), noise, marker="_", s=400, color="k", label="reference noise", zorder=3)
    ax.set_xticks(np.arange(len(clouds)), clouds)
    ax.margins(y=0.12)  # room for the bars' labels
    ax.set_ylabel("relative RMS error vs full multiple scattering (%)")
    ax.set_title("zbuffer against Mitsuba 3 volpath (unlimited depth); labels: error, brightness ratio", fontsize=9)
    ax.legend(fontsize=8)
    t = report["frame_s"]
    at.bar(range(len(t)), [v * 1e3 for v in t.values()], color=["C0", "C2", "C1"] * 2)
    at.set_xticks(range(len(t)), [k.replace(", ", "\n") for k in t], fontsize=8)
    at.set_ylabel("ms per frame")
    at.set_title("cumulus 500x424, shaded per ray / voxel", fontsize=9)
    fig.tight_layout()
    fig.savefig(png, dpi=120)
