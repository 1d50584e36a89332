"""Frame sequences: a keyframed animation end to end, resume (after a kill too), skip,
stale and overwrite, the Python API on a function of time, Dask, previews and movies."""
import copy
import io
import json
import os
import signal
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import OpenImageIO as oiio
import pytest

from skyfire.pipelines import render_sequence
from skyfire.pipelines.cli import main
from skyfire.pipelines.config import load_config
from skyfire.pipelines.export import read_header
from skyfire.pipelines.sequence import Progress, FrameResult
from skyfire.render import Camera, DirectionalLight, Frame, Material, Scene, Volume

from .test_config import BASE, blob, write_config

REPO = Path(__file__).resolve().parents[1]


def shot(folder: Path, frames: str = "1-3", render: dict | None = None, **output) -> Path:
    """A tiny keyframed shot: the camera moves (linear), the sun brightens (smooth), the
    medium thins (hold); float EXRs, so frames compare bit for bit."""
    data = copy.deepcopy(BASE)
    data["animation"] = {"frames": frames, "fps": 12.0}
    data["camera"]["position"] = {"keys": [[1, [0.0, 0.0, -4.0]], [3, [1.0, 0.5, -4.0]]]}
    data["lights"][0]["irradiance"] = {"keys": [[1, 3.0], [3, 6.0]], "interp": "smooth"}
    data["volumes"][0]["sigma_t"] = {"keys": [[1, 8.0], [2, 4.0]], "interp": "hold"}
    data["output"] = {"path": "out/shot.%04d.exr", "dtype": "float", **output}
    if render:
        data["render"] = render
    return write_config(folder, data, name="shot.toml")


def pixels(path) -> np.ndarray:
    inp = oiio.ImageInput.open(str(path))
    assert inp is not None, oiio.geterror()
    out = inp.read_image("float")
    inp.close()
    return out


def test_keyframed_animation_end_to_end(tmp_path, renderer):
    path = shot(tmp_path)
    summary = render_sequence(path, renderer=renderer, progress="quiet")
    assert summary.rendered == [1, 2, 3] and not summary.skipped and not summary.failed
    out = tmp_path / "out"
    assert sorted(p.name for p in out.iterdir()) == ["shot.0001.exr", "shot.0002.exr", "shot.0003.exr"]
    config = load_config(path)
    for frame, position, irradiance, sigma_t in ((1, [0, 0, -4], 3.0, 8.0), (2, [0.5, 0.25, -4], 4.5, 4.0),
                                                  (3, [1, 0.5, -4], 6.0, 4.0)):
        scene, settings = config.scene(frame)
        assert scene.lights[0].irradiance.tolist() == [irradiance] * 3
        assert scene.volumes[0].material.sigma_t == sigma_t
        header = read_header(out / f"shot.{frame:04d}.exr")
        assert header["skyfire:frame"] == frame and header["skyfire:time"] == pytest.approx((frame - 1) / 12)
        assert header["skyfire:fps"] == 12.0 and header["skyfire:config_hash"] == config.hash()
        assert header["skyfire:camera:position"] == pytest.approx(position)
        assert header["skyfire:method"] == "zbuffer" and header["skyfire:version"]
        assert len(header["chromaticities"]) == 8 and len(header["worldToCamera"]) == 16
        # the file holds what the renderer renders for that frame
        np.testing.assert_array_equal(pixels(out / f"shot.{frame:04d}.exr"), renderer.render(scene, settings).rgba)


def test_skip_stale_foreign_and_overwrite(tmp_path, renderer):
    path = shot(tmp_path)
    render_sequence(path, renderer=renderer, progress="quiet")
    out = tmp_path / "out"
    first = pixels(out / "shot.0002.exr")
    again = render_sequence(path, renderer=renderer, progress="quiet")
    assert again.skipped == [1, 2, 3] and again.rendered == []
    # a changed config: every frame is out of date, rendered again and replaced
    path.write_text(path.read_text().replace("fov_y", "fov_y").replace("width = 16", "width = 16\nfov_y = 40.0"))
    stale = render_sequence(path, renderer=renderer, progress="quiet", frames="2-3")
    assert stale.stale == [2, 3] and stale.rendered == [2, 3]
    assert not np.array_equal(pixels(out / "shot.0002.exr"), first)
    # a frame some other config (or nobody) wrote is not replaced without --overwrite
    (out / "shot.0001.exr").write_bytes(b"someone else's")
    with pytest.raises(FileExistsError, match="shot.0001.exr already exists and is not a frame of"):
        render_sequence(path, renderer=renderer, progress="quiet")
    assert (out / "shot.0001.exr").read_bytes() == b"someone else's"
    forced = render_sequence(path, renderer=renderer, progress="quiet", overwrite=True)
    assert forced.rendered == [1, 2, 3]
    # nor is a frame of another config writing to the same files, even out of date
    other = path.with_name("other.toml")
    other.write_text(path.read_text().replace("fov_y = 40.0", "fov_y = 41.0"))
    with pytest.raises(FileExistsError, match="not a frame of .*other.toml"):
        render_sequence(other, renderer=renderer, progress="quiet")
    # a PNG asked for later: the frames without one are rendered again
    path.write_text(path.read_text().replace('dtype = "float"', 'dtype = "float"\npng = true'))
    assert render_sequence(path, renderer=renderer, progress="quiet").rendered == [1, 2, 3]


def _cli(*args) -> list[str]:
    return [sys.executable, "-m", "skyfire", "render", *map(str, args)]


def test_resume_after_a_kill(tmp_path, renderer):
    path = shot(tmp_path, frames="1-8")
    out = tmp_path / "out"
    # an interrupted write of an earlier run, which a killed process could not remove
    out.mkdir()
    leftover = out / f".shot.0008.{'ab' * 16}.tmp.exr"
    leftover.write_bytes(b"partial")
    run = subprocess.Popen(_cli(path), stdout=subprocess.PIPE, text=True, cwd=tmp_path)
    line = run.stdout.readline()
    assert line.startswith("frame 1: "), line
    run.send_signal(signal.SIGKILL)
    run.wait(30)
    run.stdout.close()
    done = sorted(p.name for p in out.glob("shot.*.exr"))
    assert 1 <= len(done) < 8  # killed mid-sequence
    assert all(read_header(out / name) is not None for name in done)  # every visible frame complete
    summary = render_sequence(path, renderer=renderer, progress="quiet")
    assert summary.skipped == list(range(1, len(done) + 1)) and summary.rendered == list(range(len(done) + 1, 9))
    assert sorted(p.name for p in out.iterdir()) == [f"shot.{f:04d}.exr" for f in range(1, 9)]  # nothing partial
    # the frames equal an uninterrupted render's
    render_sequence(path, out=tmp_path / "whole" / "shot.####.exr", renderer=renderer, progress="quiet")
    for f in range(1, 9):
        np.testing.assert_array_equal(pixels(out / f"shot.{f:04d}.exr"), pixels(tmp_path / "whole" / f"shot.{f:04d}.exr"))


def test_sigterm_removes_the_frame_being_written(tmp_path):
    path = shot(tmp_path, frames="1-200")
    run = subprocess.Popen(_cli(path), stdout=subprocess.PIPE, text=True, cwd=tmp_path)
    assert run.stdout.readline().startswith("frame 1: ")
    run.send_signal(signal.SIGTERM)
    assert run.wait(30) == 128 + signal.SIGTERM
    run.stdout.close()
    names = [p.name for p in (tmp_path / "out").iterdir()]
    assert names and all(n.startswith("shot.") and n.endswith(".exr") for n in names)  # no temporary file


def test_a_sequence_of_a_function_of_time(tmp_path, renderer):
    """The per-phenomenon API animated: a function returns each frame's scene."""
    calls, sigma_t = [], [8.0]

    def scene_at(time):
        calls.append(time)
        if time == 0.5:
            raise RuntimeError("no scene at half a second")
        cam = Camera([np.sin(time), 0.0, -4.0], [0, 0, 0], width=16, height=12)
        return Scene(cam, [Volume(blob(), [-1, -1, -1], [1, 1, 1], Material(sigma_t=sigma_t[0]))],
                     [DirectionalLight([0, -1, 0], 3.0)])

    summary = render_sequence(scene_at, "1-4", tmp_path / "f.$F4.exr", fps=4.0, renderer=renderer, progress="quiet")
    assert summary.rendered == [1, 2, 4] and list(summary.failed) == [3]
    assert "RuntimeError: no scene at half a second" in summary.failed[3]
    assert calls == [0.0, 0.25, 0.5, 0.75]
    assert read_header(tmp_path / "f.0002.exr")["skyfire:config"].endswith("scene_at")
    # a rerun hashes each frame's scene: complete frames are skipped
    again = render_sequence(scene_at, range(1, 3), tmp_path / "f.$F4.exr", fps=4.0, renderer=renderer,
                            progress="quiet")
    assert again.skipped == [1, 2] and again.rendered == []
    # a changed scene: out of date, rendered again, each scene made once
    sigma_t[0], calls[:] = 4.0, []
    changed = render_sequence(scene_at, range(1, 3), tmp_path / "f.$F4.exr", fps=4.0, renderer=renderer,
                              progress="quiet")
    assert changed.stale == changed.rendered == [1, 2] and calls == [0.0, 0.25]


def test_dask_local_cluster_renders_frames_equal_to_serial(tmp_path, renderer):
    path = shot(tmp_path, frames="1-4")
    serial = render_sequence(path, renderer=renderer, progress="quiet")
    lines = io.StringIO()
    parallel = render_sequence(path, out=tmp_path / "dask" / "shot.####.exr", workers=2, progress="lines",
                               stream=lines)
    assert parallel.rendered == serial.rendered == [1, 2, 3, 4] and not parallel.failed
    assert sorted(line.split(" (")[0] for line in lines.getvalue().splitlines()) == \
        [f"frame {f}: {tmp_path / 'dask' / f'shot.{f:04d}.exr'}" for f in range(1, 5)]
    for f in range(1, 5):
        np.testing.assert_array_equal(pixels(tmp_path / "dask" / f"shot.{f:04d}.exr"),
                                      pixels(tmp_path / "out" / f"shot.{f:04d}.exr"))


def _flaky_scene(marker: str, always_fails: float):
    def scene_at(time):
        if time == always_fails:
            raise RuntimeError("this frame never renders")
        if time == 0.0 and not os.path.exists(marker):
            Path(marker).touch()
            raise RuntimeError("fails once")
        return Scene(Camera([0, 0, -4.0], [0, 0, 0], width=8, height=6),
                     [Volume(blob(5), [-1, -1, -1], [1, 1, 1], Material(sigma_t=4.0))], [DirectionalLight([0, -1, 0])])
    return scene_at


def test_dask_retries_a_failed_frame_and_reports_one_that_keeps_failing(tmp_path, monkeypatch):
    from distributed import LocalCluster
    import skyfire.render.renderer
    from skyfire.pipelines import sequence
    # the worker runs in this process (processes=False): count the renderers it builds
    built, init = [], skyfire.render.renderer.Renderer.__init__
    monkeypatch.setattr(sequence, "_RENDERERS", {})
    monkeypatch.setattr(skyfire.render.renderer.Renderer, "__init__",
                        lambda self, *a, **k: built.append(1) or init(self, *a, **k))
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=False, dashboard_address=None) as cluster:
        summary = render_sequence(_flaky_scene(str(tmp_path / "failed-once"), 1.0), "1-3", tmp_path / "f.####.exr",
                                  fps=1.0, scheduler=cluster.scheduler_address, retries=1, progress="quiet")
    assert summary.rendered == [1, 3]  # frame 1 failed once, its retry rendered it
    assert list(summary.failed) == [2] and "this frame never renders" in summary.failed[2]
    assert "after 1 retries" in summary.failed[2]
    assert len(built) == 1  # one context and its kernels for every frame (and retry) the worker ran


def test_movie_of_the_sequence_and_previews(tmp_path, renderer, capsys, monkeypatch):
    imageio_ffmpeg = pytest.importorskip("imageio_ffmpeg")
    from skyfire.pipelines import sequence
    monkeypatch.setitem(sequence._RENDERERS, None, renderer)  # the CLI's renderer: the suite's
    path = shot(tmp_path, movie=True)
    summary = render_sequence(path, progress="quiet")
    assert summary.movie == tmp_path / "out" / "shot.mp4"
    assert sum(1 for _ in imageio_ffmpeg.read_frames(str(summary.movie))) == 1 + 3  # metadata, then the frames
    assert main(["preview", str(path), "--frame", "2", "--size", "8"]) == 0
    png = tmp_path / "out" / "shot.preview.png"
    assert capsys.readouterr().out.startswith(f"{png} (1 frame)")
    assert pixels(png).shape == (6, 8, 3)
    assert main(["preview", str(path), "--every", "1", "--size", "8"]) == 0  # contact sheet: 2x2 tiles
    assert pixels(png).shape == (2 * 6 + 4, 2 * 8 + 4, 3)
    assert main(["preview", str(path), "--movie", "--size", "8"]) == 0
    assert (tmp_path / "out" / "shot.preview.mp4").exists()
    assert main(["preview", str(path), "--out", str(png)]) == 2  # an --out file is kept without --overwrite


def test_progress_bar_and_lines():
    stream = io.StringIO()
    bar = Progress("bar", 2, "shot.toml", stream)
    bar.done(FrameResult(1, [Path("a.exr")], {"render": 0.5}))
    bar.close()
    assert "shot.toml" in stream.getvalue() and "1/2" in stream.getvalue() and "frame 1" in stream.getvalue()
    stream = io.StringIO()
    Progress("auto", 2, "shot.toml", stream).done(FrameResult(1, [Path("a.exr")], {"render": 0.5}, ["1 grid kept"]))
    assert stream.getvalue() == "frame 1: a.exr (0.50 s, 1 grid kept)\n"  # not a terminal: a line per frame
    stream = io.StringIO()
    Progress("quiet", 2, "shot.toml", stream).done(FrameResult(1, [Path("a.exr")], {}))
    assert stream.getvalue() == ""


def test_unwritable_output_folder_is_reported_before_rendering(tmp_path, capsys):
    path = shot(tmp_path)
    (tmp_path / "taken").write_text("a file")
    status = main(["render", str(path), "--out", str(tmp_path / "taken" / "f.####.exr")])
    assert status == 1 and "cannot be written" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_python_m_skyfire_and_help():
    for args in ([], ["render"], ["preview"], ["validate"]):
        done = subprocess.run([sys.executable, "-m", "skyfire", *args, "--help"], capture_output=True, text=True)
        assert done.returncode == 0 and "usage: skyfire" in done.stdout


def test_an_aov_the_renderer_does_not_make_stops_the_render(tmp_path, capsys, monkeypatch, renderer):
    from skyfire.pipelines import sequence
    monkeypatch.setitem(sequence._RENDERERS, None, renderer)
    monkeypatch.setattr(renderer, "render", lambda *a, **k: Frame(np.zeros((12, 16, 4), np.float32)))
    status = main(["render", str(shot(tmp_path, aovs=["depth"]))])
    err = capsys.readouterr().err
    assert status == 2 and "aovs asks for ['depth'], which this frame does not have" in err
    assert not (tmp_path / "out").exists() or not list((tmp_path / "out").iterdir())


def test_rendered_aovs_add_up_to_the_beauty(tmp_path, renderer):
    """The renderer's layers: beauty = scatter + emission + background * transmittance,
    alpha = 1 - transmittance, depth finite where the opacity passes 0.5; and the shot
    writes them into its EXR as compositors name them."""
    path = shot(tmp_path, frames="1", render={"background": [0.2, 0.3, 0.5]},
                aovs=["emission", "scatter", "transmittance", "depth"])
    scene, settings = load_config(path).scene(1)
    frame = renderer.render(scene, settings, aovs=True)
    aovs = frame.aovs
    rgb = aovs["scatter"] + aovs["emission"] + scene.background.astype(np.float32) * aovs["transmittance"]
    np.testing.assert_allclose(frame.rgba[..., :3], rgb, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(frame.rgba[..., 3:], 1 - aovs["transmittance"], atol=1e-6)
    assert np.all(np.isfinite(aovs["depth"][frame.rgba[..., 3] > 0.5]))
    assert main(["render", str(path), "--quiet"]) == 0
    exr = next((tmp_path / "out").glob("*.exr"))
    names = oiio.ImageInput.open(str(exr)).spec().channelnames
    assert {"emission.R", "scatter.B", "transmittance.Y", "depth.Z"} <= set(names)


def test_batch_bench_runs(tmp_path, capsys):
    from skyfire.pipelines import bench
    path = shot(tmp_path, frames="1-3")
    out = tmp_path / "bench"
    assert bench.main(["batch", "--config", str(path), "--frames", "3", "--workers", "0", "--runs", "1",
                       "--out", str(out)]) == 0
    report = json.loads((out / "batch.json").read_text())
    assert report["frames"] == 3 and report["batch_over_warm"] > 0 and report["batch_over_warm_export"] > 0
    assert set(report["stages_per_frame_s"]) >= {"scene", "upload", "composite", "export"}
    assert "batch / warm frames: " in capsys.readouterr().out


def test_optional_packages_missing_are_named(tmp_path, capsys, monkeypatch):
    from skyfire.pipelines import config as config_module
    monkeypatch.setattr(config_module, "_has_module", lambda name: name != "imageio_ffmpeg")
    assert main(["validate", str(shot(tmp_path, movie=True))]) == 2
    assert "[output] 'movie': a movie needs the package imageio-ffmpeg: pip install 'skyfire[movie]'" in \
        capsys.readouterr().err
    monkeypatch.setitem(sys.modules, "distributed", None)  # import fails as if not installed
    assert main(["render", str(shot(tmp_path)), "--workers", "2"]) == 2
    assert "--workers and --scheduler need the package dask[distributed]: pip install 'skyfire[dask]'" in \
        capsys.readouterr().err


def test_next_scene_is_built_while_a_frame_renders_and_a_failed_build_fails_its_frame(tmp_path, renderer,
                                                                                      monkeypatch):
    """skyfire render's pipeline: a config's next scene is built in another thread while a
    frame renders; a scene that fails to build there fails its own frame (reported, no file
    of it, not even a temporary one), and the frames around it are rendered."""
    from skyfire.pipelines.config import Config
    path = shot(tmp_path)
    building, build, render = threading.Event(), Config.scene, renderer.render
    built_in, overlapped = {}, []

    def scene(self, frame):
        built_in[frame] = threading.get_ident()
        if frame == 2:
            building.set()
            raise RuntimeError("no scene for frame 2")
        return build(self, frame)

    def rendering(scene, settings, **kwargs):
        if not overlapped:  # the first frame waits (a while) for the second frame's build
            overlapped.append(building.wait(10))
        return render(scene, settings, **kwargs)

    monkeypatch.setattr(Config, "scene", scene)
    monkeypatch.setattr(renderer, "render", rendering)
    summary = render_sequence(path, renderer=renderer, progress="quiet")
    assert overlapped == [True] and built_in[1] == threading.get_ident() != built_in[2] == built_in[3]
    assert summary.rendered == [1, 3] and summary.failed == {2: "RuntimeError: no scene for frame 2"}
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["shot.0001.exr", "shot.0003.exr"]


def test_a_thread_beside_the_render_encodes_alone():
    """The sequence's writer and scene threads (exr.run_alone) do their bands themselves."""
    from skyfire.pipelines import exr
    seen = {}

    def beside():
        exr.run_alone()
        seen["thread"], seen["bands"] = threading.get_ident(), exr.each(lambda _: threading.get_ident(), range(4))

    thread = threading.Thread(target=beside)
    thread.start()
    thread.join()
    assert seen["bands"] == [seen["thread"]] * 4  # in that thread, not on the pool
    assert threading.get_ident() not in exr.each(lambda _: threading.get_ident(), range(4))  # here: the pool
