"""Scene config files (TOML) -> :class:`Config` -> one ``(Scene, RenderSettings)`` per frame.

Tables and keys are the names of the scene model (one name per idea: config key = dataclass
field = keyword argument):

- ``[camera]``: :class:`~skyfire.render.Camera` fields.
- ``[render]``: :class:`~skyfire.render.RenderSettings` fields (``multiple_scattering`` as a
  table), plus ``background`` (RGB radiance, :attr:`Scene.background`).
- ``[output]``: :class:`~skyfire.pipelines.export.OutputSettings` fields.
- ``[animation]`` (optional): ``frames = "A-B"`` or ``[A, B]`` (inclusive), ``fps`` (24).
  Without it the config is a still: frame 1. A frame's time is ``(frame - A) / fps`` seconds.
- ``[[lights]]``: ``type`` (a key of ``render.scene.LIGHTS``) plus that light's fields; at
  most one ``type = "sky"`` (render/sky.py), which gives the background (leave ``[render]
  background`` out) and the ambient light.
- ``[[volumes]]``: ``type`` (a key of :data:`~skyfire.pipelines.volume_types.VOLUME_TYPES`),
  the type's own keys, ``bbox_min``, ``bbox_max`` (but for types that place their own box:
  ``explosion``, ``lightning``), ``rotation`` (Euler degrees), ``name``, and the
  :class:`~skyfire.render.Material` fields (``phase`` and ``attenuation`` as tables; a type
  may give them defaults). A volume type may add lights to the scene after the
  ``[[lights]]`` tables' (a bolt's ``lights_cloud``: VolumeType.lights).
- ``include = "shared.toml"`` (or a list): configs read first, this file's keys overriding
  theirs: a table's keys one by one, an array of tables ([[lights]], [[volumes]]) whole.

Every number (or list of numbers) of ``[camera]``, ``[render]``, ``[[lights]]`` and
``[[volumes]]`` may be keyframed (:mod:`skyfire.pipelines.keyframes`); each frame's values
are resolved in one place (:meth:`Config.frame_data`) before any table reaches its
dataclass or volume builder.

Input files (``file``, ``mesh``) resolve against the folder of the config file that names
them; ``[output] path`` against the folder of the config given (the shot's). Loading checks
everything, every frame included, and reports every problem at once: one
:class:`ConfigError` whose lines each name the file, the table and the key, e.g.
``scene.toml: [[volumes]] #1 'sigma_t': must be a finite number >= 0, got -1.0``.
"""
from __future__ import annotations

import dataclasses
import difflib
import functools
import hashlib
import json
import math
import os
import re
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from skyfire.phenomena.fuels import FUELS, fuel
from skyfire.render import (LIGHTS, Attenuation, Camera, Material, MultipleScattering, Phase, RenderSettings, Scene,
                            Volume)

from . import keyframes
from .export import DEFAULT_PATTERN, OutputSettings
from .memory import BYTES_PER_PIXEL, BYTES_PER_VOXEL, memory_bytes, size_text
from .volume_types import VOLUME_TYPES, Box


class ConfigError(ValueError):
    """A config that cannot be rendered. problems : one line per problem, each naming the
    file, table and key; the message is those lines."""

    def __init__(self, problems):
        self.problems = [problems] if isinstance(problems, str) else list(problems)
        super().__init__("\n".join(self.problems))


def _number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _integer(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _vec3(v) -> bool:
    return isinstance(v, list) and len(v) == 3 and all(map(_number, v))


# kind -> (what the error message says a value must be, test)
KINDS = {
    "number": ("a finite number", _number),
    "integer": ("an integer", _integer),
    "string": ("a string", lambda v: isinstance(v, str)),
    "file": ("a file path (a string)", lambda v: isinstance(v, str)),
    "bool": ("true or false", lambda v: isinstance(v, bool)),
    "vec3": ("3 finite numbers [x, y, z]", _vec3),
    "rgb": ("a finite number or 3 finite numbers [r, g, b]", lambda v: _number(v) or _vec3(v)),
    "table": ("a table", lambda v: isinstance(v, dict)),
    "table_or_bool": ("true, false or a table", lambda v: isinstance(v, (dict, bool))),
    "number_or_vec3": ("a finite number or 3 finite numbers", lambda v: _number(v) or _vec3(v)),
    "count_or_3": ("a positive integer or 3 of them [nx, ny, nz]",
                   lambda v: _integer(v) or (isinstance(v, list) and len(v) == 3 and all(map(_integer, v)))),
    "phase": ("a phase type name or a table {type = ..., ...}", lambda v: isinstance(v, (str, dict))),
    "emission": ("a finite number, 3 finite numbers [r, g, b] or a table {type = ..., ...}",
                 lambda v: _number(v) or _vec3(v) or isinstance(v, dict)),
    "frames": ('"A-B", "A" or [A, B]', lambda v: isinstance(v, (str, list))),
    "names": ("an array of strings", lambda v: isinstance(v, list) and all(isinstance(x, str) for x in v)),
}
# kinds whose values may be keyframed, and those of them that animate by "hold" only
ANIMATABLE_KINDS = {"number", "integer", "vec3", "rgb", "number_or_vec3", "count_or_3", None}
INTEGER_KINDS = {"integer", "count_or_3"}
# Kinds of keys whose dataclass annotation does not tell (arrays, nested tables, paths);
# other keys take theirs from the annotation (_ANNOTATION_KINDS); a key with neither is
# left to its dataclass to check.
KEY_KINDS = {
    "position": "vec3", "look_at": "vec3", "up": "vec3", "direction": "vec3",
    "bbox_min": "vec3", "bbox_max": "vec3", "rotation": "vec3",
    "albedo": "rgb", "emission": "emission", "irradiance": "rgb", "intensity": "rgb",
    "radiance": "rgb", "background": "rgb",
    "phase": "phase", "attenuation": "table", "path": "string", "aovs": "names",
    "multiple_scattering": "table_or_bool",
}
_ANNOTATION_KINDS = {"float": "number", "int": "integer", "str": "string", "bool": "bool"}
ANIMATION_KEYS = {"frames": "frames", "fps": "number"}
DEFAULT_FPS = 24.0
# tables whose values hold for the whole sequence (never keyframed)
STATIC_TABLES = ("animation", "output")
# [output] keys that do not change a frame's pixels or files (left out of the config hash)
UNHASHED_OUTPUT = ("path", "overwrite", "movie")


def _keys(cls, skip=()) -> dict[str, str | None]:
    """Config keys of a dataclass: field name -> kind (None: the dataclass checks it)."""
    return {f.name: KEY_KINDS.get(f.name, _ANNOTATION_KINDS.get(f.type))
            for f in dataclasses.fields(cls) if f.name not in skip}


def _required(cls, skip=()) -> set[str]:
    return {f.name for f in dataclasses.fields(cls) if f.name not in skip
            and f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING}


_RENDER_KEYS = {**_keys(RenderSettings), "background": "rgb"}
# Volume fields that a [[volumes]] table sets directly (channels come from the type's builder).
_GEOMETRY_KEYS = _keys(Volume, skip=("channels", "material"))
_GEOMETRY_REQUIRED = {"bbox_min", "bbox_max"}
_TOP_TABLES = {"camera": "table", "render": "table", "output": "table", "animation": "table",
               "lights": "array", "volumes": "array"}

# A dataclass message that starts with a quoted key ("'sigma_t' must be ...", or "camera
# 'fov_y' must ...") is reported under that key.
_KEYED_MESSAGE = re.compile(r"(?:\w+ )?'([\w.]+)' (.*)", re.S)

class _Problems:
    """Every problem of a config: message -> the frames it happened at (None: not a
    frame's)."""

    def __init__(self):
        self.found: dict[str, list] = {}

    def add(self, message: str, frame: int | None = None) -> None:
        self.found.setdefault(message, []).append(frame)

    def lines(self, frames=()) -> list[str]:
        """The messages, each a frame problem of some of ``frames`` followed by which."""
        out = []
        for message, at in self.found.items():
            at = sorted({f for f in at if f is not None})
            if at and len(frames) > 1 and len(at) < len(frames):
                message += f" (at frame{'s' * (len(at) > 1)} {frame_ranges(at)})"
            out.append(message)
        return out

    def raise_if_any(self, frames=()) -> None:
        if self.found:
            raise ConfigError(self.lines(frames))


def frame_ranges(frames: list[int]) -> str:
    """[1, 2, 3, 7] -> "1-3, 7"."""
    runs = []
    for f in frames:
        if runs and f == runs[-1][1] + 1:
            runs[-1][1] = f
        else:
            runs.append([f, f])
    return ", ".join(str(a) if a == b else f"{a}-{b}" for a, b in runs)


class _Where:
    """A table of a config, to check its keys and report problems there.

    file : the config file that defines the table; key_files : {key: file} for keys that
    another file (an include) defines; frame : the frame being built (None: the document).
    """

    def __init__(self, problems: _Problems, file: Path, table: str = "", key_files: dict | None = None,
                 frame: int | None = None, animatable: bool = False):
        self.problems, self.file, self.table = problems, file, table
        self.key_files, self.frame, self.animatable = key_files or {}, frame, animatable
        self.ok = True

    def report(self, key: str | None, message: str) -> None:
        file = self.key_files.get(key.split(".")[0] if key else None, self.file)
        place = " ".join(p for p in (self.table, f"'{key}'" if key else "") if p)
        self.problems.add(f"{file}: {place}: {message}" if place else f"{file}: {message}", self.frame)
        self.ok = False

    def build(self, make, *args, report_as: str | None = None, **kwargs):
        """``make(*args, **kwargs)``, or None with its ValueError (or MemoryError) reported
        here, under the key ``report_as``, else the key the message starts with."""
        try:
            return make(*args, **kwargs)
        except MemoryError as e:
            self.report(report_as, f"does not fit in memory ({e or 'MemoryError'})")
        except ValueError as e:
            key, message = report_as, str(e)
            if key is None and (m := _KEYED_MESSAGE.fullmatch(message)):
                key, message = m.groups()
            self.report(key, message)
        return None

    def check(self, table: dict, keys: dict, required=(), prefix: str = "", folder: Path | None = None) -> bool:
        """No unknown key, every required key present, each value of its kind (a file
        kind's file exists, relative to ``folder``); whether all held."""
        ok = True
        for k, v in table.items():
            if k not in keys:
                self.unknown(prefix + k, keys)
                ok = False
            elif keys[k] is not None or keyframes.is_keyframed(v):
                ok &= self.check_kind(prefix + k, v, keys[k], folder)
        missing = sorted(set(required) - set(table))
        for k in missing:
            self.report(prefix + k, "missing (required)")
        return ok and not missing

    def unknown(self, key: str, known) -> None:
        close = difflib.get_close_matches(key.rpartition(".")[2], known, n=1, cutoff=0.7)
        hint = f"did you mean '{close[0]}'?" if close else f"known: {', '.join(sorted(known))}"
        self.report(key, f"unknown key ({hint})")

    def check_kind(self, key: str, value, kind: str | None, folder: Path | None = None) -> bool:
        """Whether ``value`` is of ``kind`` (or keyframes of it, where animatable),
        reported if not; a "file" must exist in ``folder``."""
        problem = _kind_problem(value, kind, folder, self.animatable and self.table)
        if problem:
            self.report(key, problem)
        return not problem

    def check_phase(self, key: str, value) -> bool:
        """Value types in a phase spec (render.phase.Phase.from_spec names unknown keys):
        'type' a string, 'lobes' an array of tables, any other key a number."""
        if not self.check_kind(key, value, "phase"):
            return False
        ok = True
        for k, v in (value.items() if isinstance(value, dict) else ()):
            sub = f"{key}.{k}"
            if k == "lobes":
                if not (isinstance(v, list) and all(isinstance(lobe, dict) for lobe in v)):
                    self.report(sub, f"must be an array of tables, got {v!r}")
                    ok = False
                    continue
                for j, lobe in enumerate(v, 1):
                    ok &= self.check_phase(f"{sub}[{j}]", lobe)
            else:
                ok &= self.check_kind(sub, v, "string" if k == "type" else "number")
        return ok


def _kind_problem(value, kind: str | None, folder: Path | None, animatable: str | bool) -> str | None:
    """What is wrong with ``value`` as a ``kind`` (None: nothing); animatable: the table's
    label where keyframes may stand for the value, else False."""
    what, test = KINDS[kind] if kind else ("a finite number or a list of them", None)
    if keyframes.is_keyframed(value):
        if not animatable:
            return "cannot be keyframed (the table holds for the whole sequence)"
        if kind not in ANIMATABLE_KINDS:
            return f"must be {what}; only numbers are keyframed"
        if kind in INTEGER_KINDS and value.get("interp", keyframes.DEFAULT_INTERP) != "hold":
            return 'must be an integer at every frame: keyframe it with interp = "hold"'
        problem = keyframes.check(value, test and (lambda v: None if test(v) else f"must be {what}, got {v!r}"))
        return problem and f"keyframes: {problem}"
    if not test(value):
        return f"must be {what}, got {value!r}"
    if kind == "file" and not (Path(folder or ".") / value).is_file():
        return f"no such file: {Path(folder or '.') / value}"
    return None


_FRAMES = re.compile(r"\s*(\d+)\s*(?:-\s*(\d+)\s*(?:x\s*(\d+)\s*)?)?")


def parse_frames(spec) -> range:
    """``"A-B"``, ``"A-BxN"`` (every Nth), ``"A"`` or ``[A, B]`` (inclusive integers,
    0 <= A <= B) -> range(A, B + 1, N)."""
    step = 1
    if isinstance(spec, str) and (m := _FRAMES.fullmatch(spec)):
        first, last, step = int(m[1]), int(m[2] or m[1]), int(m[3] or 1)
    elif isinstance(spec, list) and len(spec) == 2 and all(map(_integer, spec)):
        first, last = spec
    else:
        raise ValueError(f'must be "A-B", "A-BxN", "A" or [A, B] with whole frame numbers, got {spec!r}')
    if not 0 <= first <= last:
        raise ValueError(f"must run from a frame >= 0 to a frame no earlier, got {spec!r}")
    if step < 1:
        raise ValueError(f"must step by at least 1 frame, got {spec!r}")
    return range(first, last + 1, step)


def _span(frames: range) -> str:
    return f"{frames.start}-{frames[-1]}"


@dataclass(frozen=True)
class Config:
    """A checked config: everything to build any of its frames, and where they go.

    path : the config file as given. base_dir : its folder, absolute ([output] path
    resolves against it). data : the parsed TOML, includes merged, every key checked.
    frames : the frame numbers. fps : frames per second. output : where and how frames are
    written (``output.path`` absolute). origins : {table or (table, key): the file that
    defined it}, for tables an include defined. files : ((input file, sha256), ...) of
    every input file the config names, for :meth:`hash`.
    """

    path: Path
    base_dir: Path
    data: dict
    frames: range
    fps: float
    output: OutputSettings
    origins: dict = dataclasses.field(default_factory=dict)
    files: tuple = ()

    def time(self, frame: int) -> float:
        """Seconds from the first frame to ``frame``."""
        return (frame - self.frames.start) / self.fps

    def hash(self) -> str:
        """sha256 (hex) of everything that makes the frames: the tables (includes merged,
        overrides applied; of [output] all but path, overwrite and movie) and the contents
        of the input files. A frame on disk with this hash is the frame this config makes."""
        data = {**self.data, "output": {k: v for k, v in self.data.get("output", {}).items()
                                        if k not in UNHASHED_OUTPUT}}
        # the files by contents, not by where they are: a moved project keeps its hash
        text = json.dumps([data, sorted(digest for _, digest in self.files)], sort_keys=True, default=str)
        return hashlib.sha256(text.encode()).hexdigest()

    def frame_data(self, frame: int, skip=frozenset()) -> dict:
        """The tables at ``frame``: every keyframed value replaced by its value there
        (but in the tables of ``skip``, names or (array, index from 1), left as they are)."""
        def at_frame(name, value):
            if name in STATIC_TABLES or name in skip:
                return value
            if isinstance(value, list):
                return [t if (name, i) in skip else keyframes.resolve(t, frame) for i, t in enumerate(value, 1)]
            return keyframes.resolve(value, frame)

        return {k: at_frame(k, v) for k, v in self.data.items()}

    def scene(self, frame: int) -> tuple[Scene, RenderSettings]:
        """The scene and settings of ``frame``: a pure function of the config and frame."""
        if frame not in range(self.frames.start, self.frames[-1] + 1):
            raise ConfigError(f"{self.path}: frame {frame} is outside the config's frames {_span(self.frames)}")
        problems = _Problems()
        built = self._build(frame, problems)
        problems.raise_if_any()
        return built

    def check(self, frames) -> None:
        """Build every one of ``frames`` (then drop it), so a bad input of any frame is
        reported before rendering starts; ConfigError with every problem found."""
        problems = _Problems()
        for frame in frames:
            self._build(frame, problems)
        problems.raise_if_any(frames)

    def select_frames(self, spec: str | None) -> range:
        """The frames of a ``--frames`` spec (all when None); they must be the config's."""
        if spec is None:
            return self.frames
        problems = _Problems()
        frames = _Where(problems, self.path, "--frames").build(parse_frames, spec)
        problems.raise_if_any()
        if frames.start < self.frames.start or frames[-1] > self.frames[-1]:
            kind = "a still" if "animation" not in self.data else "[animation] frames"
            raise ConfigError(f"{self.path}: --frames {spec}: outside the config's frames "
                              f"{_span(self.frames)} ({kind})")
        return frames

    def with_overrides(self, *, method: str | None = None, out: str | os.PathLike | None = None,
                       overwrite: bool | None = None) -> "Config":
        """A copy with the command line's overrides: ``method`` replaces [render] method,
        ``out`` the output pattern (resolved against the working directory), ``overwrite``
        [output] overwrite. None keeps the config's value."""
        data, output = self.data, self.output
        if method is not None:
            data = {**data, "render": {**data.get("render", {}), "method": method}}
        if out is not None:
            try:
                output = dataclasses.replace(output, path=Path(out).absolute())
            except ValueError as e:
                raise ConfigError(f"--out {str(out)!r}: {e}") from None
        if overwrite is not None:
            output = dataclasses.replace(output, overwrite=overwrite)
        return dataclasses.replace(self, data=data, output=output)

    def _where(self, problems, name: str, label: str, frame: int | None) -> _Where:
        """A _Where for table ``name``, naming the file that defined it."""
        return _Where(problems, self.origins.get(name, self.path), label, origins_of(self.origins, name), frame,
                      animatable=name not in STATIC_TABLES)

    def _build(self, frame: int, found: _Problems, skip=frozenset()):
        """(Scene, RenderSettings) of ``frame``, or None with every problem reported into
        ``found``; tables in ``skip`` (those the document check found wrong) are not built."""
        problems = _Problems()
        built = self._assemble(frame, problems, skip)
        for message, frames in problems.found.items():
            found.found.setdefault(message, []).extend(frames)
        return None if problems.found else built

    def _assemble(self, frame: int, problems: _Problems, skip):
        data = self.frame_data(frame, skip)
        render = self._where(problems, "render", "[render]", frame)
        settings = camera = None
        if "render" not in skip:
            settings = render.build(RenderSettings, **{k: v for k, v in data.get("render", {}).items()
                                                       if k != "background"})
        if "camera" not in skip:
            camera = self._where(problems, "camera", "[camera]", frame).build(Camera, **data["camera"])
        lights = []
        for i, table in enumerate(data.get("lights", []), 1):
            if ("lights", i) not in skip:
                where = self._where(problems, "lights", f"[[lights]] #{i}", frame)
                lights.append(where.build(LIGHTS[table["type"]], **{k: v for k, v in table.items() if k != "type"}))
        built = [(i, table, self._volume(problems, i, table, frame, camera))
                 for i, table in enumerate(data.get("volumes", []), 1) if ("volumes", i) not in skip]
        volumes = [v for _, _, v in built]
        lights += self._volume_lights(problems, built, volumes, frame)
        if not (skip or problems.found or camera is None):
            background = {k: v for k, v in data.get("render", {}).items() if k == "background"}
            scene = render.build(Scene, camera, volumes, lights, **background)
            if scene is not None and self._fits(problems, scene, data, frame):
                return scene, settings
        return None

    def _fits(self, problems: _Problems, scene: Scene, data: dict, frame: int) -> bool:
        """Whether the frame's image and grids fit this machine's memory (reported if not)."""
        limit, cam = memory_bytes(), scene.camera
        pixels = cam.width * cam.height * BYTES_PER_PIXEL
        needs = [(self._where(problems, "camera", "[camera]", frame),
                  "width" if cam.width >= cam.height else "height", f"a {cam.width}x{cam.height} frame", pixels)]
        for i, (v, table) in enumerate(zip(scene.volumes, data.get("volumes", [])), 1):
            nz, ny, nx = v.shape
            needs.append((self._where(problems, "volumes", f"[[volumes]] #{i}", frame),
                          "resolution" if "resolution" in table else None, f"a {nx}x{ny}x{nz} grid",
                          nx * ny * nz * BYTES_PER_VOXEL))
        total = sum(n[3] for n in needs)
        for where, key, what, need in needs:
            if need > limit or (total > limit and need == max(n[3] for n in needs)):
                where.report(key, f"{what} needs about {size_text(need)} of memory"
                             f"{'' if need > limit else f' (the frame {size_text(total)} in all)'}, "
                             f"more than this machine's {size_text(limit)}")
                return False
        return True

    def _volume_lights(self, problems: _Problems, built: list, volumes: list, frame: int) -> list:
        """The lights volume types add to the scene (VolumeType.lights), of the volumes
        built: (index from 1, table, Volume or None) each."""
        lights = []
        folder = Path(self.origins.get("volumes", self.path)).absolute().parent
        for i, table, vol in built:
            vtype = VOLUME_TYPES[table["type"]]
            if vtype.lights is None or vol is None:
                continue
            where = self._where(problems, "volumes", f"[[volumes]] #{i}", frame)
            own = {k: v for k, v in table.items() if k in vtype.keys}
            lights += where.build(vtype.lights, own, frame, self.time(frame), folder, vol, volumes) or []
        return lights

    def _material(self, where: _Where, table: dict, vtype, folder: Path) -> Material | None:
        kwargs = {f.name: table[f.name] for f in dataclasses.fields(Material) if f.name in table}
        if vtype.material is not None:
            kwargs = where.build(vtype.material, {k: v for k, v in table.items() if k in vtype.keys}, kwargs)
            if kwargs is None:
                return None
        if isinstance(kwargs.get("emission"), dict) and kwargs["emission"].get("type") == "blackbody":
            kwargs["emission"] = where.build(_with_fuel, kwargs["emission"], folder)
        if "phase" in kwargs:
            kwargs["phase"] = where.build(Phase.from_spec, kwargs["phase"], report_as="phase")
        if "attenuation" in kwargs:
            kwargs["attenuation"] = where.build(Attenuation, **kwargs["attenuation"])
        if not where.ok:
            return None
        return where.build(Material, **kwargs)

    def _volume(self, problems: _Problems, i: int, table: dict, frame: int, camera: Camera | None) -> Volume | None:
        where = self._where(problems, "volumes", f"[[volumes]] #{i}", frame)
        vtype = VOLUME_TYPES[table["type"]]
        own = {k: v for k, v in table.items() if k in vtype.keys}
        geometry = {k: v for k, v in table.items() if k in _GEOMETRY_KEYS}
        folder = Path(self.origins.get("volumes", self.path)).absolute().parent
        box = None if vtype.own_box else Box(np.asarray(geometry["bbox_min"], np.float64),
                                             np.asarray(geometry["bbox_max"], np.float64))
        if vtype.camera and camera is None:
            return None  # the camera's own problem, reported there
        # the channels first: a type's default material takes its keys (an explosion's fuel)
        # as they are, so their problems are the builder's to name
        built = where.build(vtype.build, own, frame, self.time(frame), folder, box,
                            **({"camera": camera} if vtype.camera else {}))
        material = None if built is None else self._material(where, table, vtype, folder)
        if material is None:
            return None
        channels, box = built if isinstance(built, tuple) else (built, box)
        geometry["bbox_min"], geometry["bbox_max"] = box
        geometry.setdefault("name", f"{vtype.name}{i}")
        return where.build(Volume, channels=channels, material=material, **geometry)


def _with_fuel(emission: dict, folder: Path) -> dict:
    """A blackbody ``emission`` table with its ``fuel`` (a skyfire.phenomena.fuels name)
    and ``fuel_file`` (the CSV of "custom", relative to ``folder``) made a Fuel, the
    keyword BlackbodyEmission takes; ValueError naming the key."""
    if "fuel" not in emission:
        if "fuel_file" in emission:
            raise ValueError("'emission.fuel_file' is the CSV of fuel = \"custom\", and 'emission.fuel' is missing")
        return emission
    out = {k: v for k, v in emission.items() if k != "fuel_file"}
    name, file = emission["fuel"], emission.get("fuel_file")
    if not isinstance(name, str):
        raise ValueError(f"'emission.fuel' must be a fuel name (one of {sorted(FUELS)}), got {name!r}")
    if name not in FUELS:
        raise ValueError(f"'emission.fuel' must be one of {sorted(FUELS)}, got {name!r}")
    if file is not None:
        if not isinstance(file, str):
            raise ValueError(f"'emission.fuel_file' must be a file path (a string), got {file!r}")
        if name != "custom":
            raise ValueError(f"'emission.fuel_file' is the CSV of fuel = \"custom\", not of fuel {name!r}")
        path = folder / file
        if not path.is_file():
            raise ValueError(f"'emission.fuel_file' no such file: {path}")
        stat = path.stat()
        out["fuel"] = _fuel_file(str(path), stat.st_mtime_ns, stat.st_size)
    elif name == "custom":
        raise ValueError("'emission.fuel_file' missing: fuel \"custom\" reads its table from a CSV file")
    else:
        out["fuel"] = fuel(name)
    return out


@functools.lru_cache(maxsize=8)
def _fuel_file(filename: str, mtime_ns: int, size: int):
    """The custom fuel of a CSV file, read once while it is unchanged on disk."""
    try:
        return fuel("custom", filename)
    except ValueError as e:
        raise ValueError(f"'emission.fuel_file' {e}") from None


def load_config(path: str | os.PathLike) -> Config:
    """Read a TOML scene config (and its includes) and check all of it, every frame
    included; raises one :class:`ConfigError` naming every problem found."""
    path = Path(path)
    problems = _Problems()
    data, origins = _read(path, problems, ())
    skip = _check_document(path, data, origins, problems)
    base_dir = path.absolute().parent

    frames, fps = range(1, 2), DEFAULT_FPS
    spec = data.get("animation")
    if isinstance(spec, dict) and "animation" not in skip:
        animation = _Where(problems, origins.get("animation", path), "[animation]")
        frames = animation.build(parse_frames, spec["frames"], report_as="frames") or frames
        fps = spec.get("fps", DEFAULT_FPS)
        if not fps > 0:
            animation.report("fps", f"must be > 0, got {fps}")
            fps = DEFAULT_FPS

    table = data.get("output", {}) if "output" not in skip else {}
    where = _Where(problems, origins.get("output", path), "[output]", origins_of(origins, "output"))
    output = where.build(OutputSettings, **{**table, "path": base_dir / table.get("path", DEFAULT_PATTERN)})
    if output is not None and output.movie and not _has_module("imageio_ffmpeg"):
        where.report("movie", "a movie needs the package imageio-ffmpeg: pip install 'skyfire[movie]'")

    files = tuple((str(p), _digest(str(p), p.stat().st_mtime_ns, p.stat().st_size))
                  for p in _input_files(path, data, origins, skip))
    config = Config(path, base_dir, data, frames, float(fps), output or OutputSettings(), origins, files)
    for frame in frames:
        config._build(frame, problems, skip)
    problems.raise_if_any(frames)
    return config


def origins_of(origins: dict, table: str) -> dict:
    """{key: file} of the keys of ``table`` that some file defined."""
    return {k: f for (t, k), f in ((k, f) for k, f in origins.items() if isinstance(k, tuple)) if t == table}


def _has_module(name: str) -> bool:
    import importlib.util
    return importlib.util.find_spec(name) is not None


@functools.lru_cache(maxsize=16)
def _digest(filename: str, mtime_ns: int, size: int) -> str:
    """sha256 of a file's contents (read again when it changed on disk)."""
    h = hashlib.sha256()
    with open(filename, "rb") as f:
        while chunk := f.read(1 << 20):
            h.update(chunk)
    return h.hexdigest()


def _input_files(path: Path, data: dict, origins: dict, skip) -> list[Path]:
    """The input files of the [[volumes]] tables (their keys of kind "file")."""
    folder = Path(origins.get("volumes", path)).absolute().parent
    tables = [t for i, t in enumerate(data.get("volumes", []), 1) if ("volumes", i) not in skip]
    emitted = [e["fuel_file"] for e in (t.get("emission") for t in tables)
               if isinstance(e, dict) and isinstance(e.get("fuel_file"), str) and (folder / e["fuel_file"]).is_file()]
    return [folder / table[k] for table in tables
            for k, kind in VOLUME_TYPES[table["type"]].keys.items() if kind == "file" and k in table] + \
        [folder / f for f in emitted]


def _read(path: Path, problems: _Problems, including: tuple) -> tuple[dict, dict]:
    """(data, origins) of ``path`` with its includes merged (origins: see Config)."""
    try:
        with path.open("rb") as f:
            data = tomllib.load(f)
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such config file") from None
    except OSError as e:
        raise ConfigError(f"{path}: cannot read: {e.strerror}") from None
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{path}: invalid TOML: {e}") from None
    includes = data.pop("include", [])
    includes = [includes] if isinstance(includes, str) else includes
    if not (isinstance(includes, list) and all(isinstance(i, str) for i in includes)):
        _Where(problems, path).report("include", f"must be a file name or an array of them, got {includes!r}")
        includes = []
    merged, origins = {}, {}
    for name in includes:
        included = path.parent / name
        if included.absolute() in {p.absolute() for p in (*including, path)}:
            raise ConfigError(f"{path}: 'include' {name!r}: includes itself (through {included})")
        if not included.is_file():
            raise ConfigError(f"{path}: 'include': no such config file: {included}")
        _merge(merged, origins, *_read(included, problems, (*including, path)))
    own = {name: path for name in data}
    own.update({(name, k): path for name, v in data.items() if isinstance(v, dict) for k in v})
    _merge(merged, origins, data, own)
    return merged, origins


def _merge(merged: dict, origins: dict, data: dict, data_origins: dict) -> None:
    """Merge ``data`` over ``merged``, tables key by key, anything else replaced; origins
    follow."""
    for name, value in data.items():
        if not (isinstance(value, dict) and isinstance(merged.get(name), dict)):
            for k in [k for k in origins if isinstance(k, tuple) and k[0] == name]:
                del origins[k]
            merged[name] = value
        else:
            merged[name] = {**merged[name], **value}
    origins.update(data_origins)


def _check_document(path: Path, data: dict, origins: dict, problems: _Problems) -> set:
    """Keys and value kinds of every table (values themselves: the dataclasses); returns
    the tables ("camera", ("volumes", 2), ...) found wrong, which are not built."""
    skip = set()
    top = _Where(problems, path)
    for name, value in data.items():
        file = origins.get(name, path)
        if name not in _TOP_TABLES:
            _Where(problems, file).unknown(name, _TOP_TABLES)
            skip.add(name)
        elif _TOP_TABLES[name] == "array" and not (isinstance(value, list) and all(isinstance(t, dict) for t in value)):
            _Where(problems, file).report(name, f"must be an array of tables, written [[{name}]]")
            skip.add(name)
            data[name] = []
        elif _TOP_TABLES[name] == "table" and not isinstance(value, dict):
            _Where(problems, file).report(name, f"must be a table, written [{name}]")
            skip.add(name)
            data[name] = {}

    def where(name, label):
        return _Where(problems, origins.get(name, path), label, origins_of(origins, name),
                      animatable=name not in STATIC_TABLES)

    if "camera" not in data or "camera" in skip:
        if "camera" not in skip:
            top.report(None, "[camera]: missing table (required)")
        skip.add("camera")
        data.setdefault("camera", {})
    elif not where("camera", "[camera]").check(data["camera"], _keys(Camera), _required(Camera)):
        skip.add("camera")
    render = data.get("render", {})
    if not where("render", "[render]").check(render, _RENDER_KEYS):
        skip.add("render")
    elif isinstance(render.get("multiple_scattering"), dict) and not where("render", "[render]").check(
            render["multiple_scattering"], _keys(MultipleScattering), prefix="multiple_scattering."):
        skip.add("render")
    if not where("output", "[output]").check(data.get("output", {}), _keys(OutputSettings)):
        skip.add("output")
    if "animation" in data and not where("animation", "[animation]").check(data["animation"], ANIMATION_KEYS,
                                                                           {"frames"}):
        skip.add("animation")
    skies = 0
    for i, table in enumerate(data.get("lights", []), 1):
        w = where("lights", f"[[lights]] #{i}")
        kind = _check_type(w, table, LIGHTS, "light")
        skies += kind == "sky"
        second_sky = kind == "sky" and skies > 1
        if second_sky:
            w.report("type", "a second sky light: a scene has at most one sky")
        if kind is None or not w.check(table, {"type": "string", **_keys(LIGHTS[kind])},
                                       _required(LIGHTS[kind])) or second_sky:
            skip.add(("lights", i))
    folder = Path(origins.get("volumes", path)).parent
    for i, table in enumerate(data.get("volumes", []), 1):
        w = where("volumes", f"[[volumes]] #{i}")
        kind = _check_type(w, table, VOLUME_TYPES, "volume")
        if kind is None:
            skip.add(("volumes", i))
            continue
        vtype = VOLUME_TYPES[kind]
        keys = {"type": "string", **vtype.keys, **_GEOMETRY_KEYS, **_keys(Material)}
        ok = w.check(table, keys, vtype.required | (set() if vtype.own_box else _GEOMETRY_REQUIRED), folder=folder)
        for k in sorted(_GEOMETRY_REQUIRED & set(table) if vtype.own_box else ()):
            w.report(k, f"volumes of type '{kind}' place their own box (it follows what they hold): remove '{k}'")
            ok = False
        if "phase" in table:
            ok &= w.check_phase("phase", table["phase"])
        if isinstance(table.get("attenuation"), dict):
            ok &= w.check(table["attenuation"], _keys(Attenuation), prefix="attenuation.")
        if not ok:
            skip.add(("volumes", i))
    return skip


def _check_type(where: _Where, table: dict, registry: dict, what: str) -> str | None:
    if "type" not in table:
        where.report("type", f"missing (required; one of {', '.join(sorted(registry))})")
    elif not where.check_kind("type", table["type"], "string"):
        pass
    elif table["type"] not in registry:
        where.report("type", f"unknown {what} type {table['type']!r} (known: {', '.join(sorted(registry))})")
    else:
        return table["type"]
    return None
