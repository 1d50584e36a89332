"""Phenomena: parameters (and time) turned into plain NumPy data for the renderer.

Nothing here imports pyopencl."""
from .cloud import PLACEMENTS, Cloud

__all__ = ["Cloud", "PLACEMENTS"]
