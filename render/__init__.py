"""Scene model, kernel owners and NumPy reference implementations.

Nothing here imports pyopencl at import time: the scene model is plain NumPy, and the
OpenCL context is made when a :class:`Renderer` is."""
from .phase import Lobe, Phase
from .scene import (AmbientLight, Attenuation, Camera, DensityProvider, DirectionalLight,
                    Material, PointLight, Scene, Volume, LIGHTS)
from .settings import Frame, RenderSettings, METHODS


def __getattr__(name):
    # Renderer pulls in pyopencl; load it on first use only.
    if name == "Renderer":
        from .renderer import Renderer
        return Renderer
    raise AttributeError(name)


__all__ = ["AmbientLight", "Attenuation", "Camera", "DensityProvider", "DirectionalLight", "Frame",
           "LIGHTS", "Lobe", "Material", "METHODS", "Phase", "PointLight", "RenderSettings",
           "Renderer", "Scene", "Volume"]
