"""OpenEXR scanline files written with NumPy and a deflate (the codecs "none", "zips", "zip").

The file layout of OpenEXR's "OpenEXR File Layout" document: the magic number and version
field (2, with the long-names flag when a name is longer than 31 bytes), the header (each
attribute its name, type name, size and value, little-endian; an empty name ends it), the
offset table (one uint64 file offset per chunk), then the chunks: the first scanline's y,
the data size and the data. A chunk is ``lines`` scanlines (1 for "none" and "zips", 16
for "zip"), each scanline every channel's pixels in turn, the channels in the header's
(alphabetical) order. "zip"/"zips" data is zlib's stream of the chunk's bytes after
OpenEXR's reorder (the even bytes, then the odd ones) and predictor (each byte minus the
one before, plus 128, mod 256); a chunk that does not shrink is stored as it is (a reader
knows it by its size).

Chunks are encoded on a thread pool: NumPy's casts and the deflate (ISA-L's where
the package isal is installed, else zlib's) release the GIL.
"""
from __future__ import annotations

import functools
import os
import struct
import threading
import zlib
from typing import NamedTuple

import numpy as np

# codec -> (OpenEXR's compression code, scanlines per chunk)
COMPRESSIONS = {"none": (0, 1), "zips": (2, 1), "zip": (3, 16)}
# OpenEXR's pixel types: UINT 0, HALF 1, FLOAT 2
PIXEL_TYPES = {"half": (1, np.dtype("<f2")), "float": (2, np.dtype("<f4"))}
try:  # ISA-L's deflate: several times zlib's speed, files about as small (docs/pipelines.md, "EXR export")
    from isal.isal_zlib import compress as _isal_compress
except ModuleNotFoundError:  # then zlib's
    _isal_compress = None
# what compresses "zip" and "zips" chunks into a zlib stream (any deflate reads back alike),
# each at the level that measured fastest for its size (docs/pipelines.md, "EXR export")
DEFLATERS = {"zlib": functools.partial(zlib.compress, level=1)}
if _isal_compress is not None:
    DEFLATERS["isal"] = functools.partial(_isal_compress, level=1)
DEFLATE = "isal" if "isal" in DEFLATERS else "zlib"
MAGIC = 20000630
LONG_NAMES = 0x400  # version flag: names up to 255 bytes (otherwise 31)
# attributes every scanline file has, written from the image itself
REQUIRED = {"channels", "compression", "dataWindow", "displayWindow", "lineOrder", "pixelAspectRatio",
            "screenWindowCenter", "screenWindowWidth"}
WORKERS = max(1, os.cpu_count() or 1)


@functools.lru_cache(maxsize=1)
def pool():
    """The thread pool that encodes chunks (and export's other per-band work)."""
    from concurrent.futures import ThreadPoolExecutor
    return ThreadPoolExecutor(WORKERS)


_alone = threading.local()


def run_alone() -> None:
    """Make the calling thread do its bands itself, in turn, not on the pool: for a thread
    that runs beside other work (the sequence writer, beside the next frame's render),
    where the pool's threads would only compete for the same cores."""
    _alone.on = True


def each(fn, *bands) -> list:
    """[fn(*args) for args of zip(*bands)]: on the pool, or in this thread after run_alone()."""
    return list(map(fn, *bands) if getattr(_alone, "on", False) else pool().map(fn, *bands))


class Channel(NamedTuple):
    """name : OpenEXR channel name ("R", "depth.Z"); pixels : (H, W) float array (any
    strides: a view into an interleaved image); type : "half" or "float" (pixels are
    rounded to it, to nearest even)."""

    name: str
    pixels: np.ndarray
    type: str


class Encoded(NamedTuple):
    """An image's chunks, ready for :func:`write`: channels (name, type) in file order,
    (height, width), compression, chunks (bytes-like, in y order) and half_infinite:
    whether a half channel holds an infinity (a finite value beyond 65504 rounds to it)."""

    channels: list
    shape: tuple
    compression: str
    chunks: list
    half_infinite: bool


def encode(channels, compression: str = "zip") -> Encoded:
    """Cast, interleave by scanline and compress ``channels`` (Channel, all one (H, W)
    shape; at least one) into OpenEXR chunks."""
    if compression not in COMPRESSIONS:
        raise ValueError(f"EXR compression must be one of {list(COMPRESSIONS)}, got {compression!r}")
    channels = sorted(channels, key=lambda c: c.name.encode())  # OpenEXR requires them sorted
    names = [c.name for c in channels]
    if not channels or len(set(names)) != len(names):
        raise ValueError(f"an EXR needs distinct channel names, got {names}")
    shape = channels[0].pixels.shape
    bad = [c.name for c in channels if c.pixels.shape != shape or c.type not in PIXEL_TYPES]
    if len(shape) != 2 or min(shape) < 1 or bad:
        raise ValueError(f"EXR channels must share one (height, width) shape and be 'half' or 'float': {bad or names}")
    height, width = shape
    dtypes = [PIXEL_TYPES[c.type][1] for c in channels]
    offsets = np.cumsum([0] + [width * d.itemsize for d in dtypes])
    lines = COMPRESSIONS[compression][1]
    # bands of whole chunks, a few per worker so that the workers finish together
    chunks_total = -(-height // lines)
    bounds = np.linspace(0, chunks_total, min(chunks_total, 4 * WORKERS) + 1).round().astype(int) * lines

    def band(y0: int, y1: int):
        y1 = min(y1, height)
        rows = np.empty((y1 - y0, int(offsets[-1])), np.uint8)
        infinite = False
        for c, d, o0, o1 in zip(channels, dtypes, offsets[:-1], offsets[1:]):
            dst = rows[:, o0:o1].view(d)
            with np.errstate(over="ignore"):  # beyond half is infinity: reported, the caller decides
                np.copyto(dst, c.pixels[y0:y1], casting="unsafe")
            if c.type == "half":
                infinite = infinite or bool(np.any((dst.view(np.uint16) & 0x7FFF) == 0x7C00))
        return _compress(rows, lines, compression), infinite

    done = each(band, bounds[:-1], bounds[1:])
    return Encoded([(c.name, c.type) for c in channels], (height, width), compression,
                   [chunk for chunks, _ in done for chunk in chunks], any(i for _, i in done))


def _compress(rows: np.ndarray, lines: int, compression: str) -> list:
    """The chunks of ``rows`` ((n, bytes per scanline) uint8, n scanlines from a chunk's
    first), ``lines`` scanlines each."""
    if compression == "none":
        return [memoryview(rows[i:i + lines]).cast("B") for i in range(0, len(rows), lines)]
    full = len(rows) // lines
    blocks = [rows[:full * lines].reshape(full, -1)] if full else []
    if len(rows) > full * lines:
        blocks.append(rows[full * lines:].reshape(1, -1))
    chunks, deflate = [], DEFLATERS[DEFLATE]
    for raw in blocks:  # (chunks, bytes per chunk): the reorder and predictor for all at once
        n = raw.shape[1]
        reordered = np.empty_like(raw)
        reordered[:, :(n + 1) // 2] = raw[:, 0::2]
        reordered[:, (n + 1) // 2:] = raw[:, 1::2]
        predicted = np.empty_like(raw)
        predicted[:, 0] = reordered[:, 0]
        np.subtract(reordered[:, 1:], reordered[:, :-1], out=predicted[:, 1:])
        predicted[:, 1:] += 128
        for plain, ready in zip(raw, predicted):
            packed = deflate(ready)
            chunks.append(packed if len(packed) < n else plain.tobytes())
    return chunks


def header(encoded: Encoded, attributes: dict | None = None) -> bytes:
    """The magic number, version field and header of ``encoded`` with ``attributes``
    ({name: (OpenEXR type name, value)}, see :func:`attribute`)."""
    height, width = encoded.shape
    window = ("box2i", (0, 0, width - 1, height - 1))
    attributes = dict(attributes or {})
    clash = REQUIRED & set(attributes)
    if clash:
        raise ValueError(f"EXR attributes {sorted(clash)} are written from the image, not given")
    attributes.update({"channels": ("chlist", encoded.channels),
                       "compression": ("compression", COMPRESSIONS[encoded.compression][0]),
                       "dataWindow": window, "displayWindow": window, "lineOrder": ("lineOrder", 0),
                       "pixelAspectRatio": ("float", 1.0), "screenWindowCenter": ("v2f", (0.0, 0.0)),
                       "screenWindowWidth": ("float", 1.0)})
    body = b"".join(attribute(name, kind, value) for name, (kind, value) in sorted(attributes.items()))
    longest = max(len(s.encode()) for name, (kind, _) in attributes.items() for s in (name, kind))
    longest = max([longest] + [len(c.encode()) for c, _ in encoded.channels])
    if longest > 255:
        raise ValueError(f"EXR names are at most 255 bytes, got one of {longest}")
    return struct.pack("<ii", MAGIC, 2 | (LONG_NAMES if longest > 31 else 0)) + body + b"\0"


_FIXED = {"int": "<i", "float": "<f", "double": "<d", "v2i": "<2i", "v2f": "<2f", "v3i": "<3i", "v3f": "<3f",
          "box2i": "<4i", "m33f": "<9f", "m44f": "<16f", "m44d": "<16d", "chromaticities": "<8f",
          "compression": "<B", "lineOrder": "<B"}


def attribute(name: str, kind: str, value) -> bytes:
    """One header attribute: ``kind`` an OpenEXR type name ("int", "float", "double",
    "string", "v2f", "v3f", "m44f", "chromaticities", "floatvector", "chlist", ...) and its
    value (a number, str, sequence of numbers, or for "chlist" [(name, "half"|"float")])."""
    if kind in _FIXED:
        data = struct.pack(_FIXED[kind], *np.ravel(value).tolist())
    elif kind == "string":
        data = value.encode()
    elif kind == "floatvector":
        data = np.asarray(value, "<f4").ravel().tobytes()
    elif kind == "chlist":  # name, pixel type, pLinear, 3 reserved bytes, x and y sampling
        data = b"".join(n.encode() + b"\0" + struct.pack("<iB3xii", PIXEL_TYPES[t][0], 0, 1, 1)
                        for n, t in value) + b"\0"
    else:
        raise ValueError(f"EXR attribute {name!r}: no writer for type {kind!r}")
    return name.encode() + b"\0" + kind.encode() + b"\0" + struct.pack("<i", len(data)) + data


def typed(name: str, value):
    """(OpenEXR type name, value) of a header value as OpenImageIO types it (so files keep
    their attribute types): bool and int "int" (32 bits), float "float", str "string"; a
    sequence of numbers by its size: 2 "v2f", 3 "v3f", 9 "m33f", 16 "m44f" (row-major, as
    Imath stores matrices), 8 named "chromaticities" "chromaticities", else
    "floatvector". None for an empty string, which OpenImageIO leaves out."""
    if isinstance(value, (bool, np.bool_, int, np.integer)):
        if not -2 ** 31 <= int(value) < 2 ** 31:
            raise ValueError(f"EXR attribute {name!r}: {value} does not fit an int (32 bits)")
        return "int", int(value)
    if isinstance(value, (float, np.floating)):
        return "float", float(value)
    if isinstance(value, str):
        return ("string", value) if value else None
    v = np.asarray(value, np.float64).ravel()
    if name == "chromaticities" and v.size == 8:
        return "chromaticities", v
    return {2: "v2f", 3: "v3f", 9: "m33f", 16: "m44f"}.get(v.size, "floatvector"), v


def write(filename, encoded: Encoded, attributes: dict | None = None) -> None:
    """Write ``encoded`` with ``attributes`` (see :func:`header`) to ``filename``."""
    head = header(encoded, attributes)
    sizes = np.array([len(c) for c in encoded.chunks], np.uint64)
    offsets = len(head) + 8 * len(sizes) + np.concatenate([[0], np.cumsum(sizes + 8)[:-1]]).astype(np.uint64)
    lines = COMPRESSIONS[encoded.compression][1]
    with open(filename, "wb") as f:
        f.write(head)
        f.write(offsets.astype("<u8").tobytes())
        for i, chunk in enumerate(encoded.chunks):
            f.write(struct.pack("<ii", i * lines, len(chunk)))
            f.write(chunk)
