"""Scene config files (TOML) -> :class:`Config` -> one ``(Scene, RenderSettings)`` per frame.

Tables and keys are the names of the scene model (one name per idea: config key = dataclass
field = keyword argument):

- ``[camera]``: :class:`~skyfire.render.Camera` fields.
- ``[render]``: :class:`~skyfire.render.RenderSettings` fields, plus ``background`` (RGB
  radiance, :attr:`Scene.background`).
- ``[output]``: :class:`~skyfire.pipelines.export.OutputSettings` fields.
- ``[animation]`` (optional): ``frames = "A-B"`` or ``[A, B]`` (inclusive), ``fps`` (24).
  Without it the config is a still: frame 1. A frame's time is ``(frame - A) / fps`` seconds.
- ``[[lights]]``: ``type`` (a key of ``render.scene.LIGHTS``) plus that light's fields.
- ``[[volumes]]``: ``type`` (a key of :data:`~skyfire.pipelines.volume_types.VOLUME_TYPES`),
  the type's own keys, ``bbox_min``, ``bbox_max``, ``rotation`` (Euler degrees), ``name``,
  and the :class:`~skyfire.render.Material` fields (``phase`` and ``attenuation`` as tables).

Relative paths resolve against the config file's folder. Every error is one
:class:`ConfigError` naming the file, the table and the key, e.g.
``scene.toml: [[volumes]] #1 'sigma_t': must be a finite number >= 0, got -1.0``.
"""
from __future__ import annotations

import dataclasses
import difflib
import math
import os
import re
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from skyfire.render import LIGHTS, Attenuation, Camera, Material, Phase, RenderSettings, Scene, Volume

from .export import DEFAULT_PATTERN, OutputSettings
from .volume_types import VOLUME_TYPES, Box


class ConfigError(ValueError):
    """A config that cannot be rendered; the message names the file, table and key."""


def _number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _vec3(v) -> bool:
    return isinstance(v, list) and len(v) == 3 and all(map(_number, v))


# kind -> (what the error message says a value must be, test)
KINDS = {
    "number": ("a finite number", _number),
    "integer": ("an integer", lambda v: isinstance(v, int) and not isinstance(v, bool)),
    "string": ("a string", lambda v: isinstance(v, str)),
    "bool": ("true or false", lambda v: isinstance(v, bool)),
    "vec3": ("3 finite numbers [x, y, z]", _vec3),
    "rgb": ("a finite number or 3 finite numbers [r, g, b]", lambda v: _number(v) or _vec3(v)),
    "table": ("a table", lambda v: isinstance(v, dict)),
    "number_or_vec3": ("a finite number or 3 finite numbers", lambda v: _number(v) or _vec3(v)),
    "count_or_3": ("a positive integer or 3 of them [nx, ny, nz]",
                   lambda v: (isinstance(v, int) and not isinstance(v, bool))
                   or (isinstance(v, list) and len(v) == 3 and all(isinstance(x, int) and not isinstance(x, bool) for x in v))),
    "phase": ("a phase type name or a table {type = ..., ...}", lambda v: isinstance(v, (str, dict))),
    "emission": ("a finite number, 3 finite numbers [r, g, b] or a table {type = ..., ...}",
                 lambda v: _number(v) or _vec3(v) or isinstance(v, dict)),
    "frames": ('"A-B", "A" or [A, B]', lambda v: isinstance(v, (str, list))),
}
# Kinds of keys whose dataclass annotation does not tell (arrays, nested tables, paths);
# other keys take theirs from the annotation (_ANNOTATION_KINDS); a key with neither is
# left to its dataclass to check.
KEY_KINDS = {
    "position": "vec3", "look_at": "vec3", "up": "vec3", "direction": "vec3",
    "bbox_min": "vec3", "bbox_max": "vec3", "rotation": "vec3",
    "albedo": "rgb", "emission": "emission", "irradiance": "rgb", "intensity": "rgb",
    "radiance": "rgb", "background": "rgb",
    "phase": "phase", "attenuation": "table", "path": "string",
}
_ANNOTATION_KINDS = {"float": "number", "int": "integer", "str": "string", "bool": "bool"}
ANIMATION_KEYS = {"frames": "frames", "fps": "number"}
DEFAULT_FPS = 24.0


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


class _Where:
    """A table of one config file, to check its keys and report errors there."""

    def __init__(self, file: Path, table: str = ""):
        self.file, self.table = file, table

    def error(self, key: str | None, message: str) -> ConfigError:
        place = " ".join(p for p in (self.table, f"'{key}'" if key else "") if p)
        return ConfigError(f"{self.file}: {place}: {message}" if place else f"{self.file}: {message}")

    def build(self, make, *args, report_as: str | None = None, **kwargs):
        """``make(*args, **kwargs)`` with its ValueError reported here, under the key
        ``report_as``, else the key the message starts with."""
        try:
            return make(*args, **kwargs)
        except ValueError as e:
            key, message = report_as, str(e)
            if key is None and (m := _KEYED_MESSAGE.fullmatch(message)):
                key, message = m.groups()
            raise self.error(key, message) from None

    def check(self, table: dict, keys: dict, required=(), prefix: str = "") -> None:
        """No unknown key, every required key present, each value of its kind."""
        for k, v in table.items():
            if k not in keys:
                raise self.unknown(prefix + k, keys)
            if keys[k] is not None:
                self.check_kind(prefix + k, v, keys[k])
        missing = sorted(set(required) - set(table))
        if missing:
            raise self.error(prefix + missing[0], "missing (required)")

    def unknown(self, key: str, known) -> ConfigError:
        close = difflib.get_close_matches(key.rpartition(".")[2], known, n=1, cutoff=0.7)
        hint = f"did you mean '{close[0]}'?" if close else f"known: {', '.join(sorted(known))}"
        return self.error(key, f"unknown key ({hint})")

    def check_kind(self, key: str, value, kind: str) -> None:
        what, test = KINDS[kind]
        if not test(value):
            raise self.error(key, f"must be {what}, got {value!r}")

    def check_phase(self, key: str, value) -> None:
        """Value types in a phase spec (render.phase.Phase.from_spec names unknown keys):
        'type' a string, 'lobes' an array of tables, any other key a number."""
        self.check_kind(key, value, "phase")
        for k, v in (value.items() if isinstance(value, dict) else ()):
            sub = f"{key}.{k}"
            if k == "lobes":
                if not (isinstance(v, list) and all(isinstance(lobe, dict) for lobe in v)):
                    raise self.error(sub, f"must be an array of tables, got {v!r}")
                for j, lobe in enumerate(v, 1):
                    self.check_phase(f"{sub}[{j}]", lobe)
            else:
                self.check_kind(sub, v, "string" if k == "type" else "number")


_FRAMES = re.compile(r"\s*(\d+)\s*(?:-\s*(\d+)\s*)?")


def parse_frames(spec) -> range:
    """``"A-B"``, ``"A"`` or ``[A, B]`` (inclusive integers, 0 <= A <= B) -> range(A, B + 1)."""
    if isinstance(spec, str) and (m := _FRAMES.fullmatch(spec)):
        first, last = int(m[1]), int(m[2] or m[1])
    elif isinstance(spec, list) and len(spec) == 2 and all(KINDS["integer"][1](x) for x in spec):
        first, last = spec
    else:
        raise ValueError(f'must be "A-B", "A" or [A, B] with whole frame numbers, got {spec!r}')
    if not 0 <= first <= last:
        raise ValueError(f"must run from a frame >= 0 to a frame no earlier, got {spec!r}")
    return range(first, last + 1)


def _span(frames: range) -> str:
    return f"{frames.start}-{frames[-1]}"


@dataclass(frozen=True)
class Config:
    """A checked config: everything to build any of its frames, and where they go.

    path : the config file as given. base_dir : its folder, absolute (relative paths in
    ``data`` resolve against it). data : the parsed TOML, every key checked. frames : the
    frame numbers. fps : frames per second. output : where and how frames are written
    (``output.path`` absolute).
    """

    path: Path
    base_dir: Path
    data: dict
    frames: range
    fps: float
    output: OutputSettings

    def __post_init__(self):
        # Build the frame-independent parts once, so their errors come at load time.
        self.settings()
        self._camera()
        self._lights()
        for i, table in enumerate(self.data.get("volumes", []), 1):
            self._material(_Where(self.path, f"[[volumes]] #{i}"), table)

    def time(self, frame: int) -> float:
        """Seconds from the first frame to ``frame``."""
        return (frame - self.frames.start) / self.fps

    def settings(self) -> RenderSettings:
        render = {k: v for k, v in self.data.get("render", {}).items() if k != "background"}
        return _Where(self.path, "[render]").build(RenderSettings, **render)

    def scene(self, frame: int) -> tuple[Scene, RenderSettings]:
        """The scene and settings of ``frame``: a pure function of the config and frame."""
        if frame not in self.frames:
            raise ConfigError(f"{self.path}: frame {frame} is outside the config's frames {_span(self.frames)}")
        time = self.time(frame)
        volumes = [self._volume(i, table, frame, time) for i, table in enumerate(self.data.get("volumes", []), 1)]
        background = {k: v for k, v in self.data.get("render", {}).items() if k == "background"}
        scene = _Where(self.path, "[render]").build(Scene, self._camera(), volumes, self._lights(), **background)
        return scene, self.settings()

    def check(self, frames) -> None:
        """Build every one of ``frames`` (then drop it), so a bad input of any frame is
        reported before rendering starts."""
        for frame in frames:
            self.scene(frame)

    def select_frames(self, spec: str | None) -> range:
        """The frames of a ``--frames`` spec (all when None); they must be the config's."""
        if spec is None:
            return self.frames
        frames = _Where(self.path, "--frames").build(parse_frames, spec)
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

    def _camera(self) -> Camera:
        return _Where(self.path, "[camera]").build(Camera, **self.data["camera"])

    def _lights(self) -> list:
        lights = []
        for i, table in enumerate(self.data.get("lights", []), 1):
            kwargs = {k: v for k, v in table.items() if k != "type"}
            lights.append(_Where(self.path, f"[[lights]] #{i}").build(LIGHTS[table["type"]], **kwargs))
        return lights

    def _material(self, where: _Where, table: dict) -> Material:
        kwargs = {f.name: table[f.name] for f in dataclasses.fields(Material) if f.name in table}
        if "phase" in kwargs:
            kwargs["phase"] = where.build(Phase.from_spec, kwargs["phase"], report_as="phase")
        if "attenuation" in kwargs:
            kwargs["attenuation"] = where.build(Attenuation, **kwargs["attenuation"])
        return where.build(Material, **kwargs)

    def _volume(self, i: int, table: dict, frame: int, time: float) -> Volume:
        where = _Where(self.path, f"[[volumes]] #{i}")
        vtype = VOLUME_TYPES[table["type"]]
        own = {k: v for k, v in table.items() if k in vtype.keys}
        geometry = {k: v for k, v in table.items() if k in _GEOMETRY_KEYS}
        box = Box(np.asarray(geometry["bbox_min"], np.float64), np.asarray(geometry["bbox_max"], np.float64))
        built = where.build(vtype.build, own, frame, time, self.base_dir, box)
        channels, box = built if isinstance(built, tuple) else (built, box)
        geometry["bbox_min"], geometry["bbox_max"] = box
        geometry.setdefault("name", f"{vtype.name}{i}")
        return where.build(Volume, channels=channels, material=self._material(where, table), **geometry)


def load_config(path: str | os.PathLike) -> Config:
    """Read and check a TOML scene config; raises :class:`ConfigError` on any problem
    that does not need a frame's inputs (those :meth:`Config.check` finds)."""
    path = Path(path)
    try:
        with path.open("rb") as f:
            data = tomllib.load(f)
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such config file") from None
    except OSError as e:
        raise ConfigError(f"{path}: cannot read: {e.strerror}") from None
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{path}: invalid TOML: {e}") from None
    _check_document(path, data)
    base_dir = path.absolute().parent

    animation = _Where(path, "[animation]")
    spec = data.get("animation", {})
    frames = animation.build(parse_frames, spec["frames"], report_as="frames") if spec else range(1, 2)
    fps = spec.get("fps", DEFAULT_FPS)
    if not fps > 0:
        raise animation.error("fps", f"must be > 0, got {fps}")

    table = data.get("output", {})
    output = _Where(path, "[output]").build(
        OutputSettings, **{**table, "path": base_dir / table.get("path", DEFAULT_PATTERN)})
    return Config(path, base_dir, data, frames, float(fps), output)


def _check_document(path: Path, data: dict) -> None:
    """Keys and value kinds of every table (values themselves: the dataclasses)."""
    top = _Where(path)
    for name, value in data.items():
        if name not in _TOP_TABLES:
            raise top.unknown(name, _TOP_TABLES)
        if _TOP_TABLES[name] == "array" and not (isinstance(value, list) and all(isinstance(t, dict) for t in value)):
            raise top.error(name, f"must be an array of tables, written [[{name}]]")
        if _TOP_TABLES[name] == "table" and not isinstance(value, dict):
            raise top.error(name, f"must be a table, written [{name}]")
    if "camera" not in data:
        raise _Where(path, "[camera]").error(None, "missing table (required)")
    _Where(path, "[camera]").check(data["camera"], _keys(Camera), _required(Camera))
    _Where(path, "[render]").check(data.get("render", {}), _RENDER_KEYS)
    _Where(path, "[output]").check(data.get("output", {}), _keys(OutputSettings))
    if "animation" in data:
        _Where(path, "[animation]").check(data["animation"], ANIMATION_KEYS, {"frames"})
    for i, table in enumerate(data.get("lights", []), 1):
        where = _Where(path, f"[[lights]] #{i}")
        cls = LIGHTS[_check_type(where, table, LIGHTS, "light")]
        where.check(table, {"type": "string", **_keys(cls)}, _required(cls))
    for i, table in enumerate(data.get("volumes", []), 1):
        where = _Where(path, f"[[volumes]] #{i}")
        vtype = VOLUME_TYPES[_check_type(where, table, VOLUME_TYPES, "volume")]
        keys = {"type": "string", **vtype.keys, **_GEOMETRY_KEYS, **_keys(Material)}
        where.check(table, keys, vtype.required | _GEOMETRY_REQUIRED)
        if "phase" in table:
            where.check_phase("phase", table["phase"])
        if "attenuation" in table:
            where.check(table["attenuation"], _keys(Attenuation), prefix="attenuation.")


def _check_type(where: _Where, table: dict, registry: dict, what: str) -> str:
    if "type" not in table:
        raise where.error("type", f"missing (required; one of {', '.join(sorted(registry))})")
    where.check_kind("type", table["type"], "string")
    if table["type"] not in registry:
        raise where.error("type", f"unknown {what} type {table['type']!r} (known: {', '.join(sorted(registry))})")
    return table["type"]
