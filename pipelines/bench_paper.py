"""``skyfire bench paper`` and ``skyfire bench scaling``: the paper's timing table beside
ours, and how the cost of each method grows with what a scene holds.

``bench paper`` puts the paper's table (section 4: a Pentium III with a GeForce3 against
Mental Ray) beside the rows ``bench cloud``, ``bench lightning`` and ``bench explosion``
measure on this machine: each row's time rendered and with its EXR export, raytrace's time
at matched sampling, their ratio, and the error against a converged raytrace. It reads
those benches' reports (``cloud.json``, ... in --out) where they are, and runs the
benches that are missing (minutes each). It writes ``paper.md`` and ``paper.json``.

``bench scaling`` renders the cumulus (configs/cumulus.toml) with one thing changed at a
time: its particle count, its grid's resolution, the image's size, the number of suns.
For each it times ``zbuffer`` frames (render only, median of --runs) and ``raytrace``
frames at matched sampling (every --raytrace-stride th row, scaled: module doc of
skyfire.pipelines.bench), fits the exponent of a power law to each (time ~ x^k) and charts
both on log-log axes (``scaling.png``, ``scaling.json``).
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import math
from pathlib import Path

import numpy as np

from .bench import CUMULUS, lattice, matched_raytrace, raytrace_frame

# section 4 of the paper: (scene, size) -> (particles or segments, this method s, ray tracing s)
PAPER = {
    ("cloud", "500x424"): (75_290, 11.4, 2 * 3600.0),
    ("lightning", "500x424"): (287, 0.1, 16.0),
    ("explosion", "500x424"): (13_896, 2.1, 3600.0),
    ("cloud", "1600x1200"): (75_290, 11.5, 20 * 3600.0),
    ("lightning", "1600x1200"): (287, 0.1, 100.0),
    ("explosion", "1600x1200"): (13_896, 2.2, 10 * 3600.0),
}
PAPER_MACHINE = "Pentium III 933 MHz, GeForce3; ray tracing: Mental Ray (the explosion a separate program)"

# bench scaling: the cumulus's value of each axis is the middle point of its sweep
SCALING = {
    "particles": (9_411, 18_823, 37_645, 75_290, 150_580),
    "resolution": (96, 128, 192, 256, 320),
    "pixels": ((250, 212), (500, 424), (1000, 848), (1600, 1200), (2400, 1800)),
    "suns": (1, 2, 4, 8, 16),
}
SUN_ELEVATION = 40.0  # degrees: the suns of the 'suns' axis stand around the cloud at one elevation


def run_paper(args) -> dict:
    """The paper's table beside this machine's rows (module doc)."""
    from . import bench
    out = Path(args.out)
    reports = {}
    for name in ("cloud", "lightning", "explosion"):
        path = out / f"{name}.json"
        if not path.is_file():
            print(f"no {path}: running `skyfire bench {name}`")
            run_args = argparse.Namespace(**vars(args))
            run_args.config = str(bench.CONFIGS[name])
            run_args.raytrace_stride = bench.EXPLOSION_STRIDE if name == "explosion" else 1
            bench.BENCHES[name](run_args)
        reports[name] = json.loads(path.read_text())
    rows = []
    for (name, size), (count, paper_s, paper_rt_s) in PAPER.items():
        ours = reports[name]["sizes"][size]
        t = ours["zbuffer"]
        rows.append({"scene": name, "size": size, "count": count, "paper_s": paper_s, "paper_raytrace_s": paper_rt_s,
                     "paper_speedup": paper_rt_s / paper_s, "render_s": t["total"] - t["export"],
                     "with_export_s": t["total"], "raytrace_s": ours["raytrace_frame_s"],
                     "speedup": ours["speedup"], "rrms_vs_converged": ours["rrms_vs_converged"]})
    device = reports["cloud"]["device"]
    lines = [f"Paper: {PAPER_MACHINE}. Ours: {device}.", "",
             "| scene | size | particles / segments | paper | paper ray tracing | paper ratio | ours rendered "
             "| ours with export | our raytrace | our ratio | our error |", "|---" * 11 + "|"]
    for r in rows:
        lines.append(f"| {r['scene']} | {r['size']} | {r['count']:,} | {r['paper_s']:g} s | {_duration(r['paper_raytrace_s'])} "
                     f"| {r['paper_speedup']:,.0f}x | {r['render_s'] * 1e3:.0f} ms | {r['with_export_s'] * 1e3:.0f} ms "
                     f"| {_duration(r['raytrace_s'])} | {r['speedup']:,.0f}x | {r['rrms_vs_converged'] * 100:.1f} % |")
    text = "\n".join(lines) + "\n"
    print(text)
    out.mkdir(parents=True, exist_ok=True)
    (out / "paper.md").write_text(text)
    report = {"device": device, "paper_machine": PAPER_MACHINE, "rows": rows}
    (out / "paper.json").write_text(json.dumps(report, indent=2))
    print(f"wrote {out / 'paper.md'} and {out / 'paper.json'}")
    return report


def _duration(s: float) -> str:
    """Seconds as a person reads them: ms, s, min or h."""
    if s < 1:
        return f"{s * 1e3:.0f} ms"
    if s < 120:
        return f"{s:.1f} s"
    if s < 7200:
        return f"{s / 60:.0f} min"
    return f"{s / 3600:.1f} h"


def scaling_config(config, axis: str, value):
    """config (the cumulus's) with `axis` set to `value` (SCALING's axes)."""
    data = json.loads(json.dumps(config.data))  # a deep copy of plain TOML data
    if axis == "particles":
        data["volumes"][0]["count"] = int(value)
    elif axis == "resolution":
        data["volumes"][0]["resolution"] = int(value)
    elif axis == "pixels":
        data["camera"]["width"], data["camera"]["height"] = value
    elif axis == "suns":
        sun = next(l for l in data["lights"] if l["type"] == "directional")
        el = math.radians(SUN_ELEVATION)
        suns = [{"type": "directional", "irradiance": [c / value for c in sun["irradiance"]],
                 "direction": [-math.cos(el) * math.cos(a), -math.sin(el), math.cos(el) * math.sin(a)]}
                for a in np.linspace(0.0, 2 * math.pi, int(value), endpoint=False) + 0.3]
        data["lights"] = [l for l in data["lights"] if l["type"] != "directional"] + suns
    else:
        raise ValueError(f"unknown scaling axis {axis!r}; one of {list(SCALING)}")
    return dataclasses.replace(config, data=data)


def axis_value(axis: str, value) -> float:
    """The number a point of `axis` is plotted and fitted at (pixels: width times height)."""
    return float(value[0] * value[1]) if axis == "pixels" else float(value)


def run_scaling(args) -> dict:
    """Cost against particles, resolution, pixels and suns, both methods (module doc)."""
    from skyfire.pipelines.config import load_config
    from skyfire.render import Renderer
    from .bench import timed_frames
    config = load_config(CUMULUS)
    renderer = Renderer(args.device, keep_unchanged=False)
    print(f"device: {renderer.description}")
    stride = args.raytrace_stride
    report = {"device": renderer.description, "raytrace_stride": stride, "axes": {}}
    for axis, values in SCALING.items():
        points = []
        for value in values:
            scene, settings = scaling_config(config, axis, value).scene(1)
            (t, frame), = timed_frames(renderer, [scene], settings, args.runs)
            raytrace = matched_raytrace(settings)
            renderer.render(scene, raytrace, pixels=lattice(scene.camera.width, scene.camera.height, 16))  # builds it
            rt = raytrace_frame(renderer, scene, raytrace, 1, stride)
            points.append({"value": value, "x": axis_value(axis, value), "zbuffer_s": t["total"], "raytrace_s": rt,
                           "zbuffer_stages_s": t})
            print(f"{axis} {value}: zbuffer {t['total'] * 1e3:.0f} ms, raytrace {_duration(rt)} "
                  f"({rt / t['total']:.0f}x)")
        x = np.log([p["x"] for p in points])
        fit = {m: float(np.polyfit(x, np.log([p[f"{m}_s"] for p in points]), 1)[0]) for m in ("zbuffer", "raytrace")}
        print(f"{axis}: time grows as {axis}^{fit['zbuffer']:.2f} (zbuffer) and ^{fit['raytrace']:.2f} (raytrace)")
        report["axes"][axis] = {"points": points, "exponent": fit}
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "scaling.json").write_text(json.dumps(report, indent=2))
    scaling_chart(report, out / "scaling.png")
    print(f"wrote {out / 'scaling.json'} and {out / 'scaling.png'}")
    return report


def scaling_chart(report: dict, png: Path) -> None:
    """A log-log panel per axis: both methods' frame time against the axis's value."""
    from .bench import pyplot
    plt = pyplot()
    fig, axes = plt.subplots(1, len(report["axes"]), figsize=(4 * len(report["axes"]), 3.6))
    for ax, (axis, row) in zip(np.atleast_1d(axes), report["axes"].items()):
        x = [p["x"] for p in row["points"]]
        for method, style in (("zbuffer", "o-"), ("raytrace", "s--")):
            ax.loglog(x, [p[f"{method}_s"] for p in row["points"]], style,
                      label=f"{method} (^{row['exponent'][method]:.2f})")
        ax.set_xlabel("pixels" if axis == "pixels" else axis)
        ax.set_ylabel("seconds a frame")
        ax.legend(fontsize=8)
        ax.grid(True, which="both", alpha=0.3)
    fig.suptitle(f"cumulus, one thing changed at a time ({report['device'].split('  ')[0]})", fontsize=9)
    fig.tight_layout()
    fig.savefig(png, dpi=110)
    plt.close(fig)
