"""Phenomena: parameters (and time) turned into plain NumPy data for the renderer.

Nothing here imports pyopencl."""
from .cloud import PLACEMENTS, Cloud
from .explosion import Explosion
from .fuels import FUELS, Fuel, fuel

__all__ = ["Cloud", "Explosion", "FUELS", "Fuel", "PLACEMENTS", "fuel"]
