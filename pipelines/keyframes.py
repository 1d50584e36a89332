"""Keyframed config values: ``key = { keys = [[frame, value], ...], interp = "smooth" }``.

Any number or list of numbers in the animatable tables of a config (``[camera]``,
``[render]``, ``[[lights]]``, ``[[volumes]]``, nested tables such as ``phase`` included)
may be written as keys instead. :func:`resolve` replaces every keyframed value of a table
tree by its value at one frame, so the dataclasses and volume builders only ever see plain
values: a frame is a pure function of the config and its number, and a new volume type
animates without code of its own.

interp (default "linear"):

- ``linear``: straight between neighbouring keys.
- ``smooth``: cubic Hermite, C1: the tangent at an inner key is Catmull-Rom's,
  ``(next - previous) / (t_next - t_previous)``, and 0 at the first and last key (the
  motion eases in and out); it may overshoot the keys between them.
- ``hold``: the value of the last key at or before the frame (a step).

Before the first key the first value holds, after the last the last. Frames are the
config's frame numbers (not times), integers, strictly increasing; every key holds a value
of the same shape. A value that must be an integer (a particle count, a seed) animates
with ``hold`` only, so it never takes a value between keys.
"""
from __future__ import annotations

import math

import numpy as np

INTERPS = ("linear", "smooth", "hold")
DEFAULT_INTERP = "linear"


def is_keyframed(value) -> bool:
    """Whether ``value`` is a keyframe table (``keys`` and, optionally, ``interp``)."""
    return isinstance(value, dict) and "keys" in value and set(value) <= {"keys", "interp"}


def _number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _frame(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def check(spec: dict, value_ok=None) -> str | None:
    """None if ``spec`` (a keyframe table) is valid, else what is wrong with it.
    value_ok(value) -> error text or None: the test of each key's value (default: a
    finite number or a list of them)."""
    keys, interp = spec["keys"], spec.get("interp", DEFAULT_INTERP)
    if interp not in INTERPS:
        return f"'interp' must be one of {list(INTERPS)}, got {interp!r}"
    if not (isinstance(keys, list) and keys):
        return f"'keys' must be a non-empty array of [frame, value] pairs, got {keys!r}"
    shapes = set()
    for i, key in enumerate(keys, 1):
        if not (isinstance(key, list) and len(key) == 2 and _frame(key[0])):
            return f"key {i} must be [frame, value] with a whole frame number, got {key!r}"
        frame, value = key
        if value_ok is None:
            ok = _number(value) or (isinstance(value, list) and value and all(map(_number, value)))
            problem = None if ok else f"must be a finite number or a list of them, got {value!r}"
        else:
            problem = value_ok(value)
        if problem:
            return f"key {i} (frame {frame}): value {problem}"
        shapes.add(len(value) if isinstance(value, list) else None)
    if len(shapes) > 1:
        return "every key's value must have the same shape (all numbers, or all lists of one length)"
    frames = [k[0] for k in keys]
    if any(b <= a for a, b in zip(frames, frames[1:])):
        return f"key frames must increase strictly, got {frames}"
    return None


def value_at(spec: dict, frame: float):
    """The value of a checked keyframe table at ``frame``: a number or a list of numbers
    (floats; a ``hold`` gives a key's value as written)."""
    keys, interp = spec["keys"], spec.get("interp", DEFAULT_INTERP)
    frames = [k[0] for k in keys]
    i = int(np.searchsorted(frames, frame, side="right")) - 1  # last key at or before frame
    if interp == "hold" or i < 0 or i == len(keys) - 1:
        return keys[max(i, 0)][1]
    p = np.asarray([k[1] for k in keys], np.float64)
    t0, t1 = frames[i], frames[i + 1]
    s = (frame - t0) / (t1 - t0)
    if interp == "linear":
        v = p[i] + s * (p[i + 1] - p[i])
    else:
        h = t1 - t0
        m0, m1 = (_tangent(frames, p, j) for j in (i, i + 1))
        v = ((2 * s**3 - 3 * s**2 + 1) * p[i] + (s**3 - 2 * s**2 + s) * h * m0
             + (-2 * s**3 + 3 * s**2) * p[i + 1] + (s**3 - s**2) * h * m1)
    return v.tolist() if v.ndim else float(v)


def _tangent(frames, p: np.ndarray, j: int) -> np.ndarray:
    if j == 0 or j == len(frames) - 1:
        return np.zeros_like(p[j])
    return (p[j + 1] - p[j - 1]) / (frames[j + 1] - frames[j - 1])


def resolve(value, frame: float):
    """``value`` (a config table, array or value) with every keyframe table in it replaced
    by its value at ``frame``; the input is not changed."""
    if is_keyframed(value):
        return value_at(value, frame)
    if isinstance(value, dict):
        return {k: resolve(v, frame) for k, v in value.items()}
    if isinstance(value, list):
        return [resolve(v, frame) for v in value]
    return value

