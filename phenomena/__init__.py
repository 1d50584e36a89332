"""Phenomena: parameters (and time) turned into plain NumPy data for the renderer
(skyfire.phenomena.data). Nothing here imports skyfire.render or pyopencl."""
from .cloud import PLACEMENTS, Cloud
from .explosion import Explosion
from .fuels import FUELS, Fuel, fuel
from .lightning import Lightning

__all__ = ["Cloud", "Explosion", "FUELS", "Fuel", "Lightning", "PLACEMENTS", "fuel"]
