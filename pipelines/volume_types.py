"""Volume types of ``[[volumes]]`` tables: a registry from the ``type`` key to a density builder.

A new type is one builder function and one decorator::

    @volume_type("cloud", keys={"particles": "string", "seed": "integer"}, required=("particles",))
    def cloud(table, frame, time, config_dir):
        ...
        return density  # (nz, ny, nx) float32 array >= 0, or a render.scene.DensityProvider

The builder gets ``table``, holding only its own keys (already checked: no unknown key,
required ones present, each value of its kind), the frame number, the frame's time in
seconds, ``(frame - first) / fps``, and the config file's folder (for relative paths). It is
called once per frame and must depend on nothing else. The config layer handles the keys
every volume shares: ``bbox_min``, ``bbox_max``, ``rotation``, ``name`` and the Material
fields, so a type's keys may not reuse those names.

A builder rejects a bad value by raising ValueError with a message that starts with the
quoted key (``"'file' no such file: ..."``, the convention of render/scene.py); the config
layer turns it into a ConfigError naming the config file and the table.

Kinds of keys (checked by pipelines/config.py): "number" (finite int or float), "integer",
"string", "bool", "vec3" (3 numbers), "rgb" (a number or 3 numbers), "table".
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from skyfire.render import Material, Volume

# Keys the config layer owns in every [[volumes]] table.
SHARED_KEYS = frozenset({"type"} | {f.name for f in dataclasses.fields(Volume)}
                        | {f.name for f in dataclasses.fields(Material)})


@dataclass(frozen=True)
class VolumeType:
    """name : the ``type`` value. build : ``(table, frame, time, config_dir) -> density``.
    keys : type-specific key -> kind. required : keys that must be present."""

    name: str
    build: Callable
    keys: dict
    required: frozenset


VOLUME_TYPES: dict[str, VolumeType] = {}


def volume_type(name: str, *, keys: dict[str, str], required=()):
    """Decorator registering ``build`` as the builder of ``[[volumes]]`` tables with
    ``type = name``; ``keys`` maps each type-specific key to its kind."""
    clash = SHARED_KEYS & set(keys)
    if clash:
        raise ValueError(f"volume type {name!r}: keys {sorted(clash)} belong to every volume")
    if not set(required) <= set(keys):
        raise ValueError(f"volume type {name!r}: required keys {sorted(set(required) - set(keys))} "
                         "are not among its keys")

    def register(build: Callable) -> Callable:
        if name in VOLUME_TYPES:
            raise ValueError(f"volume type {name!r} is already registered")
        VOLUME_TYPES[name] = VolumeType(name, build, dict(keys), frozenset(required))
        return build

    return register


@volume_type("grid", keys={"file": "string", "key": "string"}, required=("file",))
def grid(table: dict, frame: int, time: float, config_dir: Path) -> np.ndarray:
    """A static density grid read from ``file``: a .npy array, or one array of a .npz
    archive named by ``key`` (optional when the archive holds one array). The array is
    (nz, ny, nx), x fastest (render/scene.py's grid convention), of any real dtype, >= 0;
    returned as float32. ``frame`` and ``time`` are unused: the grid does not animate."""
    path = Path(config_dir) / table["file"]
    key = table.get("key")
    if path.suffix.lower() not in (".npy", ".npz"):
        raise ValueError(f"'file' must be a .npy or .npz file, got {table['file']!r}")
    if key is not None and path.suffix.lower() != ".npz":
        raise ValueError(f"'key' applies to .npz files only, and {path.name} is not one")
    try:
        loaded = np.load(path, allow_pickle=False)
    except FileNotFoundError:
        raise ValueError(f"'file' no such file: {path}") from None
    except (OSError, ValueError) as e:
        raise ValueError(f"'file' cannot read {path}: {e}") from None
    source = path.name
    if isinstance(loaded, np.lib.npyio.NpzFile):
        with loaded:
            names = loaded.files
            if key is None and len(names) != 1:
                raise ValueError(f"'key' is needed: {path.name} holds {len(names)} arrays {names}")
            key = names[0] if key is None else key
            if key not in names:
                raise ValueError(f"'key' {key!r} is not in {path.name}, which holds {names}")
            density = loaded[key]
        source = f"{path.name}[{key!r}]"
    else:
        density = loaded
    # Volume checks these as well, but only its message can name the file.
    if density.ndim != 3 or density.size == 0:
        raise ValueError(f"'file' {source}: must hold a 3D array (nz, ny, nx), got shape {density.shape}")
    if not (np.issubdtype(density.dtype, np.integer) or np.issubdtype(density.dtype, np.floating)):
        raise ValueError(f"'file' {source}: must hold real numbers, got dtype {density.dtype}")
    density = density.astype(np.float32, copy=False)
    if not np.all(np.isfinite(density)):
        raise ValueError(f"'file' {source}: density contains NaN or infinity")
    if density.min() < 0:
        raise ValueError(f"'file' {source}: density must be >= 0, min {float(density.min())}")
    return density
