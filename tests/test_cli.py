"""The `skyfire` command line: errors, info, bench wiring and an end-to-end render."""
import copy
import sys
import types

import numpy as np
import OpenImageIO as oiio
import pytest

from skyfire.pipelines.cli import main

from .test_config import BASE, write_config


def run(argv, capsys):
    """(exit status, stdout, stderr) of ``skyfire argv``."""
    status = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return status, out, err


def test_config_error_exits_2_without_traceback(tmp_path, capsys):
    data = copy.deepcopy(BASE)
    data["volumes"][0]["sigma_t"] = -1.0
    status, out, err = run(["render", write_config(tmp_path, data)], capsys)
    assert status == 2 and out == ""
    assert err.startswith("skyfire: error: ") and "scene.toml" in err and "'sigma_t'" in err
    assert "Traceback" not in err and err.count("\n") == 1


def test_bad_input_of_a_frame_fails_before_rendering(tmp_path, capsys):
    data = copy.deepcopy(BASE)
    data["volumes"][0]["file"] = "missing.npy"
    status, _, err = run(["render", write_config(tmp_path, data)], capsys)
    assert status == 2 and "'file'" in err and "missing.npy" in err


def test_existing_output_fails_before_rendering(tmp_path, capsys, monkeypatch):
    data = {**BASE, "animation": {"frames": "1-3"}}
    path = write_config(tmp_path / "cfg", data)
    monkeypatch.chdir(tmp_path)
    existing = tmp_path / "renders" / "f.02.exr"
    existing.parent.mkdir()
    existing.write_bytes(b"keep")
    # --out resolves against the working directory; frame 2's output is already there.
    status, _, err = run(["render", path, "--out", "renders/f.##.exr"], capsys)
    assert status == 2 and str(existing) in err and "--overwrite" in err
    assert existing.read_bytes() == b"keep"
    assert sorted(p.name for p in existing.parent.iterdir()) == ["f.02.exr"]


def test_frames_outside_a_still(tmp_path, capsys):
    status, _, err = run(["render", write_config(tmp_path), "--frames", "2-3"], capsys)
    assert status == 2 and "--frames 2-3" in err and "still" in err


def test_bad_method_is_a_usage_error(tmp_path, capsys):
    with pytest.raises(SystemExit) as e:
        main(["render", str(write_config(tmp_path)), "--method", "path"])
    assert e.value.code == 2 and "--method" in capsys.readouterr().err


def test_info_lists_devices_and_the_default(capsys):
    status, out, _ = run(["info"], capsys)
    assert status == 0
    devices = [line for line in out.splitlines() if line[2:3].isdigit()]
    assert devices and sum(line.startswith("*") for line in devices) == 1


def test_info_without_an_opencl_platform(capsys, monkeypatch):
    import pyopencl
    monkeypatch.setattr(pyopencl, "get_platforms", lambda: [])
    status, out, err = run(["info"], capsys)
    assert status == 2 and out == ""
    assert err.startswith("skyfire: error: no OpenCL platform found") and "Traceback" not in err


def test_bench_is_wired_to_its_module(capsys, monkeypatch):
    calls = []
    fake = types.ModuleType("skyfire.pipelines.bench")
    fake.main = lambda argv: calls.append(argv) or 0
    monkeypatch.setitem(sys.modules, "skyfire.pipelines.bench", fake)
    assert run(["bench", "core", "--quick"], capsys)[0] == 0
    assert calls == [["core", "--quick"]]


def test_bench_without_its_module(capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "skyfire.pipelines.bench", None)  # import fails as if absent
    status, _, err = run(["bench", "core"], capsys)
    assert status == 2 and "skyfire.pipelines.bench" in err and "not available" in err


def test_render_end_to_end(tmp_path, capsys, monkeypatch):
    """Needs the real renderer (raises NotImplementedError until the core lands)."""
    data = copy.deepcopy(BASE)
    data["render"] = {"method": "zbuffer"}
    data["output"] = {"png": True}
    data["animation"] = {"frames": "1-2"}
    path = write_config(tmp_path / "cfg", data)
    monkeypatch.chdir(tmp_path)
    status, out, _ = run(["render", path, "--out", "out/e.####.exr", "--method", "raytrace"], capsys)
    assert status == 0
    lines = out.splitlines()
    assert len(lines) == 4 and all(" s)" in line for line in lines[:2])
    assert lines[2].startswith("2 frames: 2 rendered, 0 skipped (complete), 0 failed")
    assert lines[3].startswith("time per frame by stage: scene ")
    for frame, line in zip((1, 2), lines):
        exr = tmp_path / "out" / f"e.{frame:04d}.exr"
        assert line.startswith(f"frame {frame}: {exr}")
        inp = oiio.ImageInput.open(str(exr))
        spec, rgba = inp.spec(), inp.read_image("float")
        inp.close()
        assert rgba.shape == (12, 16, 4)
        assert spec.getattribute("skyfire:frame") == frame
        assert spec.getattribute("skyfire:method") == "raytrace"  # --method beat [render]
        assert spec.getattribute("skyfire:used:composite") is None  # raytrace composites nothing
        assert rgba[6, 8, 3] > 0.5 and rgba[0, 0, 3] < 0.05  # the blob covers the centre only
        assert np.all(rgba[..., :3] <= rgba[..., 3:] * 1e3)  # finite, no stray light
        assert exr.with_suffix(".png").exists()
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == \
        ["e.0001.exr", "e.0001.png", "e.0002.exr", "e.0002.png"]
    # A second run skips the complete frames; --overwrite renders again.
    status, out, _ = run(["render", path, "--out", "out/e.####.exr", "--method", "raytrace"], capsys)
    assert status == 0 and out.splitlines()[0] == "2 of 2 frames complete (skipped)"
    assert "2 frames: 0 rendered, 2 skipped (complete), 0 failed" in out
    assert run(["render", path, "--out", "out/e.####.exr", "--overwrite", "--frames", "2"], capsys)[0] == 0
    # [render] method zbuffer this time: the header says how "auto" composited and shaded
    inp = oiio.ImageInput.open(str(tmp_path / "out" / "e.0002.exr"))
    spec = inp.spec()
    inp.close()
    assert spec.getattribute("skyfire:method") == "zbuffer"
    assert (spec.getattribute("skyfire:used:composite"), spec.getattribute("skyfire:used:shading")) == ("slices", "ray")


def test_a_still_cloud_is_splatted_and_swept_once(tmp_path, capsys, monkeypatch):
    data = copy.deepcopy(BASE)
    data["volumes"] = [{"type": "cloud", "count": 200, "seed": 3, "bbox_min": [-1.0, -1.0, -1.0],
                        "bbox_max": [1.0, 1.0, 1.0], "resolution": 24, "sigma_t": 4.0}]
    data["animation"] = {"frames": "1-3"}
    path = write_config(tmp_path / "cfg", data)
    monkeypatch.chdir(tmp_path)
    status, out, _ = run(["render", path, "--out", "out/c.####.exr"], capsys)
    assert status == 0
    first, *later = out.splitlines()[:3]
    assert first.endswith(" s)") and len(later) == 2
    assert all(line.endswith(" s, 1 grid kept, shadows kept)") for line in later)
