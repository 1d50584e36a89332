"""`skyfire bench core` end to end on a small grid and small frames: it runs, reports every
stage, ratio, error and target, and charts them (the numbers themselves are the bench's
business, not a test's: machines are noisy)."""
import json
import sys

import numpy as np
import pytest

from skyfire.pipelines import bench

# a cloud small enough for a bench's every measurement in seconds
SMALL_CLOUD = """
[camera]
position = [0.0, 0.5, -4.0]
look_at = [0.0, 0.5, 0.0]
[[lights]]
type = "directional"
direction = [0.3, -1.0, 0.4]
irradiance = [3.0, 3.0, 3.0]
[[volumes]]
type = "cloud"
count = 300
seed = 2
bbox_min = [-1.0, 0.0, -1.0]
bbox_max = [1.0, 1.0, 1.0]
resolution = 32
sigma_t = 4.0
"""


def test_core_bench_reports_every_number(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(bench, "SIZES", ((50, 42), (160, 120)))
    out = tmp_path / "bench"
    assert bench.main(["core", "--size", "16", "--runs", "1", "--raytrace-runs", "1", "--reference-rays", "40",
                       "--out", str(out)]) == 0
    report = json.loads((out / "core.json").read_text())
    assert set(report["sizes"]) == {"50x42", "160x120"}
    for row in report["sizes"].values():
        assert set(row["zbuffer"]) == {"upload", "sweep", "composite", "export", "total"}
        assert row["zbuffer"]["total"] == pytest.approx(sum(v for k, v in row["zbuffer"].items() if k != "total"))
        assert row["raytrace_frame_s"] > 0 and row["speedup"] > 0
        assert 0 <= row["rrms_vs_converged"] < 1 and np.isfinite(row["shadow_spacing_2"]["rrms_vs_converged"])
    # zbuffer: 4 pixels_per_voxel x 3 steps, and 3 other ways at 2 of them; raytrace: 2 steps
    methods = [p["method"] for p in report["chart"]]
    assert methods.count("zbuffer") == 18 and methods.count("raytrace") == 2
    assert len(report["targets"]) == 4
    # two interpenetrating volumes, and the same apart
    overlap = report["overlap"]
    assert overlap["zbuffer"]["sweep"] > 0 and overlap["zbuffer_apart"]["sweep"] > 0
    assert overlap["raytrace_frame_s"] > 0 and overlap["speedup"] > 0 and 0 <= overlap["rrms_vs_converged"] < 1
    printed = capsys.readouterr().out
    for target in report["targets"]:
        assert f"target: {target}: " in printed
    assert (out / "core_speed_accuracy.png").stat().st_size > 10_000


def test_chart_needs_the_real_matplotlib(monkeypatch, capsys):
    """colour-science leaves stand-ins for a missing matplotlib in sys.modules: the bench
    must see through them and name the package to install."""
    from unittest import mock

    from skyfire.pipelines.cli import main
    monkeypatch.setitem(sys.modules, "matplotlib", mock.MagicMock())
    with pytest.raises(ModuleNotFoundError) as e:
        bench.pyplot()
    assert e.value.name == "matplotlib"
    monkeypatch.setattr(bench, "BENCHES", {"core": lambda args: bench.pyplot()})
    assert main(["bench", "core"]) == 2
    err = capsys.readouterr().err
    assert "'matplotlib'" in err and "pip install matplotlib" in err


def test_cloud_bench_times_built_and_kept_textures(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(bench, "SIZES", ((50, 42), (160, 120)))
    config = tmp_path / "cloud.toml"
    config.write_text(SMALL_CLOUD)
    out = tmp_path / "bench"
    assert bench.main(["cloud", "--config", str(config), "--runs", "1", "--raytrace-runs", "1",
                       "--reference-rays", "40", "--out", str(out)]) == 0
    report = json.loads((out / "cloud.json").read_text())
    assert report["generation_s"] > 0
    for row in report["sizes"].values():
        assert row["zbuffer"]["upload"] > 0 and row["speedup"] > 0
        # against the particles themselves and against their grid
        grid = row["grid_reference"]
        assert grid["raytrace_frame_s"] > 0 and 0 <= grid["rrms_vs_converged"] < row["rrms_vs_converged"] < 1
        kept = row["kept"]
        assert kept["raytrace_frame_s"] > 0
        for way in ("sun_moving", "camera_moving"):
            assert set(kept[way]) == {"upload", "sweep", "composite", "total"}
    # the grid's resolution at RESOLUTION_FACTORS of the config's 32, each timed and compared
    rows = report["resolution"]
    assert [r["resolution"] for r in rows] == [round(32 * f) for f in bench.RESOLUTION_FACTORS]
    for r in rows:
        assert max(r["grid"]) == r["resolution"] and r["speedup"] > 0 and r["raytrace_frame_s"] > 0
        assert 0 <= r["rrms_vs_converged"] < 1
    printed = capsys.readouterr().out
    assert "sun moving" in printed and "camera moving" in printed
    assert "cloud resolution 28 (grid 28x14x28)" in printed
    assert "raytrace of the particles themselves" in printed and "raytrace of the grid" in printed
    # the texture is kept in both, the shadows only under the still sun
    assert "textures kept 1, shadows kept False" in printed and "textures kept 1, shadows kept True" in printed


def test_explosion_bench_times_an_animation_and_strided_raytrace(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(bench, "SIZES", ((40, 34), (96, 80)))
    still = tmp_path / "boom.toml"
    still.write_text("""
[camera]
position = [0.0, 0.3, -6.0]
look_at = [0.0, 0.2, 0.0]
[render]
background = [0.3, 0.35, 0.45]
[[lights]]
type = "directional"
direction = [0.5, -0.8, 0.4]
irradiance = [4.0, 3.8, 3.5]
[[volumes]]
type = "explosion"
count = 200
seed = 3
noise_octaves = 2
time_offset = 0.4
resolution = 24
""")
    anim = tmp_path / "boom_anim.toml"
    anim.write_text('include = "boom.toml"\n[animation]\nframes = "1-3"\n')
    out = tmp_path / "bench"
    assert bench.main(["explosion", "--config", str(still), "--animation", str(anim), "--runs", "1",
                       "--raytrace-runs", "1", "--reference-rays", "30", "--out", str(out)]) == 0
    report = json.loads((out / "explosion.json").read_text())
    assert report["particles"] == 200 and report["generation_s"] > 0 and report["frame_scene_s"] > 0
    for row in report["sizes"].values():
        assert row["zbuffer"]["upload"] > 0 and row["speedup"] > 0 and row["grid_reference"]["speedup"] > 0
    animation = report["animation"]
    assert animation["frames"] == 3 and animation["size"] == "96x80"
    assert animation["frame_s"] > 0 and animation["render_only_frame_s"] > 0
    assert {"scene", "upload", "sweep", "composite", "export"} <= set(animation["stages_per_frame_s"])
    # the shot's error frame by frame (frames spread geometrically: all three of a 3-frame shot)
    assert animation["error_frames"] == [1, 2, 3] and animation["error_size"] == "40x34"
    assert len(animation["rrms_vs_converged"]) == 3 and all(0 < e < 1 for e in animation["rrms_vs_converged"])
    assert [r["resolution"] for r in report["resolution"]] == [round(24 * f) for f in bench.RESOLUTION_FACTORS]
    assert len(report["targets"]) == 5
    printed = capsys.readouterr().out
    assert "target: the animated frames' relative RMS error under 2 % (the worst of 3 at 40x34): " in printed
    assert "target: an animated frame at 96x80 under 0.1 s with export: " in printed
    assert "explosion resolution 18 (grid 18x18x18)" in printed


def test_strided_raytrace_frames_scale_to_the_whole_frame(renderer, monkeypatch):
    # every 4th row of a frame, scaled by 4: the rays traced are those rows', whole
    from skyfire.render import Camera, RenderSettings, Scene
    traced = []
    render = renderer.render
    monkeypatch.setattr(renderer, "render", lambda *a: traced.append(a[2]) or render(*a))
    scene = Scene(Camera([0, 0, -4], [0, 0, 0], width=10, height=9))
    assert bench.raytrace_frame(renderer, scene, RenderSettings(method="raytrace"), 1, stride=4) >= 0
    np.testing.assert_array_equal(np.unique(traced[0][:, 1]), [2.5, 6.5])
    assert len(traced[0]) == 20 and set(traced[0][:, 0]) == set(np.arange(10) + 0.5)


@pytest.mark.parametrize("name", ["lightning", "storm"])
def test_bolt_benches_report_the_targets_and_the_bolts_errors(tmp_path, monkeypatch, capsys, name):
    # the benches of configs/lightning.toml and storm.toml on small frames (the storm's
    # cloud and bolt at small grids): every number, the targets, the bolt's errors
    monkeypatch.setattr(bench, "SIZES", ((40, 32), (96, 72)))
    config = tmp_path / f"{name}.toml"
    text = (bench.CONFIGS[name]).read_text().replace("resolution = 256", "resolution = 24") \
        .replace("resolution = 192", "resolution = 24").replace("count = 75290", "count = 300")
    config.write_text(text)
    out = tmp_path / "bench"
    assert bench.main([name, "--config", str(config), "--runs", "1", "--raytrace-runs", "1", "--reference-rays",
                       "30", "--out", str(out)]) == 0
    report = json.loads((out / f"{name}.json").read_text())
    errors = report["bolt_errors"]
    assert 0.5 < errors["flux_over_raytrace"] < 2 and np.isfinite(errors["rrms_blocks"])
    assert report["segments"] and (report["point_lights"] > 0) == (name == "storm")
    target = "under 20 ms rendered" if name == "lightning" else "under 0.3 s with export"
    assert any(target in t for t in report["targets"])
    printed = capsys.readouterr().out
    assert "segments themselves" in printed and "flux" in printed


def test_stability_bench_writes_its_table_and_pictures(renderer, tmp_path, monkeypatch, capsys):
    import skyfire.render
    from skyfire.pipelines import stability
    monkeypatch.setattr(skyfire.render, "Renderer", lambda device: renderer)  # programs built once
    monkeypatch.setattr(stability, "CASES", {k: stability.CASES[k] for k in ("grazing-sun", "density-1e6")})
    monkeypatch.setitem(stability.SIZES, "small", stability.Size(24, 20, 12, 6))
    assert bench.main(["stability", "--stability-size", "small", "--out", str(tmp_path), "--pictures", "1",
                       "--reference-rays", "200"]) == 0
    table = (tmp_path / "stability.md").read_text().splitlines()
    rows = [line.split(" | ") for line in table[2:]]
    assert [r[0] for r in rows] == ["| grazing-sun"] * 4 + ["| density-1e6"] * 4 + ["| orbit, 6 frames"] * 2 + \
        ["| sun, 6 frames"] * 2
    assert rows[4][-1] == "FAIL |"  # black where single scattering is not, at every quality (docs/accuracy.md)
    report = json.loads((tmp_path / "stability.json").read_text())
    orbit = report["temporal"]["orbit"]
    assert set(orbit["ways"]) == {"axes switched (before)", "axes blended"} and len(orbit["raytrace_change"]) == 5
    assert (tmp_path / "stability_density-1e6.png").stat().st_size > 1000
    assert "pictures of density-1e6" in capsys.readouterr().out
