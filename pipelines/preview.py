"""``skyfire preview``: a quick low-resolution look at a config: one frame's PNG, a contact
sheet of every Nth frame, or a movie, rendered at a fraction of the camera's size.

Previews are written beside the frames as ``<pattern without frame number>.preview.png``
(or ``.preview.mp4``), replaced on every run: those names are the preview's own. An
existing file at another ``out`` is replaced only with ``overwrite``.
"""
from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np

from .config import Config
from .export import srgb_preview, write_movie, write_png

DEFAULT_LONG_SIDE = 320  # pixels along the longer side of a preview frame
GAP = 4  # pixels between a contact sheet's frames


def preview_scene(config: Config, frame: int, long_side: int):
    """(scene, settings) of ``frame`` with the camera scaled to ``long_side`` pixels along
    its longer side (never up)."""
    scene, settings = config.scene(frame)
    cam = scene.camera
    scale = min(1.0, long_side / max(cam.width, cam.height))
    small = dataclasses.replace(cam, width=max(1, round(cam.width * scale)), height=max(1, round(cam.height * scale)))
    return dataclasses.replace(scene, camera=small), settings


def preview(config: Config, frames: range, *, out: str | Path | None = None, movie: bool = False,
            long_side: int = DEFAULT_LONG_SIDE, overwrite: bool = False, renderer=None) -> Path:
    """Render ``frames`` at preview size; write one frame's PNG, a contact sheet of several
    (in rows, left to right), or with ``movie`` an MP4 of them. Returns the file."""
    from .sequence import _renderer
    renderer = renderer or _renderer(None)
    stem = config.output.movie_path().with_suffix("")
    path = Path(out).absolute() if out is not None else stem.with_name(stem.name + (".preview.mp4" if movie
                                                                                    else ".preview.png"))
    replace = overwrite or out is None
    images = (renderer.render(*preview_scene(config, f, long_side)).rgba for f in frames)
    if movie:
        return write_movie(path, (srgb_preview(rgba, config.output.exposure) for rgba in images), config.fps,
                           overwrite=replace)
    return write_png(path, contact_sheet(list(images)), exposure=config.output.exposure, overwrite=replace)


def contact_sheet(images: list[np.ndarray]) -> np.ndarray:
    """(H, W, 4) RGBA frames, all one size, tiled in rows of ceil(sqrt(n)) with GAP
    transparent black pixels between them (one frame: itself)."""
    if len(images) == 1:
        return images[0]
    h, w = images[0].shape[:2]
    cols = math.ceil(math.sqrt(len(images)))
    rows = math.ceil(len(images) / cols)
    sheet = np.zeros((rows * h + (rows - 1) * GAP, cols * w + (cols - 1) * GAP, 4), np.float32)
    for i, image in enumerate(images):
        r, c = divmod(i, cols)
        sheet[r * (h + GAP):r * (h + GAP) + h, c * (w + GAP):c * (w + GAP) + w] = image
    return sheet
