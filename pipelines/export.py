"""Frame export: the ``[output]`` settings, OpenEXR frames and sRGB PNG previews.

EXR: the frame's premultiplied linear RGBA (channels R, G, B, A) as written by the renderer,
half (default) or float, ZIP-compressed, through OpenImageIO, with ``skyfire:*`` header
attributes (see :func:`frame_metadata`).

PNG preview view transform: the frame's RGB (radiance, already composited over the scene
background) is multiplied by ``2 ** exposure``, clamped to [0, 1], encoded with the sRGB
OETF (IEC 61966-2-1, piecewise: ``12.92 x`` below 0.0031308, else
``1.055 x ** (1/2.4) - 0.055``) and quantised to 8 bits (rounded); alpha is dropped. It is
a preview, not a display rendering: there is no tone curve, values above 1 clip.

Every file is written to a temporary name in its folder and moved into place with
``os.replace``, so a frame on disk is always complete; an existing file is never replaced
unless ``overwrite`` is set.
"""
from __future__ import annotations

import dataclasses
import functools
import os
import re
import uuid
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import OpenImageIO as oiio

from skyfire import __version__

EXR_DTYPES = ("half", "float")
# OpenEXR's lossless codecs; "zip" is what compositors default to, "none" the fastest to write
EXR_COMPRESSIONS = ("none", "rle", "zips", "zip", "piz", "pxr24")
DEFAULT_PATTERN = "out/frame.####.exr"
_FRAME_RUN = re.compile(r"#+")


@dataclass(frozen=True)
class OutputSettings:
    """The ``[output]`` table.

    path : output pattern with one run of '#', replaced by the zero-padded frame number
        (``out/frame.####.exr`` -> ``out/frame.0007.exr``); must end in .exr.
    png : also write an sRGB PNG preview beside each EXR (same name, .png).
    dtype : EXR pixel type, "half" or "float".
    overwrite : replace existing outputs (otherwise an existing output is an error).
    exposure : PNG preview exposure in stops (the EXR is never scaled).
    compression : EXR codec, one of EXR_COMPRESSIONS (all lossless; "pxr24" rounds float to
        24 bits).
    """

    path: Path = Path(DEFAULT_PATTERN)
    png: bool = False
    dtype: str = "half"
    overwrite: bool = False
    exposure: float = 0.0
    compression: str = "zip"

    def __post_init__(self):
        object.__setattr__(self, "path", Path(self.path))
        if len(_FRAME_RUN.findall(str(self.path))) != 1:
            raise ValueError(f"'path' needs exactly one run of '#' for the frame number, got '{self.path}'")
        if self.path.suffix.lower() != ".exr":
            raise ValueError(f"'path' must end in .exr, got '{self.path}'")
        if self.dtype not in EXR_DTYPES:
            raise ValueError(f"'dtype' must be one of {list(EXR_DTYPES)}, got {self.dtype!r}")
        if self.compression not in EXR_COMPRESSIONS:
            raise ValueError(f"'compression' must be one of {list(EXR_COMPRESSIONS)}, got {self.compression!r}")
        if not np.isfinite(self.exposure):
            raise ValueError(f"'exposure' must be a finite number of stops, got {self.exposure}")

    def frame_path(self, frame: int) -> Path:
        """The EXR path of ``frame``."""
        return Path(_FRAME_RUN.sub(lambda m: f"{frame:0{len(m.group())}d}", str(self.path)))

    def paths(self, frame: int) -> list[Path]:
        """Every file ``frame`` writes: the EXR, then the PNG preview if enabled."""
        exr = self.frame_path(frame)
        return [exr, exr.with_suffix(".png")] if self.png else [exr]

    def write(self, frame: int, rgba: np.ndarray, metadata: dict | None = None) -> list[Path]:
        """Write ``frame``'s EXR (with ``metadata``) and PNG preview; returns their paths."""
        exr, *png = self.paths(frame)
        written = [write_exr(exr, rgba, dtype=self.dtype, metadata=metadata, overwrite=self.overwrite,
                             compression=self.compression)]
        written += [write_png(p, rgba, exposure=self.exposure, overwrite=self.overwrite) for p in png]
        return written


def check_outputs(paths, overwrite: bool = False) -> None:
    """Raise FileExistsError naming the first of ``paths`` that exists, unless
    ``overwrite``; called for all frames before rendering starts."""
    if overwrite:
        return
    paths = list(paths)
    existing = [p for p in paths if os.path.lexists(p)]
    if existing:
        raise FileExistsError(f"output {existing[0]} already exists ({len(existing)} of {len(paths)} "
                              "outputs exist); use --overwrite or [output] overwrite = true")


def frame_metadata(*, frame: int, time: float, scene, settings, device: str, seconds: float,
                   timings: dict | None = None, ways: dict | None = None) -> dict:
    """EXR header attributes of a rendered frame: ``skyfire:version``, ``skyfire:frame``,
    ``skyfire:time`` (s), every render setting as ``skyfire:<field>`` (``skyfire:method``,
    ``skyfire:step``, ...), the camera as ``skyfire:camera:<field>``, ``skyfire:device``,
    ``skyfire:render_seconds`` (wall time of the render), ``skyfire:timing:<stage>`` (s) and
    what "auto" settings chose as ``skyfire:used:<setting>`` (``ways``, e.g. composite
    "slices", shading "ray": the Frame's metadata)."""
    md = {"Software": f"skyfire {__version__}", "skyfire:version": __version__,
          "skyfire:frame": frame, "skyfire:time": time}
    md.update({f"skyfire:{k}": v for k, v in settings.as_dict().items()})
    md.update({f"skyfire:camera:{f.name}": getattr(scene.camera, f.name)
               for f in dataclasses.fields(scene.camera)})
    md.update({"skyfire:device": device, "skyfire:render_seconds": seconds})
    md.update({f"skyfire:timing:{k}": v for k, v in (timings or {}).items()})
    md.update({f"skyfire:used:{k}": v for k, v in (ways or {}).items()})
    return md


def _check_rgba(rgba) -> np.ndarray:
    a = np.ascontiguousarray(rgba, np.float32)
    if a.ndim != 3 or a.shape[2] != 4 or min(a.shape) < 1:
        raise ValueError(f"rgba must be (height, width, 4), got shape {a.shape}")
    return a


def _set_attribute(spec: "oiio.ImageSpec", name: str, value) -> None:
    # bool before int: bool is an int subclass, and EXR has no bool attribute.
    if isinstance(value, (bool, np.bool_, int, np.integer)):
        spec.attribute(name, int(value))
    elif isinstance(value, (float, np.floating)):
        spec.attribute(name, float(value))
    elif isinstance(value, str):
        spec.attribute(name, value)
    else:
        v = np.asarray(value, np.float64).ravel()
        spec.attribute(name, oiio.TypeDesc(f"float[{v.size}]"), tuple(float(x) for x in v))


def _write_atomic(path: Path, write: Callable[[str], None], overwrite: bool) -> Path:
    """Call ``write(tmp)`` for a fresh name in ``path``'s folder, then move it to ``path``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if not overwrite and os.path.lexists(path):
        raise FileExistsError(f"output {path} already exists; use --overwrite or [output] overwrite = true")
    # Same folder, so os.replace is a rename on one file system; same suffix, so
    # OpenImageIO picks the format from the name.
    tmp = path.with_name(f".{path.stem}.{uuid.uuid4().hex}.tmp{path.suffix}")
    try:
        write(str(tmp))
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path


def _oiio_write(filename: str, spec: "oiio.ImageSpec", pixels: np.ndarray) -> None:
    out = oiio.ImageOutput.create(filename)
    if out is None:
        raise OSError(f"OpenImageIO cannot write {filename}: {oiio.geterror()}")
    ok = out.open(filename, spec) and out.write_image(pixels)
    error = out.geterror()
    ok = out.close() and ok
    if not ok:
        raise OSError(f"OpenImageIO could not write {filename}: {error or out.geterror()}")


_WORKERS = max(1, os.cpu_count() or 1)


@functools.lru_cache(maxsize=1)
def _pool():
    from concurrent.futures import ThreadPoolExecutor
    return ThreadPoolExecutor(_WORKERS)


def _to_half(rgba: np.ndarray) -> np.ndarray:
    """(H, W, 4) float32 -> float16 (round to nearest even, as OpenEXR's half), in bands of
    rows on every core: NumPy's cast releases the GIL, and in one thread it is a large part
    of the EXR write (OpenImageIO's own cast is slower still; docs/pocl-notes.md,
    section 4)."""
    out = np.empty(rgba.shape, np.float16)
    list(_pool().map(np.copyto, np.array_split(out, _WORKERS), np.array_split(rgba, _WORKERS)))
    return out


def write_exr(path, rgba: np.ndarray, *, dtype: str = "half", metadata: dict | None = None,
              overwrite: bool = False, compression: str = "zip") -> Path:
    """Write premultiplied linear RGBA, (H, W, 4) float32, as an OpenEXR file of ``dtype``
    ("half" or "float") pixels; ``metadata`` values (int, float, str or number arrays)
    become header attributes. Returns the path."""
    if dtype not in EXR_DTYPES:
        raise ValueError(f"'dtype' must be one of {list(EXR_DTYPES)}, got {dtype!r}")
    rgba = _check_rgba(rgba)
    spec = oiio.ImageSpec(rgba.shape[1], rgba.shape[0], 4, dtype)
    if compression not in EXR_COMPRESSIONS:
        raise ValueError(f"'compression' must be one of {list(EXR_COMPRESSIONS)}, got {compression!r}")
    spec.attribute("compression", compression)
    for name, value in (metadata or {}).items():
        _set_attribute(spec, name, value)
    pixels = _to_half(rgba) if dtype == "half" else rgba
    return _write_atomic(Path(path), lambda tmp: _oiio_write(tmp, spec, pixels), overwrite)


_BINS = 65536  # table bins over [0, 1]; an 8-bit code changes at most once per bin


@functools.lru_cache(maxsize=1)
def _srgb_codes() -> tuple[np.ndarray, np.ndarray]:
    """Tables of the 8-bit sRGB encoding, from colour-science's sRGB transfer functions:
    for bin b of [0, 1] (width 1 / (_BINS - 1)), the code at its lower edge and the linear
    value at which the next code begins. Code k begins where the encoded value is (k - 0.5)
    / 255; the steepest part of the curve (slope 12.92) puts codes 3e-4 apart, wider than
    a bin."""
    import colour  # ~2 s to import; only previews need it

    starts = colour.cctf_decoding((np.arange(1, 256) - 0.5) / 255.0, function="sRGB")
    lower = np.arange(_BINS) / (_BINS - 1.0)
    code = np.searchsorted(starts, lower, side="right")
    following = np.append(starts, np.inf)[code]
    return code.astype(np.uint8), following


def srgb_preview(rgba: np.ndarray, exposure: float = 0.0) -> np.ndarray:
    """The PNG preview of (H, W, 4) linear RGBA: (H, W, 3) uint8 sRGB (see the module
    docstring for the view transform). Computed through _srgb_codes: the same codes as
    rounding colour-science's encoding (ties aside), and faster; in bands of rows on every
    core (NumPy releases the GIL)."""
    code, following = _srgb_codes()
    rgba = _check_rgba(rgba)
    out = np.empty(rgba.shape[:2] + (3,), np.uint8)

    def encode(rows: slice) -> None:
        rgb = np.clip(rgba[rows, :, :3].astype(np.float64) * 2.0 ** exposure, 0.0, 1.0)
        b = (rgb * (_BINS - 1)).astype(np.int64)
        out[rows] = code[b] + (rgb >= following[b])

    bands = np.array_split(np.arange(rgba.shape[0]), _WORKERS)
    list(_pool().map(encode, [slice(int(r[0]), int(r[-1]) + 1) for r in bands if len(r)]))
    return out


def write_png(path, rgba: np.ndarray, *, exposure: float = 0.0, overwrite: bool = False) -> Path:
    """Write the 8-bit sRGB preview of (H, W, 4) linear RGBA (alpha dropped) as a PNG."""
    pixels = srgb_preview(rgba, exposure)
    spec = oiio.ImageSpec(pixels.shape[1], pixels.shape[0], 3, "uint8")
    # a preview: zlib level 1 with every row filtered "up" (libpng's PNG_FILTER_UP) writes
    # much faster than level 3 with libpng's per-row choice of filter, for slightly larger
    # files (docs/pocl-notes.md, section 4)
    spec.attribute("png:compressionLevel", 1)
    spec.attribute("png:filter", 32)
    return _write_atomic(Path(path), lambda tmp: _oiio_write(tmp, spec, pixels), overwrite)
