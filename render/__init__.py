"""Scene model, kernel owners and NumPy reference implementations.

Nothing here imports pyopencl at import time: the scene model is plain NumPy, and the
OpenCL context is made when a :class:`Renderer` is."""
from .phase import Lobe, Phase
from . import metaballs, segments  # noqa: F401  (register the "metaballs" and "segments" channel providers)
from .emission import EMISSIONS, BlackbodyEmission, ChannelEmission, ConstantEmission, Emission, NoEmission
from .multiscatter import MultipleScattering
from .scene import (AmbientLight, Attenuation, Camera, ChannelProvider, DirectionalLight,
                    Material, PointLight, Scene, Volume, CHANNELS, LIGHTS, PROVIDERS)
from .settings import Frame, RenderSettings, METHODS
from .sky import SkyLight


def __getattr__(name):
    # Renderer pulls in pyopencl; load it on first use only.
    if name == "Renderer":
        from .renderer import Renderer
        return Renderer
    raise AttributeError(name)


__all__ = ["AmbientLight", "Attenuation", "BlackbodyEmission", "Camera", "CHANNELS", "ChannelEmission",
           "ChannelProvider", "ConstantEmission", "DirectionalLight", "Emission", "EMISSIONS", "Frame", "LIGHTS",
           "Lobe", "Material", "METHODS", "MultipleScattering", "NoEmission", "Phase", "PointLight", "PROVIDERS",
           "RenderSettings", "Renderer", "Scene", "SkyLight", "Volume"]
