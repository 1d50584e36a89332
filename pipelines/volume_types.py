"""Volume types of ``[[volumes]]`` tables: a registry from the ``type`` key to a density builder.

A new type is one builder function and one decorator::

    @volume_type("pulse", keys={"peak": "number"}, required=("peak",))
    def pulse(table, frame, time, config_dir, box):
        ...
        return channels  # {name: (nz, ny, nx) float32 array}, a render ChannelProvider, or phenomena data

The builder gets ``table``, holding only its own keys (already checked: no unknown key,
required ones present, each value of its kind), the frame number, the frame's time in
seconds, ``(frame - first) / fps``, the config file's folder (for relative paths) and the
table's :class:`Box`. It returns the volume's channels (what render.Volume takes: a dict of
arrays, a ChannelProvider or plain data of skyfire.phenomena.data), or ``(channels, Box)``
when the volume's box moves with time (a cloud drifting with the wind). It is called once per frame and must
depend on nothing else. The config layer handles the keys
every volume shares: ``bbox_min``, ``bbox_max``, ``rotation``, ``name`` and the Material
fields, so a type's keys may not reuse those names.

``own_box=True``: the type places its box itself (an explosion's follows its fireball);
its tables take no ``bbox_min`` / ``bbox_max``, the builder gets ``box = None`` and
returns ``(channels, Box)``. ``material``: ``(table, keys) -> keys``, the type's default
Material keys completed from the table's own (``keys``: the Material keys the table
sets), for a type whose medium needs more than Material's defaults.

A builder rejects a bad value by raising ValueError with a message that starts with the
quoted key (``"'file' no such file: ..."``, the convention of render/scene.py); the config
layer turns it into a ConfigError naming the config file and the table.

Kinds of keys (checked by pipelines/config.py): "number" (finite int or float), "integer",
"string", "bool", "vec3" (3 numbers), "rgb" (a number or 3 numbers), "table".
"""
from __future__ import annotations

import dataclasses
import functools
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, NamedTuple

import numpy as np

from skyfire.phenomena.cloud import DEFAULT_RESOLUTION, Cloud
from skyfire.phenomena.explosion import DEFAULT_RESOLUTION as EXPLOSION_RESOLUTION, Explosion
from skyfire.render import Material, Volume
from skyfire.render.blackbody import blackbody_xyz

# Keys the config layer owns in every [[volumes]] table.
SHARED_KEYS = frozenset({"type"} | {f.name for f in dataclasses.fields(Volume)}
                        | {f.name for f in dataclasses.fields(Material)})


class Box(NamedTuple):
    """World corners of a volume's box, (3,) float64 each."""

    bbox_min: np.ndarray
    bbox_max: np.ndarray


@dataclass(frozen=True)
class VolumeType:
    """name : the ``type`` value. build : ``(table, frame, time, config_dir, box) -> channels``
    (or ``(channels, box)``).
    keys : type-specific key -> kind. required : keys that must be present.
    own_box : the builder places the box (module doc). material : None, or the type's
    default Material keys (module doc)."""

    name: str
    build: Callable
    keys: dict
    required: frozenset
    own_box: bool = False
    material: Callable | None = None


VOLUME_TYPES: dict[str, VolumeType] = {}


def volume_type(name: str, *, keys: dict[str, str], required=(), own_box: bool = False,
                material: Callable | None = None):
    """Decorator registering ``build`` as the builder of ``[[volumes]]`` tables with
    ``type = name``; ``keys`` maps each type-specific key to its kind; ``own_box`` and
    ``material`` as VolumeType's."""
    clash = SHARED_KEYS & set(keys)
    if clash:
        raise ValueError(f"volume type {name!r}: keys {sorted(clash)} belong to every volume")
    if not set(required) <= set(keys):
        raise ValueError(f"volume type {name!r}: required keys {sorted(set(required) - set(keys))} "
                         "are not among its keys")

    def register(build: Callable) -> Callable:
        if name in VOLUME_TYPES:
            raise ValueError(f"volume type {name!r} is already registered")
        VOLUME_TYPES[name] = VolumeType(name, build, dict(keys), frozenset(required), own_box, material)
        return build

    return register


@volume_type("grid", keys={"file": "file", "key": "string", "temperature": "file", "temperature_key": "string"})
def grid(table: dict, frame: int, time: float, config_dir: Path, box: Box) -> dict:
    """Static channels read from files (simulation output): ``file``, the density, a .npy
    array or one array of a .npz archive named by ``key`` (optional when the archive holds
    one array); ``temperature`` (kelvin), the same with ``temperature_key`` (the archive may
    be ``file``'s). At least one of the two. Arrays are (nz, ny, nx), x fastest
    (render/scene.py's grid convention), of any real dtype, >= 0; returned as float32.
    ``frame``, ``time`` and ``box`` are unused: the grids do not animate."""
    if "file" not in table and "temperature" not in table:
        raise ValueError("'file' missing: a grid volume needs a 'file' (its density), a 'temperature', or both")
    channels = {}
    for name, path_key, array_key in (("density", "file", "key"), ("temperature", "temperature", "temperature_key")):
        if array_key in table and path_key not in table:
            raise ValueError(f"'{array_key}' names an array of '{path_key}', which is missing")
        if path_key in table:
            channels[name] = _grid_file(config_dir, path_key, table[path_key], array_key, table.get(array_key))
    shapes = {k: a.shape for k, a in channels.items()}
    if len(set(shapes.values())) != 1:
        raise ValueError(f"'temperature' must have the density's shape: {shapes}")
    return channels


def _grid_file(config_dir: Path, what: str, name: str, key_name: str, key: str | None) -> np.ndarray:
    """The array of a channel from file `name` (the value of key `what`; see grid), the one
    named `key` (the value of key `key_name`) in a .npz archive."""
    path = Path(config_dir) / name
    if path.suffix.lower() not in (".npy", ".npz"):
        raise ValueError(f"'{what}' must be a .npy or .npz file, got {name!r}")
    if key is not None and path.suffix.lower() != ".npz":
        raise ValueError(f"'{key_name}' applies to .npz files only, and {path.name} is not one")
    try:
        stat = path.stat()
    except FileNotFoundError:
        raise ValueError(f"'{what}' no such file: {path}") from None
    # every frame of an animation (and the up-front check of all frames) asks for the same
    # file: read and check it once while it is unchanged on disk; each frame gets its own copy
    return _load_grid(what, key_name, str(path), key, stat.st_mtime_ns, stat.st_size).copy()


@functools.lru_cache(maxsize=4)
def _load_grid(what: str, key_name: str, filename: str, key: str | None, mtime_ns: int, size: int) -> np.ndarray:
    path = Path(filename)
    try:
        loaded = np.load(path, allow_pickle=False)
    except FileNotFoundError:
        raise ValueError(f"'{what}' no such file: {path}") from None
    except (OSError, ValueError) as e:
        raise ValueError(f"'{what}' cannot read {path}: {e}") from None
    source = path.name
    if isinstance(loaded, np.lib.npyio.NpzFile):
        with loaded:
            names = loaded.files
            if key is None and len(names) != 1:
                raise ValueError(f"'{key_name}' is needed: {path.name} holds {len(names)} arrays {names}")
            key = names[0] if key is None else key
            if key not in names:
                raise ValueError(f"'{key_name}' {key!r} is not in {path.name}, which holds {names}")
            grid = loaded[key]
        source = f"{path.name}[{key!r}]"
    else:
        grid = loaded
    # Volume checks these as well, but only its message can name the file.
    if grid.ndim != 3 or grid.size == 0:
        raise ValueError(f"'{what}' {source}: must hold a 3D array (nz, ny, nx), got shape {grid.shape}")
    if not (np.issubdtype(grid.dtype, np.integer) or np.issubdtype(grid.dtype, np.floating)):
        raise ValueError(f"'{what}' {source}: must hold real numbers, got dtype {grid.dtype}")
    grid = grid.astype(np.float32, copy=False)
    if not np.all(np.isfinite(grid)):
        raise ValueError(f"'{what}' {source}: contains NaN or infinity")
    if grid.min() < 0:
        raise ValueError(f"'{what}' {source}: must be >= 0, min {float(grid.min())}")
    grid.setflags(write=False)  # the cached original: frames get copies
    return grid


# Cloud keys whose dataclass annotation does not give their kind; "bbox_min"/"bbox_max"
# are the volume's box (shared keys), handed to the builder as `box`.
_CLOUD_KINDS = {"placement": "string", "count": "integer", "seed": "integer", "mesh": "file",
                "file": "file", "radius": "number", "levels": "integer", "radius_ratio": "number",
                "weight": "number", "noise_octaves": "integer", "noise_size": "integer",
                "noise_frequency": "number", "noise_amplitude": "number", "wind": "vec3",
                "noise_speed": "number_or_vec3", "growth": "number"}


@volume_type("cloud", keys={**_CLOUD_KINDS, "resolution": "count_or_3"})
def cloud(table: dict, frame: int, time: float, config_dir: Path, box: Box):
    """Metaball particles (:class:`skyfire.phenomena.Cloud`, whose fields are these keys)
    splatted on the device into a grid of ``resolution`` voxels (one number: along the
    longest box axis). The box drifts with ``wind``. ``mesh`` and ``file`` paths are
    relative to the config's folder."""
    # the particles do not depend on the grid: one Cloud for every resolution
    c = _cloud(_freeze({k: v for k, v in table.items() if k != "resolution"}), str(config_dir),
               tuple(box.bbox_min), tuple(box.bbox_max))
    data = c.metaballs(time, table.get("resolution", DEFAULT_RESOLUTION))
    return data, Box(data.bbox_min, data.bbox_max)


def _freeze(table: dict) -> tuple:
    return tuple(sorted((k, tuple(v) if isinstance(v, list) else v) for k, v in table.items()))


@functools.lru_cache(maxsize=8)
def _cloud(frozen: tuple, config_dir: str, bbox_min: tuple, bbox_max: tuple) -> Cloud:
    # One Cloud per table for all frames: placement and noise tile are made once.
    kwargs = {k: (list(v) if isinstance(v, tuple) else v) for k, v in frozen}
    for key in ("mesh", "file"):
        if key in kwargs:
            path = Path(config_dir) / kwargs[key]
            if not path.is_file():
                raise ValueError(f"'{key}' no such file: {path}")
            kwargs[key] = str(path)
    return Cloud(bbox_min=bbox_min, bbox_max=bbox_max, **kwargs)


# Explosion keys: each Explosion field's kind from its annotation, these by name
_EXPLOSION_NAMED = {"centre": "vec3", "fuel_file": "file"}
_ANNOTATED = {"int": "integer", "float": "number", "str": "string", "float | None": "number"}
_EXPLOSION_KINDS = {f.name: _EXPLOSION_NAMED.get(f.name) or _ANNOTATED[f.type] for f in dataclasses.fields(Explosion)}
# the default material of an explosion (explosion_material; the look in docs/explosion.md):
# soot's extinction per world unit at soot density 1 times the fireball's radius (thick
# where soot has formed, thin where the gas is hot), its albedo (soot is dark), and the
# exposure's temperature: 1 / Y of a black body at this fraction of the core's, so that
# thick gas there has radiance about 1 - albedo (the core, hotter, clips to yellow-white)
EXPLOSION_SIGMA_T_RADIUS = 16.0
EXPLOSION_ALBEDO = 0.15
EXPLOSION_EXPOSURE_FRACTION = 0.7


def explosion_material(own: dict, keys: dict) -> dict:
    """Material keys of an explosion table: ``keys`` (the table's own) over the defaults
    sigma_t = EXPLOSION_SIGMA_T_RADIUS / radius, albedo EXPLOSION_ALBEDO, and emission
    blackbody from the explosion's own ``fuel`` (and ``fuel_file``), physical, intensity
    1 / Y(EXPLOSION_EXPOSURE_FRACTION * core_temperature). A blackbody ``emission`` table
    takes from them what it does not set: the fuel, and for the physical mode the
    intensity."""
    defaults = {f.name: f.default for f in dataclasses.fields(Explosion)}
    radius, core = (own.get(k, defaults[k]) for k in ("radius", "core_temperature"))
    fuel = {k: own[k] for k in ("fuel", "fuel_file") if k in own} or {"fuel": defaults["fuel"]}
    emission = {"type": "blackbody", **fuel}
    out = {"albedo": EXPLOSION_ALBEDO}
    # a radius or temperature that is not > 0 is the explosion's own error (its builder's)
    if radius > 0:
        out["sigma_t"] = EXPLOSION_SIGMA_T_RADIUS / radius
    if core > 0:
        emission["intensity"] = 1.0 / float(blackbody_xyz(EXPLOSION_EXPOSURE_FRACTION * core)[1])
    given = keys.get("emission", emission)
    if isinstance(given, dict) and given.get("type") == "blackbody":
        physical = given.get("mode", "physical") == "physical"
        given = {**{k: v for k, v in emission.items() if physical or k != "intensity"},
                 **({} if "fuel" in given else fuel), **given}
    return {**out, **keys, "emission": given}


@volume_type("explosion", keys={**_EXPLOSION_KINDS, "time_offset": "number", "resolution": "count_or_3"},
             own_box=True, material=explosion_material)
def explosion(table: dict, frame: int, time: float, config_dir: Path, box: None):
    """A fireball (:class:`skyfire.phenomena.Explosion`, whose fields are these keys) at
    ``time_offset + time`` seconds after its detonation (``time_offset`` s, default 0: the
    explosion's age at the first frame; a still needs one), its particles splatted on the
    device into a grid of ``resolution`` cubic voxels (one number: a cube of that many a
    side; or [nx, ny, nz]) in a box that follows the fireball. ``fuel_file`` is relative
    to the config's folder. Its default material: :func:`explosion_material`."""
    own = {k: v for k, v in table.items() if k not in ("resolution", "time_offset")}
    age = table.get("time_offset", 0.0) + time
    if age < 0:
        raise ValueError(f"'time_offset' puts the frame at {age:g} s, before the detonation")
    data = _explosion(_freeze(own), str(config_dir)).metaballs(age, table.get("resolution", EXPLOSION_RESOLUTION))
    return data, Box(data.bbox_min, data.bbox_max)


@functools.lru_cache(maxsize=8)
def _explosion(frozen: tuple, config_dir: str) -> Explosion:
    # One Explosion per table for all frames: its labels and noise tile are made once.
    kwargs = {k: (list(v) if isinstance(v, tuple) else v) for k, v in frozen}
    if "fuel_file" in kwargs:
        kwargs["fuel_file"] = str(Path(config_dir) / kwargs["fuel_file"])
    try:
        return Explosion(**kwargs)
    except ValueError as e:
        if str(e).startswith("fuel file "):  # the CSV's own message: file and line
            raise ValueError(f"'fuel_file' {e}") from None
        raise
