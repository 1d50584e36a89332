"""Frame sequences: a config (or a function of time returning a scene) rendered to its
files, resuming where a run stopped, with progress, a summary, and frames on Dask.

A rerun skips every frame that is complete (its EXR readable, with the same hash: the
config's, :meth:`Config.hash`, or for a function the scene's, :func:`scene_hash`; its PNG
there if asked for) and renders the missing and stale ones, replacing a stale frame only
when the same config (or function) wrote it; any other existing output is an error before
rendering starts, unless ``overwrite``. Files are written under temporary names and moved
into place, so a killed run leaves no partial frame; what a killed process's temporary
files it could not remove are removed when the next run renders those frames.

On Dask (``workers`` N: a local cluster of N processes; ``scheduler``: an existing one)
every worker process builds one Renderer (OpenCL context, programs, kernels) and keeps it
for every frame it renders, and gets a contiguous run of the frames, so kept textures
and shadows still pay off between its consecutive frames. A failed frame is retried by
Dask (``retries``) and reported. Workers write the files themselves: the output folder
must be theirs too (a shared file system).
"""
from __future__ import annotations

import dataclasses
import hashlib
import os
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from skyfire.render import lod

from . import exr
from .config import UNHASHED_OUTPUT, Config, ConfigError, frame_ranges, load_config, parse_frames
from .export import (MissingAOVError, OutputSettings, check_writable, frame_metadata, read_header, remove_temporaries,
                     srgb_preview, write_movie)

PROGRESS = ("auto", "bar", "lines", "quiet")
DEFAULT_RETRIES = 2


@dataclass(frozen=True)
class Shot:
    """What a sequence renders, picklable for Dask workers: a checked ``config``, or a
    ``function`` of time (seconds) returning a Scene or (Scene, RenderSettings) with
    ``settings`` for the former; ``frames``, ``fps`` and ``output``."""

    frames: range
    fps: float
    output: OutputSettings
    config: Config | None = None
    function: Callable | None = None
    settings: object = None

    @property
    def name(self) -> str:
        """The config file, or the function's qualified name (the header's skyfire:config)."""
        if self.config is not None:
            return str(self.config.path.absolute())
        return f"{getattr(self.function, '__module__', '')}.{getattr(self.function, '__qualname__', 'function')}"

    def time(self, frame: int) -> float:
        return self.config.time(frame) if self.config is not None else (frame - self.frames.start) / self.fps

    def scene(self, frame: int):
        """(Scene, RenderSettings) of ``frame``."""
        if self.config is not None:
            return self.config.scene(frame)
        from skyfire.render import RenderSettings, Scene
        made = self.function(self.time(frame))
        scene, settings = made if isinstance(made, tuple) else (made, self.settings)
        if not isinstance(scene, Scene):
            raise TypeError(f"{self.name} must return a skyfire.render.Scene (or (Scene, RenderSettings)), "
                            f"got {type(scene).__name__}")
        return scene, settings or RenderSettings()

    def frame_hash(self, frame: int, built=None) -> str:
        """The hash a complete ``frame`` carries: the config's, or the scene's (built:
        the frame's (scene, settings), when already made)."""
        if self.config is not None:
            return self.config.hash()
        scene, settings = built or self.scene(frame)
        return scene_hash(scene, settings, self.output)


def scene_hash(scene, settings, output: OutputSettings) -> str:
    """sha256 (hex) of everything a frame is made of: camera, lights, volumes (their
    density arrays, or their provider's key), background, settings, and the output
    settings that shape the files. A provider without a key hashes differently every
    time (its frames are always rendered)."""
    h = hashlib.sha256()

    def feed(value) -> None:
        if isinstance(value, np.ndarray):
            h.update(f"array{value.dtype}{value.shape}".encode())
            h.update(np.ascontiguousarray(value).tobytes())
        elif dataclasses.is_dataclass(value) and not isinstance(value, type):
            h.update(type(value).__name__.encode())
            for f in dataclasses.fields(value):
                h.update(f.name.encode())
                feed(getattr(value, f.name))
        elif isinstance(value, (list, tuple)):
            h.update(b"[")
            for v in value:
                feed(v)
            h.update(b"]")
        elif isinstance(value, dict):
            for k in sorted(value):
                h.update(str(k).encode())
                feed(value[k])
        elif hasattr(value, "upload"):  # a density provider: its key, by value
            key = value.key()
            h.update(repr(os.urandom(16) if key is None else key).encode())
        else:
            h.update(repr(value).encode())

    feed([scene, settings, {f.name: getattr(output, f.name) for f in dataclasses.fields(output)
                            if f.name not in UNHASHED_OUTPUT}])
    return h.hexdigest()


@dataclass
class FrameResult:
    """One rendered frame: its files, seconds per stage ("scene", the renderer's, "export"),
    what was kept from the frame before, and how values beyond half's range were kept."""

    frame: int
    paths: list
    stages: dict
    kept: list = field(default_factory=list)
    overflow: str | None = None
    chosen: str | None = None  # what quality "draft", "high" or "auto" chose (render/lod.py, describe)


@dataclass
class Summary:
    """What a sequence run did. rendered, skipped, failed ({frame: error}), stale
    (rendered again because they were out of date), overflow ({frame: "float" or
    "clamp"}), stages (seconds summed over the rendered frames), seconds (wall), movie."""

    frames: range
    rendered: list = field(default_factory=list)
    skipped: list = field(default_factory=list)
    failed: dict = field(default_factory=dict)
    stale: list = field(default_factory=list)
    overflow: dict = field(default_factory=dict)
    stages: dict = field(default_factory=dict)
    seconds: float = 0.0
    movie: Path | None = None

    def lines(self) -> list[str]:
        n = len(self.rendered)
        out = [f"{len(self.frames)} frames: {n} rendered, {len(self.skipped)} skipped (complete), "
               f"{len(self.failed)} failed; {self.seconds:.1f} s"
               + (f", {self.seconds / n:.2f} s a frame" if n else "")]
        if self.stages:
            per = ", ".join(f"{k} {v / max(n, 1) * 1e3:.0f} ms" for k, v in self.stages.items())
            out.append(f"time per frame by stage: {per}")
        if self.overflow:
            out.append(self.overflow_note())
        if self.movie:
            out.append(f"movie: {self.movie}")
        return out


    def overflow_note(self) -> str | None:
        """The shot's one line on frames with values beyond half's range, or None."""
        if not self.overflow:
            return None
        way = {"float": "written as float", "clamp": "clamped to 65504"}[next(iter(self.overflow.values()))]
        return (f"frame{'s' * (len(self.overflow) > 1)} {frame_ranges(sorted(self.overflow))} held values above "
                f"half's 65504: {way}")


def make_shot(source, frames=None, out=None, *, fps: float | None = None, settings=None, method: str | None = None,
              overwrite: bool | None = None) -> Shot:
    """The Shot of render_sequence's arguments (see there)."""
    if isinstance(source, (str, os.PathLike)):
        source = load_config(source)
    if isinstance(source, Config):
        if fps is not None or settings is not None:
            raise ValueError("fps and settings come from the config ([animation], [render])")
        config = source.with_overrides(method=method, out=None if isinstance(out, OutputSettings) else out,
                                       overwrite=overwrite)
        output = out if isinstance(out, OutputSettings) else config.output
        if isinstance(frames, str) or frames is None:
            frames = config.select_frames(frames)
        frames = _as_range(frames)
        outside = [f for f in frames if f not in range(config.frames.start, config.frames[-1] + 1)]
        if outside:
            raise ConfigError(f"{config.path}: frames {outside[:3]} are outside the config's frames "
                              f"{config.frames.start}-{config.frames[-1]}")
        return Shot(frames, config.fps, output, config=config)
    if not callable(source):
        raise TypeError(f"render_sequence needs a config (path or Config) or a function of time, got {source!r}")
    if frames is None or out is None:
        raise ValueError("a function's sequence needs frames and out")
    output = out if isinstance(out, OutputSettings) else OutputSettings(path=Path(out).absolute())
    if overwrite is not None:
        output = dataclasses.replace(output, overwrite=overwrite)
    if method is not None:
        from skyfire.render import RenderSettings
        settings = dataclasses.replace(settings or RenderSettings(), method=method)
    return Shot(_as_range(parse_frames(frames) if isinstance(frames, str) else frames), float(fps or 24.0),
                output, function=source, settings=settings)


def _as_range(frames) -> range:
    if isinstance(frames, range):
        return frames
    frames = sorted(set(int(f) for f in frames))
    if not frames:
        raise ValueError("no frames to render")
    steps = set(np.diff(frames).tolist()) or {1}
    if len(steps) != 1:
        raise ValueError(f"frames must be evenly spaced (a range), got {frames}")
    return range(frames[0], frames[-1] + 1, steps.pop())


@dataclass
class Plan:
    """Which frames a run renders: todo ({frame: whether an existing output is replaced}),
    skipped (complete), stale, built ({frame: (scene, settings)} already made to hash them:
    a function's)."""

    todo: dict
    skipped: list
    stale: list
    built: dict


def plan(shot: Shot) -> Plan:
    """Compare every frame's outputs on disk with what the shot makes (see the module doc);
    FileExistsError before any work for outputs that are not this shot's."""
    todo, skipped, stale, built, foreign = {}, [], [], {}, []
    for f in shot.frames:
        paths = shot.output.paths(f)
        exists = [os.path.lexists(p) for p in paths]
        if not any(exists):
            todo[f] = False
            continue
        if shot.output.overwrite:
            todo[f] = True
            continue
        header = read_header(paths[0]) if exists[0] else None
        if header is None or header.get("skyfire:config") != shot.name:
            foreign.append(next(p for p, e in zip(paths, exists) if e))
            continue
        if shot.function is not None:
            built[f] = shot.scene(f)
        if header.get("skyfire:config_hash") == shot.frame_hash(f, built.get(f)) and all(exists):
            skipped.append(f)
        else:
            todo[f] = True
            stale.append(f)
    if foreign:
        raise FileExistsError(f"output {foreign[0]} already exists and is not a frame of {shot.name} "
                              f"({len(foreign)} such of {len(shot.frames)} frames); "
                              "use --overwrite or [output] overwrite = true")
    return Plan(todo, skipped, stale, built)


_RENDERERS: dict = {}


def _renderer(device):
    """This process's Renderer for ``device``: built once, kept for every frame (on a Dask
    worker, for every frame the worker renders)."""
    if device not in _RENDERERS:
        from skyfire.render import Renderer
        _RENDERERS[device] = Renderer(device)
    return _RENDERERS[device]


def render_frame(shot: Shot, frame: int, replace: bool, device=None, renderer=None, built=None) -> FrameResult:
    """Render ``frame`` of ``shot`` and write its files (replacing existing ones if
    ``replace``): the unit of work, in this process or on a Dask worker."""
    renderer = renderer or _renderer(device)
    return write_frame(shot, frame, replace, *_render(shot, frame, renderer, built), renderer.description)


def render_frame_on_worker(*args) -> FrameResult:
    """render_frame on a Dask worker: an error goes back to the scheduler as a RuntimeError
    naming it (OpenCL's errors carry objects that cannot be pickled)."""
    try:
        return render_frame(*args)
    except Exception as e:
        raise RuntimeError(f"{type(e).__name__}: {e}") from None


def _scene(shot: Shot, frame: int, built=None) -> tuple:
    """((scene, settings) of ``frame``, the seconds it took): ``built`` if made already."""
    t = time.perf_counter()
    made = built or shot.scene(frame)
    return made, time.perf_counter() - t


def _render(shot: Shot, frame: int, renderer, built=None, t_scene: float | None = None) -> tuple:
    """(scene, settings, Frame, seconds per stage, the Frame's Precomputed encodings) of
    ``frame``: the encodings made on the device here, before the writer thread gets the
    frame, so that the thread (which shares the CPU with the next frame's render) only
    compresses and writes. built, t_scene : the frame's (scene, settings) and the seconds
    they took, when built already (else built here)."""
    if t_scene is None:
        built, t_scene = _scene(shot, frame, built)
    scene, settings = built
    t = time.perf_counter()
    rendered = renderer.render(scene, settings, aovs=bool(shot.output.aovs))
    stages = {"scene": t_scene, **{k: v for k, v in rendered.timings.items() if k != "total"},
              "render_seconds": time.perf_counter() - t}
    t = time.perf_counter()
    precomputed = shot.output.precompute(rendered.rgba, renderer.encoder)
    stages["encode"] = time.perf_counter() - t
    return scene, settings, rendered, stages, precomputed


def write_frame(shot: Shot, frame: int, replace: bool, scene, settings, rendered, stages: dict,
                precomputed, device: str) -> FrameResult:
    """Write a rendered ``frame``'s files, header included; its FrameResult."""
    t = time.perf_counter()
    stages = dict(stages)
    md = rendered.metadata
    metadata = frame_metadata(frame=frame, time=shot.time(frame), scene=scene, settings=settings, device=device,
                              seconds=stages.pop("render_seconds"), timings=rendered.timings,
                              ways={**{k: md[k] for k in ("composite", "shading") if k in md},
                                    **(lod.header(md["lod"]) if "lod" in md else {})}, fps=shot.fps,
                              config_hash=shot.frame_hash(frame, (scene, settings)), config=shot.name)
    for p in shot.output.paths(frame):
        remove_temporaries(p)
    paths, overflow = shot.output.write(frame, rendered.rgba, metadata, aovs=rendered.aovs,
                                        overwrite=replace or shot.output.overwrite, precomputed=precomputed)
    stages["export"] = time.perf_counter() - t
    grids = md.get("textures_kept", 0)
    kept = [f"{grids} grid{'s' * (grids > 1)} kept"] if grids else []
    if md.get("shadows_kept"):
        kept.append("shadows kept")
    return FrameResult(frame, paths, stages, kept, overflow, lod.describe(md["lod"]) if "lod" in md else None)


class Progress:
    """A bar per shot (tqdm: frames done, seconds a frame, ETA), a line per frame, or
    nothing; "auto" is the bar when stdout is a terminal, else lines."""

    def __init__(self, mode: str, total: int, name: str, stream=None, verbose: bool = False):
        self.verbose = verbose
        if mode not in PROGRESS:
            raise ValueError(f"progress must be one of {list(PROGRESS)}, got {mode!r}")
        self.stream = stream or sys.stdout
        if mode == "auto":
            mode = "bar" if self.stream.isatty() else "lines"
        self.mode, self.bar = mode, None
        if mode == "bar":
            from tqdm import tqdm
            self.bar = tqdm(total=total, desc=name, unit="frame", file=self.stream, dynamic_ncols=True)

    def say(self, text: str) -> None:
        if self.mode == "bar":
            self.bar.write(text, file=self.stream)
        elif self.mode == "lines":
            print(text, file=self.stream, flush=True)

    def done(self, result: FrameResult) -> None:
        total = sum(result.stages.values())
        if self.bar is not None:
            self.bar.set_postfix_str(f"frame {result.frame}, {total:.2f} s", refresh=False)
            self.bar.update(1)
        elif self.mode == "lines":
            kept = "".join(", " + k for k in result.kept)
            self.say(f"frame {result.frame}: {', '.join(map(str, result.paths))} ({total:.2f} s{kept})")
        if self.verbose and result.chosen and self.mode != "quiet":
            self.say(f"frame {result.frame}: {result.chosen}")

    def failed(self, frame: int, error: str) -> None:
        if self.bar is not None:
            self.bar.update(1)
        print(f"skyfire: frame {frame} failed: {error}", file=sys.stderr, flush=True)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def render_sequence(source, frames=None, out=None, *, fps: float | None = None, settings=None,
                    method: str | None = None, overwrite: bool | None = None, workers: int | None = None,
                    scheduler: str | None = None, device: str | None = None, renderer=None,
                    progress: str = "auto", retries: int = DEFAULT_RETRIES, stream=None,
                    verbose: bool = False) -> Summary:
    """Render a sequence to its files, as ``skyfire render`` does; returns its Summary.

    source : a config (a TOML path or a :class:`Config`), or a function of time (seconds
        from the first frame) returning a Scene, or (Scene, RenderSettings).
    frames : a range, evenly spaced frame numbers, or a spec ("1-48", "12", "1-48x2");
        None: the config's (a function's sequence needs them).
    out : the output pattern (str or Path, relative to the working directory) or
        OutputSettings; None: the config's [output] (a function's sequence needs it).
    fps : a function's frames per second (default 24; time = (frame - first) / fps).
    settings : RenderSettings for a function that returns a Scene alone.
    method, overwrite : as the command line's --method and --overwrite.
    workers : render on a local Dask cluster of this many processes; scheduler : the
        address of an existing Dask scheduler ("tcp://host:8786"); neither: in this process.
    device : the OpenCL device (see ``skyfire info``). renderer : a Renderer to use in
        this process (default: one built once per process).
    progress : "auto", "bar", "lines" or "quiet" (see :class:`Progress`); stream : where
        progress goes (default stdout). retries : Dask's retries of a failed frame.
    verbose : also a line per frame of what quality "auto" (or a preset) chose.
    """
    start = time.perf_counter()
    shot = make_shot(source, frames, out, fps=fps, settings=settings, method=method, overwrite=overwrite)
    check_writable([p for f in shot.frames for p in shot.output.paths(f)])
    todo = plan(shot)
    summary = Summary(shot.frames, skipped=todo.skipped, stale=todo.stale)
    show = Progress(progress, len(todo.todo), Path(shot.name).name, stream, verbose)
    if todo.skipped or todo.stale:
        show.say(f"{len(todo.skipped)} of {len(shot.frames)} frames complete (skipped)"
                 + (f", {len(todo.stale)} out of date (rendered again)" if todo.stale else ""))
    try:
        if workers is not None or scheduler is not None:
            results = _on_dask(shot, todo, workers, scheduler, device, retries, show)
        else:
            results = _here(shot, todo, device, renderer, show)
    finally:
        show.close()
    for frame, result in sorted(results.items()):
        if isinstance(result, FrameResult):
            summary.rendered.append(frame)
            for k, v in result.stages.items():
                summary.stages[k] = summary.stages.get(k, 0.0) + v
            if result.overflow:
                summary.overflow[frame] = result.overflow
        else:
            summary.failed[frame] = result
    if shot.output.movie and shot.config is not None and shot.frames == shot.config.frames and not summary.failed \
            and (summary.rendered or not shot.output.movie_path().exists()):
        summary.movie = write_movie(shot.output.movie_path(), _previews(shot), shot.fps, overwrite=True)
    summary.seconds = time.perf_counter() - start
    return summary


def _previews(shot: Shot):
    """The sRGB preview of every frame of ``shot`` on disk, in order."""
    import OpenImageIO as oiio
    for f in shot.frames:
        inp = oiio.ImageInput.open(str(shot.output.frame_path(f)))
        if inp is None:
            raise OSError(f"cannot read {shot.output.frame_path(f)}: {oiio.geterror()}")
        rgba = inp.read_image(0, 0, 0, 4, "float")
        inp.close()
        yield srgb_preview(rgba, shot.output.exposure)


def _here(shot: Shot, todo: Plan, device, renderer, show: Progress) -> dict:
    """Render the frames in this process, three at a time: while a frame renders, a
    thread writes the files of the frame before (the renderer hands out a new image each
    frame) and, for a config, another builds the scene of the frame after (the device
    computes on threads of its own, and NumPy releases the GIL). A function's scenes are
    built in turn: it may change arrays in place that the frame before still renders from.
    A scene that fails to build fails its own frame, when its turn comes."""
    renderer = renderer or _renderer(device)
    results = {}
    order = list(todo.todo.items())

    def failed(frame: int, e: Exception) -> None:
        if isinstance(e, (ConfigError, FileExistsError, MissingAOVError)):
            raise e  # every frame would fail alike
        results[frame] = f"{type(e).__name__}: {e}"  # reported with the others; the run goes on
        show.failed(frame, results[frame])

    def finish(frame: int, writing) -> None:
        try:
            results[frame] = writing.result()
            show.done(results[frame])
        except Exception as e:
            failed(frame, e)

    # the writer encodes in its own thread: beside a render, the pool's would only compete for the cores
    with ThreadPoolExecutor(1, initializer=exr.run_alone) as writer, ThreadPoolExecutor(1) as builder:
        pending, ahead = None, None  # ahead: a config's next scene, built while this frame renders
        for i, (frame, replace) in enumerate(order):
            try:
                built = ahead.result() if ahead else _scene(shot, frame, todo.built.get(frame))
            except Exception as e:
                built = e
            # one scene built at a time (builders keep caches), the next once this one is made
            after = order[i + 1][0] if i + 1 < len(order) else None
            ahead = builder.submit(_scene, shot, after) if shot.config is not None and after is not None else None
            try:
                if isinstance(built, Exception):
                    raise built
                made = _render(shot, frame, renderer, *built)
            except Exception as e:
                made = None
                failed(frame, e)
            if pending is not None:
                finish(*pending)
            pending = None if made is None else (
                frame, writer.submit(write_frame, shot, frame, replace, *made, renderer.description))
        if pending is not None:
            finish(*pending)
    return results


def dask_client(workers: int | None, scheduler: str | None):
    """A Dask client: of an existing scheduler, or of a new local cluster of ``workers``
    processes, one thread each (a worker's OpenCL device uses every core it is given)."""
    try:
        from distributed import Client, LocalCluster
    except ModuleNotFoundError:
        raise ModuleNotFoundError("--workers and --scheduler need the package dask[distributed]: "
                                  "pip install 'skyfire[dask]'", name="distributed") from None
    if scheduler is not None:
        return Client(scheduler)
    if not (isinstance(workers, int) and workers >= 1):
        raise ValueError(f"workers must be a whole number >= 1, got {workers!r}")
    cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None)
    return Client(cluster)


def _on_dask(shot: Shot, todo: Plan, workers, scheduler, device, retries: int, show: Progress) -> dict:
    client = dask_client(workers, scheduler)
    from distributed import as_completed
    try:
        addresses = sorted(client.scheduler_info()["workers"])
        frames = list(todo.todo)
        shot_data = client.scatter(shot, broadcast=True)
        futures = {}
        # contiguous runs of frames per worker (kept textures pay off between consecutive
        # frames), each worker's in frame order (earlier frames have higher priority)
        for address, run in zip(addresses, np.array_split(np.array(frames, int), len(addresses))):
            for frame in run.tolist():
                future = client.submit(render_frame_on_worker, shot_data, frame, todo.todo[frame], device, None,
                                       workers=[address], allow_other_workers=True, retries=retries, pure=False,
                                       priority=len(frames) - frames.index(frame), key=f"skyfire-frame-{frame}-"
                                       f"{os.urandom(4).hex()}")
                futures[future] = frame
        results = {}
        for future in as_completed(futures):
            frame = futures[future]
            if future.status == "finished":
                results[frame] = future.result()
                show.done(results[frame])
            else:
                e = future.exception()
                results[frame] = f"{type(e).__name__}: {e} (after {retries} retries)"
                show.failed(frame, results[frame])
        return results
    finally:
        cluster = client.cluster
        client.close()
        if cluster is not None and scheduler is None:
            cluster.close()
