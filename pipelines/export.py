"""Frame export: the ``[output]`` settings, OpenEXR frames, sRGB PNG previews and movies.

EXR: the frame's premultiplied linear RGBA (channels R, G, B, A) as written by the renderer,
half (default) or float, ZIP-compressed (by pipelines/exr.py for "none", "zips" and "zip",
by OpenImageIO for the other codecs; the header's attribute types the same either way),
with the AOV layers asked for
(``emission.R/G/B``, ``scatter.R/G/B``, ``transmittance.Y``, ``depth.Z``: the names
compositors split layers by; depth always float) and header attributes: ``skyfire:*`` (see
:func:`frame_metadata`) and OpenEXR's standard ``chromaticities`` (Rec. 709 primaries, D65
white: the renderer's linear RGB), ``worldToCamera`` and ``worldToNDC`` (see
:func:`world_to_camera`, :func:`world_to_ndc`), from which a compositor rebuilds the camera.

A half EXR holds magnitudes up to 65504; a frame with larger values (a bright point light,
a lightning channel) is written as float, or clamped to 65504 (``half_overflow``), never
as infinity, and :meth:`OutputSettings.write` says which.

PNG preview view transform: the frame's RGB (radiance, already composited over the scene
background) is multiplied by ``2 ** exposure``, clamped to [0, 1], encoded with the sRGB
OETF (IEC 61966-2-1, piecewise: ``12.92 x`` below 0.0031308, else
``1.055 x ** (1/2.4) - 0.055``) and quantised to 8 bits (rounded); alpha is dropped. It is
a preview, not a display rendering: there is no tone curve, values above 1 clip. The movie
(MP4, H.264 through imageio-ffmpeg) shows the same pixels.

Every file is written to a temporary name in its folder and moved into place with
``os.replace``, so a frame on disk is always complete; an existing file is never replaced
unless ``overwrite`` is set.
"""
from __future__ import annotations

import dataclasses
import functools
import glob
import os
import re
import struct
import time
import uuid
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, NamedTuple

import numpy as np
import OpenImageIO as oiio

from skyfire import __version__

from . import exr

EXR_DTYPES = ("half", "float")
# OpenEXR's lossless codecs; "zip" is what compositors default to, "none" the fastest to write
EXR_COMPRESSIONS = ("none", "rle", "zips", "zip", "piz", "pxr24")
DEFAULT_PATTERN = "out/frame.####.exr"
# the frame number in a pattern: a run of '#' (its length the padding), printf's %d or
# %04d, Houdini's $F or $F4
FRAME_TOKEN = re.compile(r"#+|%(?:0(\d+))?d|\$F(\d)?")
# AOV name -> its channels in the EXR (``name.channel``), in the Frame's aovs order
AOV_CHANNELS = {"emission": ("R", "G", "B"), "scatter": ("R", "G", "B"), "transmittance": ("Y",),
                "depth": ("Z",)}
HALF_MAX = 65504.0  # the largest finite half
HALF_OVERFLOWS = ("float", "clamp")
# OpenEXR chromaticities of the renderer's linear RGB: Rec. 709 / sRGB primaries, D65 white
# (red x, y, green x, y, blue x, y, white x, y)
REC709_CHROMATICITIES = (0.64, 0.33, 0.30, 0.60, 0.15, 0.06, 0.3127, 0.3290)


class MissingAOVError(ValueError):
    """An AOV was asked for that the rendered frame does not have."""


def frame_padding(pattern) -> int | None:
    """The zero-padding of the one frame token in ``pattern``; ValueError unless there is
    exactly one."""
    tokens = list(FRAME_TOKEN.finditer(str(pattern)))
    if len(tokens) != 1:
        raise ValueError(f"'path' needs exactly one run of '#' (or %04d, or $F4) for the frame number, "
                         f"found {len(tokens)} in '{pattern}'")
    m = tokens[0]
    return len(m.group()) if m.group().startswith("#") else int(m.group(1) or m.group(2) or 0)


@dataclass(frozen=True)
class OutputSettings:
    """The ``[output]`` table.

    path : output pattern with one frame number token: a run of '#' (its length is the
        zero-padding: ``out/frame.####.exr`` -> ``out/frame.0007.exr``), ``%04d`` or
        ``$F4`` (``%d`` and ``$F`` unpadded); must end in .exr.
    png : also write an sRGB PNG preview beside each EXR (same name, .png).
    dtype : EXR pixel type, "half" or "float".
    overwrite : replace existing outputs (otherwise only a stale frame of the same config
        is replaced, and any other existing output is an error).
    exposure : PNG preview and movie exposure in stops (the EXR is never scaled).
    compression : EXR codec, one of EXR_COMPRESSIONS (all lossless; "pxr24" rounds float to
        24 bits).
    aovs : AOV layers written into each EXR beside the beauty, names of AOV_CHANNELS.
    movie : also write an MP4 of the sequence's previews (:meth:`movie_path`) at the end.
    half_overflow : what a half EXR does with a frame holding magnitudes above 65504:
        "float" writes that frame as float, "clamp" clamps to +-65504.
    """

    path: Path = Path(DEFAULT_PATTERN)
    png: bool = False
    dtype: str = "half"
    overwrite: bool = False
    exposure: float = 0.0
    compression: str = "zip"
    aovs: tuple = ()
    movie: bool = False
    half_overflow: str = "float"

    def __post_init__(self):
        object.__setattr__(self, "path", Path(self.path))
        object.__setattr__(self, "aovs", tuple(self.aovs))
        frame_padding(self.path)
        if self.path.suffix.lower() != ".exr":
            raise ValueError(f"'path' must end in .exr, got '{self.path}'")
        if self.dtype not in EXR_DTYPES:
            raise ValueError(f"'dtype' must be one of {list(EXR_DTYPES)}, got {self.dtype!r}")
        if self.compression not in EXR_COMPRESSIONS:
            raise ValueError(f"'compression' must be one of {list(EXR_COMPRESSIONS)}, got {self.compression!r}")
        if not np.isfinite(self.exposure):
            raise ValueError(f"'exposure' must be a finite number of stops, got {self.exposure}")
        unknown = [a for a in self.aovs if a not in AOV_CHANNELS]
        if unknown or len(set(self.aovs)) != len(self.aovs):
            raise ValueError(f"'aovs' must be distinct names of {list(AOV_CHANNELS)}, got {list(self.aovs)}")
        if self.half_overflow not in HALF_OVERFLOWS:
            raise ValueError(f"'half_overflow' must be one of {list(HALF_OVERFLOWS)}, got {self.half_overflow!r}")

    def frame_path(self, frame: int) -> Path:
        """The EXR path of ``frame``."""
        pad = frame_padding(self.path)
        return Path(FRAME_TOKEN.sub(f"{frame:0{pad}d}", str(self.path)))

    def paths(self, frame: int) -> list[Path]:
        """Every file ``frame`` writes: the EXR, then the PNG preview if enabled."""
        exr = self.frame_path(frame)
        return [exr, exr.with_suffix(".png")] if self.png else [exr]

    def movie_path(self) -> Path:
        """The sequence's MP4: the pattern without its frame number (and the separator
        before it), ``out/frame.####.exr`` -> ``out/frame.mp4``."""
        name = re.sub(r"[._-]?(?:" + FRAME_TOKEN.pattern + ")", "", self.path.stem) or "movie"
        return self.path.with_name(name + ".mp4")

    def write(self, frame: int, rgba: np.ndarray, metadata: dict | None = None, aovs: dict | None = None,
              overwrite: bool | None = None, precomputed: "Precomputed | None" = None) -> "Written":
        """Write ``frame``'s EXR (with ``metadata`` and the AOV layers of ``self.aovs``
        from ``aovs``, a Frame's) and PNG preview. overwrite : None, ``self.overwrite``.
        precomputed : rgba's encodings made beforehand (:meth:`precompute`), or None."""
        layers = aov_layers(aovs or {}, self.aovs, rgba.shape[:2])
        rgba, dtype, overflow = _check_rgba(rgba), self.dtype, None
        pre = precomputed or Precomputed()
        encoded = _encode(rgba, layers, dtype, self.compression, pre.half)
        # a half infinity is looked at again in the float values: only a finite value beyond
        # half's range is an overflow (OpenImageIO's codecs are not encoded first: looked at always)
        if dtype == "half" and (encoded is None or encoded.half_infinite) and exceeds_half(
                rgba, *(v for k, v in layers.items() if k != "depth")):
            overflow = self.half_overflow
            if overflow == "float":
                dtype = "float"
            else:
                rgba = np.clip(rgba, -HALF_MAX, HALF_MAX)
                layers = {k: v if k == "depth" else np.clip(v, -HALF_MAX, HALF_MAX) for k, v in layers.items()}
            encoded = _encode(rgba, layers, dtype, self.compression)
        overwrite = self.overwrite if overwrite is None else overwrite
        exr_path, *png = self.paths(frame)
        paths = [_save_exr(exr_path, encoded or (rgba, layers, dtype), metadata, self.compression, overwrite)]
        paths += [write_png(p, rgba, exposure=self.exposure, overwrite=overwrite, preview=pre.preview) for p in png]
        return Written(paths, overflow)

    def precompute(self, rgba: np.ndarray, encoder) -> "Precomputed":
        """What :meth:`write` computes of ``rgba`` ((H, W, 4) float32) before compressing:
        its half values (a half EXR written here, pipelines/exr.py) and its PNG preview's
        codes, made by ``encoder`` (render/encode.py's FrameEncoder, on the device, while
        the CPU is not shared with the writer thread)."""
        ours = self.dtype == "half" and self.compression in exr.COMPRESSIONS
        return Precomputed(encoder.half(rgba) if ours else None,
                           encoder.srgb(rgba, 2.0 ** self.exposure, *srgb_tables(self.exposure)) if self.png else None)


class Precomputed(NamedTuple):
    """A frame's encodings made beforehand, equal to what :meth:`OutputSettings.write`
    computes where one is None: half, (H, W, 4) float16, the rgba rounded to nearest even;
    preview, (H, W, 3) uint8, its :func:`srgb_preview` at the output's exposure."""

    half: np.ndarray | None = None
    preview: np.ndarray | None = None


class Written(NamedTuple):
    """What :meth:`OutputSettings.write` wrote: paths, and overflow: None, or how values
    beyond half's range were kept ("float" or "clamp")."""

    paths: list
    overflow: str | None


def aov_layers(aovs: dict, names, shape) -> dict[str, np.ndarray]:
    """{name: (H, W, channels) float32} of ``names`` from a Frame's ``aovs``, checked
    against the frame's (H, W) ``shape``; MissingAOVError names any the frame lacks."""
    missing = [n for n in names if n not in aovs]
    if missing:
        raise MissingAOVError(f"[output] aovs asks for {missing}, which this frame does not have "
                              f"(it has {sorted(aovs) or 'none'})")
    layers = {}
    for name in names:
        a = np.ascontiguousarray(aovs[name], np.float32)
        want = (*shape, len(AOV_CHANNELS[name]))
        if a.shape != want:
            raise ValueError(f"AOV {name!r} must be {want}, got shape {a.shape}")
        layers[name] = a
    return layers


def exceeds_half(*arrays) -> bool:
    """Whether any finite value of ``arrays`` is beyond half's largest, 65504."""
    return any(bool(np.any((np.abs(a) > HALF_MAX) & np.isfinite(a))) for a in arrays)


def check_writable(paths) -> None:
    """Make the folders of ``paths`` and write a probe file in each, so that an output
    folder that cannot be written is reported before any frame renders (OSError)."""
    for folder in sorted({Path(p).parent for p in paths}):
        try:
            folder.mkdir(parents=True, exist_ok=True)
            probe = folder / f".skyfire-probe-{uuid.uuid4().hex}"
            probe.touch()
            probe.unlink()
        except OSError as e:
            raise OSError(f"output folder {folder} cannot be written: {e.strerror or e}") from None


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


def read_header(path) -> dict | None:
    """The header attributes of a complete, readable EXR (its last scanline read too, so
    a cut-short file does not pass), or None."""
    inp = oiio.ImageInput.open(str(path))
    if inp is None:
        oiio.geterror()  # clear OpenImageIO's error for the next caller
        return None
    try:
        spec = inp.spec()
        last = inp.read_scanline(spec.y + spec.height - 1, 0, "float")
        if last is None:
            return None
        return {a.name: a.value for a in spec.extra_attribs}
    finally:
        inp.close()


def remove_temporaries(path) -> list[Path]:
    """Remove what an interrupted write of ``path`` may have left (its temporary files,
    named by _write_atomic) and return them: a killed process cannot clean up after itself."""
    path = Path(path)
    pattern = re.compile(rf"\.{re.escape(path.stem)}\.[0-9a-f]{{32}}\.tmp{re.escape(path.suffix)}")
    found = [p for p in path.parent.glob(f".{glob.escape(path.stem)}.*.tmp{path.suffix}")
             if pattern.fullmatch(p.name)] if path.parent.is_dir() else []
    for p in found:
        p.unlink(missing_ok=True)
    return found


def world_to_camera(camera) -> np.ndarray:
    """(4, 4) float64 OpenEXR ``worldToCamera``: row vectors (``[x y z 1] @ M``, Imath's
    convention) into the left-handed camera space of RenderMan and OpenEXR: origin at the
    camera, +x right and +y up in the image, +z the view direction."""
    right, up, forward = camera.basis()
    rot = np.stack([right, up, forward], 1)  # world -> camera, as columns
    m = np.eye(4)
    m[:3, :3] = rot
    m[3, :3] = -camera.position @ rot
    return m


def world_to_ndc(camera) -> np.ndarray:
    """(4, 4) float64 OpenEXR ``worldToNDC``: a world point times it, divided by w, has x,
    y in NDC, (0, 0) the image's top-left corner and (1, 1) its bottom-right (z is
    discarded)."""
    th = np.tan(np.radians(camera.fov_y) / 2)
    tw = th * camera.width / camera.height
    # camera (x, y, z, 1) -> (x / (2 tw) + z / 2, -y / (2 th) + z / 2, 1, z)
    projection = np.array([[0.5 / tw, 0, 0, 0], [0, -0.5 / th, 0, 0], [0.5, 0.5, 0, 1], [0, 0, 1, 0]])
    return world_to_camera(camera) @ projection


def frame_metadata(*, frame: int, time: float, scene, settings, device: str, seconds: float,
                   timings: dict | None = None, ways: dict | None = None, fps: float | None = None,
                   config_hash: str | None = None, config: str | None = None) -> dict:
    """EXR header attributes of a rendered frame: ``skyfire:version``, ``skyfire:frame``,
    ``skyfire:time`` (s), ``skyfire:fps``, ``skyfire:config_hash`` (what resume compares)
    and ``skyfire:config`` (the config file), every render setting as ``skyfire:<field>``
    (``skyfire:method``, ``skyfire:step``, ..., a table's keys as ``skyfire:<field>:<key>``:
    ``skyfire:multiple_scattering:octaves``), the camera as ``skyfire:camera:<field>``,
    ``skyfire:device``, ``skyfire:render_seconds`` (wall time of the render),
    ``skyfire:timing:<stage>`` (s) and what "auto" settings chose as
    ``skyfire:used:<setting>`` (``ways``, e.g. composite "slices", shading "ray": the
    Frame's metadata); and OpenEXR's standard ``chromaticities``, ``worldToCamera`` and
    ``worldToNDC``."""
    md = {"Software": f"skyfire {__version__}", "skyfire:version": __version__,
          "skyfire:frame": frame, "skyfire:time": time}
    md.update({k: v for k, v in (("skyfire:fps", fps), ("skyfire:config_hash", config_hash),
                                 ("skyfire:config", config)) if v is not None})
    for k, v in settings.as_dict().items():  # a table setting (multiple_scattering) as one attribute a key
        md.update({f"skyfire:{k}:{kk}": vv for kk, vv in v.items()} if isinstance(v, dict) else {f"skyfire:{k}": v})
    md.update({f"skyfire:camera:{f.name}": getattr(scene.camera, f.name)
               for f in dataclasses.fields(scene.camera)})
    md.update({"skyfire:device": device, "skyfire:render_seconds": seconds})
    md.update({f"skyfire:timing:{k}": v for k, v in (timings or {}).items()})
    md.update({f"skyfire:used:{k}": v for k, v in (ways or {}).items()})
    md.update({"chromaticities": REC709_CHROMATICITIES, "worldToCamera": world_to_camera(scene.camera),
               "worldToNDC": world_to_ndc(scene.camera)})
    return md


def _check_rgba(rgba) -> np.ndarray:
    """(H, W, 4) float32 (float16 stays: a half frame converted already)."""
    a = np.ascontiguousarray(rgba, np.float16 if np.asarray(rgba).dtype == np.float16 else np.float32)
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
        v = np.asarray(value, np.float64)
        # a 4x4 array is a matrix (OpenEXR's m44f, row-major as Imath stores it)
        kind = "matrix" if v.shape == (4, 4) else f"float[{v.size}]"
        spec.attribute(name, oiio.TypeDesc(kind), tuple(float(x) for x in v.ravel()))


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


def _to_half(rgba: np.ndarray) -> np.ndarray:
    """(H, W, 4) float32 -> float16 (round to nearest even, as OpenEXR's half), in bands of
    rows on every core (NumPy's cast releases the GIL): for OpenImageIO's codecs, whose own
    cast is slower (docs/pocl-notes.md, section 4)."""
    out = np.empty(rgba.shape, np.float16)

    def cast(dst, src):
        with np.errstate(over="ignore"):  # a value beyond half becomes inf, found and handled by the caller
            np.copyto(dst, src)
    exr.each(cast, np.array_split(out, exr.WORKERS), np.array_split(rgba, exr.WORKERS))
    return out


def _encode(rgba: np.ndarray, layers: dict, dtype: str, compression: str,
            half: np.ndarray | None = None) -> "exr.Encoded | None":
    """The EXR chunks of ``rgba`` and its AOV ``layers`` (depth always float: distances in
    half would be off by up to 1/2048 of themselves), or None for a codec left to
    OpenImageIO. half : rgba already rounded to float16 (used for a half file), or None."""
    if compression not in exr.COMPRESSIONS:
        return None
    beauty = half if half is not None and dtype == "half" else rgba
    channels = [exr.Channel(c, beauty[..., i], dtype) for i, c in enumerate("RGBA")]
    channels += [exr.Channel(f"{name}.{c}", a[..., i], "float" if name == "depth" else dtype)
                 for name, a in layers.items() for i, c in enumerate(AOV_CHANNELS[name])]
    return exr.encode(channels, compression)


def _save_exr(path: Path, image, metadata: dict | None, compression: str, overwrite: bool) -> Path:
    """Write ``image``, exr.Encoded or (rgba, layers, dtype) for OpenImageIO's codecs, with
    ``metadata`` as header attributes, atomically."""
    if isinstance(image, exr.Encoded):
        # OpenImageIO writes the standard capDate (local time) into every file: kept
        attributes = {"capDate": ("string", time.strftime("%Y:%m:%d %H:%M:%S"))}
        attributes.update({k: t for k, t in ((k, exr.typed(k, v)) for k, v in (metadata or {}).items()) if t})
        return _write_atomic(Path(path), lambda tmp: exr.write(tmp, image, attributes), overwrite)
    rgba, layers, dtype = image
    names = ["R", "G", "B", "A"] + [f"{n}.{c}" for n in layers for c in AOV_CHANNELS[n]]
    spec = oiio.ImageSpec(rgba.shape[1], rgba.shape[0], len(names), dtype)
    spec.channelnames = tuple(names)
    spec.alpha_channel = 3
    spec.attribute("compression", compression)
    for name, value in (metadata or {}).items():
        _set_attribute(spec, name, value)
    if not layers:
        pixels = rgba if rgba.dtype == np.float16 or dtype == "float" else _to_half(rgba)
    else:
        spec.channelformats = tuple(oiio.TypeDesc("float" if n.startswith("depth.") else dtype) for n in names)
        pixels = np.concatenate([rgba, *layers.values()], axis=2)
    return _write_atomic(Path(path), lambda tmp: _oiio_write(tmp, spec, pixels), overwrite)


def write_exr(path, rgba: np.ndarray, *, dtype: str = "half", metadata: dict | None = None,
              overwrite: bool = False, compression: str = "zip", aovs: dict | None = None) -> Path:
    """Write premultiplied linear RGBA, (H, W, 4) float32 (or float16 for a half file), as
    an OpenEXR file of ``dtype`` ("half" or "float") pixels; ``metadata`` values (int,
    float, str, number arrays, 4x4 matrices) become header attributes; ``aovs`` ({name:
    (H, W, channels)}, names of AOV_CHANNELS) become the layers ``name.channel`` (depth
    always float). The codecs of exr.COMPRESSIONS are written by pipelines/exr.py, the
    others by OpenImageIO. Returns the path."""
    if dtype not in EXR_DTYPES:
        raise ValueError(f"'dtype' must be one of {list(EXR_DTYPES)}, got {dtype!r}")
    rgba = _check_rgba(rgba)
    if compression not in EXR_COMPRESSIONS:
        raise ValueError(f"'compression' must be one of {list(EXR_COMPRESSIONS)}, got {compression!r}")
    layers = aov_layers(aovs or {}, list(aovs or {}), rgba.shape[:2])
    image = _encode(rgba, layers, dtype, compression) or (rgba, layers, dtype)
    return _save_exr(Path(path), image, metadata, compression, overwrite)


_BINS = 65536  # table bins over [0, 1]; an 8-bit code changes at most once per bin
_PREVIEW_BLOCK = 32768  # pixels per block of srgb_preview (float64 temporaries under 1 MB)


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


@functools.lru_cache(maxsize=4)
def srgb_tables(exposure: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """_srgb_codes's tables for a value not yet scaled by 2^exposure, as a float32
    comparison needs them (render/encode.py): the code at each bin's lower edge, (B,)
    uint8; and the unscaled value where the next code begins, (B,) float32, rounded up,
    so that x >= it in float32 exactly when x 2^exposure >= the float64 start."""
    code, following = _srgb_codes()
    start = following / 2.0 ** exposure
    up = start.astype(np.float32)
    up = np.where(up < start, np.nextafter(up, np.float32(np.inf)), up)
    return code, up


def srgb_preview(rgba: np.ndarray, exposure: float = 0.0) -> np.ndarray:
    """The PNG preview of (H, W, 4) linear RGBA: (H, W, 3) uint8 sRGB (see the module
    docstring for the view transform). Computed through _srgb_codes: the same codes as
    rounding colour-science's encoding (ties aside), and faster; in blocks of rows small
    enough that their float64 temporaries stay in cache, on every core (NumPy releases the
    GIL)."""
    code, following = _srgb_codes()
    rgba = _check_rgba(rgba)
    out = np.empty(rgba.shape[:2] + (3,), np.uint8)

    def encode(y0: int) -> None:
        rows = slice(y0, y0 + block)
        rgb = rgba[rows, :, :3].astype(np.float64)
        if exposure:
            rgb *= 2.0 ** exposure
        np.clip(rgb, 0.0, 1.0, out=rgb)
        b = (rgb * (_BINS - 1)).astype(np.intp)
        out[rows] = code[b] + (rgb >= following[b])

    block = max(1, _PREVIEW_BLOCK // rgba.shape[1])
    exr.each(encode, range(0, rgba.shape[0], block))
    return out


def write_png(path, rgba: np.ndarray, *, exposure: float = 0.0, overwrite: bool = False,
              preview: np.ndarray | None = None) -> Path:
    """Write the 8-bit sRGB preview of (H, W, 4) linear RGBA (alpha dropped) as a PNG.
    preview : its codes, (H, W, 3) uint8, made beforehand (srgb_preview's), or None."""
    data = png_bytes(srgb_preview(rgba, exposure) if preview is None else preview)
    return _write_atomic(Path(path), lambda tmp: Path(tmp).write_bytes(data), overwrite)


def png_bytes(pixels: np.ndarray) -> bytes:
    """(H, W, 3) uint8 RGB as a PNG file (the PNG specification's IHDR, one IDAT, IEND).
    A preview: every row filtered "Up" and deflated by pipelines/exr.py's deflate (ISA-L's
    where installed: several times faster than libpng through OpenImageIO at zlib level 1
    with the same filter, files as small; docs/pipelines.md, "EXR export")."""
    h, w, _ = pixels.shape
    rows = pixels.reshape(h, w * 3)
    filtered = np.empty((h, w * 3 + 1), np.uint8)
    filtered[:, 0] = 2  # "Up": each byte minus the one above it (above the first row: zeros)
    filtered[0, 1:] = rows[0]
    np.subtract(rows[1:], rows[:-1], out=filtered[1:, 1:])

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(data, zlib.crc32(kind)))
    header = struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0)  # 8-bit RGB, deflate, no interlace
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", header) + chunk(b"IDAT", exr.DEFLATERS[exr.DEFLATE](filtered))
            + chunk(b"IEND", b""))


def write_movie(path, images, fps: float, *, overwrite: bool = False) -> Path:
    """Write ``images`` (an iterable of (H, W, 3) uint8 sRGB frames, all one size) as an
    H.264 MP4 at ``fps`` through imageio-ffmpeg (which ships its ffmpeg binary). Odd sizes
    are padded by one repeated row or column (H.264's 4:2:0 needs even ones)."""
    try:
        import imageio_ffmpeg
    except ModuleNotFoundError:
        raise ModuleNotFoundError("a movie needs the package imageio-ffmpeg: pip install 'skyfire[movie]'",
                                  name="imageio_ffmpeg") from None

    def write(tmp: str) -> None:
        writer = None
        try:
            for image in images:
                h, w = image.shape[:2]
                image = np.pad(image, ((0, h % 2), (0, w % 2), (0, 0)), mode="edge")
                if writer is None:
                    writer = imageio_ffmpeg.write_frames(tmp, image.shape[1::-1], fps=fps, macro_block_size=2,
                                                         ffmpeg_log_level="error", quality=8)
                    writer.send(None)
                writer.send(np.ascontiguousarray(image))
        finally:
            if writer is not None:
                writer.close()
        if writer is None:
            raise ValueError("a movie needs at least one frame")

    return _write_atomic(Path(path), write, overwrite)
