"""`skyfire bench paper` and `bench scaling`: the table beside the paper's is built from the
benches' reports as they say, and the scaling scenes change exactly one thing (the numbers
themselves are the benches' business: machines are noisy)."""
import json
import math

import numpy as np
import pytest

from skyfire.pipelines import bench, bench_paper
from skyfire.pipelines.config import load_config

from .test_bench import SMALL_CLOUD


def test_each_scaling_axis_changes_only_itself():
    base = load_config(bench.CUMULUS)
    volume, camera = base.data["volumes"][0], base.data["camera"]
    cases = {"particles": (1234, lambda d: d["volumes"][0]["count"] == 1234),
             "resolution": (96, lambda d: d["volumes"][0]["resolution"] == 96),
             "pixels": ((320, 240), lambda d: (d["camera"]["width"], d["camera"]["height"]) == (320, 240))}
    for axis, (value, changed) in cases.items():
        data = bench_paper.scaling_config(base, axis, value).data
        assert changed(data)
        assert data["lights"] == base.data["lights"]
        others = {k: v for k, v in data["volumes"][0].items() if k not in ("count", "resolution")}
        assert others == {k: v for k, v in volume.items() if k not in ("count", "resolution")}
    assert base.data["volumes"][0] == volume and base.data["camera"] == camera  # the base is not changed


def test_suns_share_the_one_suns_irradiance_at_one_elevation():
    base = load_config(bench.CUMULUS)
    sun = next(l for l in base.data["lights"] if l["type"] == "directional")
    data = bench_paper.scaling_config(base, "suns", 5).data
    suns = [l for l in data["lights"] if l["type"] == "directional"]
    assert len(suns) == 5
    assert np.sum([s["irradiance"] for s in suns], axis=0) == pytest.approx(sun["irradiance"])
    d = np.array([s["direction"] for s in suns])
    assert np.linalg.norm(d, axis=1) == pytest.approx(1.0)
    assert -d[:, 1] == pytest.approx(math.sin(math.radians(bench_paper.SUN_ELEVATION)))
    assert len({tuple(np.round(x, 6)) for x in d}) == 5  # five directions, not one five times
    assert [l for l in data["lights"] if l["type"] != "directional"] == \
        [l for l in base.data["lights"] if l["type"] != "directional"]


def _report(device: str, scale: float) -> dict:
    """A bench report as run() writes it, its times `scale` times 1 s and 2 s."""
    row = lambda s: {"zbuffer": {"upload": s, "export": 0.5 * s, "total": 2 * s}, "raytrace_frame_s": 100 * s,
                     "speedup": 50.0, "rrms_vs_converged": 0.015}
    return {"device": device, "sizes": {"500x424": row(scale), "1600x1200": row(2 * scale)}}


def test_paper_table_from_the_benches_reports(tmp_path, capsys):
    for i, name in enumerate(("cloud", "lightning", "explosion")):
        (tmp_path / f"{name}.json").write_text(json.dumps(_report("test device", 0.01 * (i + 1))))
    import argparse
    report = bench_paper.run_paper(argparse.Namespace(out=str(tmp_path)))
    rows = {(r["scene"], r["size"]): r for r in report["rows"]}
    assert set(rows) == set(bench_paper.PAPER)
    cloud = rows[("cloud", "500x424")]
    assert cloud["paper_speedup"] == pytest.approx(7200 / 11.4)
    assert cloud["render_s"] == pytest.approx(0.01 * 1.5) and cloud["with_export_s"] == pytest.approx(0.02)
    explosion = rows[("explosion", "1600x1200")]
    assert explosion["raytrace_s"] == pytest.approx(100 * 0.06) and explosion["count"] == 13_896
    table = (tmp_path / "paper.md").read_text()
    assert table.count("\n| ") == 7 and "test device" in table  # header and six rows
    assert "| cloud | 500x424 | 75,290 | 11.4 s | 2.0 h | 632x | 15 ms | 20 ms | 1.0 s | 50x | 1.5 % |" in table
    assert table in capsys.readouterr().out


def test_scaling_bench_times_both_methods_and_fits_their_growth(tmp_path, monkeypatch, capsys):
    config = tmp_path / "cloud.toml"
    config.write_text(SMALL_CLOUD.replace("[[lights]]", "width = 48\nheight = 40\n[[lights]]", 1))
    monkeypatch.setattr(bench_paper, "CUMULUS", config)
    monkeypatch.setattr(bench_paper, "SCALING", {"suns": (1, 2, 4)})
    out = tmp_path / "bench"
    assert bench.main(["scaling", "--runs", "1", "--raytrace-stride", "4", "--out", str(out)]) == 0
    report = json.loads((out / "scaling.json").read_text())
    points = report["axes"]["suns"]["points"]
    assert [p["value"] for p in points] == [1, 2, 4]
    assert all(p["zbuffer_s"] > 0 and p["raytrace_s"] > 0 for p in points)
    fit = report["axes"]["suns"]["exponent"]
    x, t = np.log([1, 2, 4]), np.log([p["raytrace_s"] for p in points])
    assert fit["raytrace"] == pytest.approx(np.polyfit(x, t, 1)[0])
    assert "suns: time grows as suns^" in capsys.readouterr().out
    assert (out / "scaling.png").stat().st_size > 10_000
