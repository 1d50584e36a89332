"""Phenomena: parameters (and time) turned into plain NumPy data for the renderer.

Nothing here imports pyopencl."""
from .cloud import PLACEMENTS, Cloud
from .lightning import Lightning

__all__ = ["Cloud", "Lightning", "PLACEMENTS"]
