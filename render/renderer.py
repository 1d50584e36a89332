"""The renderer: one OpenCL context and its kernel owners, reused for every frame."""
from __future__ import annotations

from .context import GPU
from .scene import Scene
from .settings import Frame, RenderSettings


class Renderer:
    """Build once (context, programs, kernels), then ``render(scene, settings)`` per frame.

    device : see :func:`skyfire.render.context.choose_device` (None: PYOPENCL_CTX or the
    default CPU device)."""

    def __init__(self, device: str | None = None):
        self.gpu = GPU(device)

    def render(self, scene: Scene, settings: RenderSettings | None = None) -> Frame:
        raise NotImplementedError("core renderer in progress")
