"""Owner of kernels/encode.cl: a rendered frame's file encodings on the device, so the
sequence writer's thread (which shares the CPU with the next frame's render) only
compresses and writes. Its twins are pipelines/export.py's NumPy casts; the tables of the
sRGB codes come from there (colour-science), handed in."""
from __future__ import annotations

import numpy as np

from .context import round_up


class FrameEncoder:
    """Half floats and sRGB preview codes of a frame, equal to NumPy's."""

    def __init__(self, gpu):
        self.gpu = gpu
        self.half_kernel = gpu.kernel("encode.cl", "half_values")
        self.srgb_kernel = gpu.kernel("encode.cl", "srgb_codes")
        self._tables = (None, None, None)  # (code, following, their device buffers)

    def _input(self, rgba: np.ndarray):
        import pyopencl as cl
        rgba = np.ascontiguousarray(rgba, np.float32)
        flags = cl.mem_flags.READ_ONLY | (cl.mem_flags.USE_HOST_PTR if self.gpu.host_memory
                                          else cl.mem_flags.COPY_HOST_PTR)
        return rgba, cl.Buffer(self.gpu.ctx, flags, hostbuf=rgba)

    def _output(self, out: np.ndarray):
        import pyopencl as cl
        if self.gpu.host_memory:  # written in place, no copy
            return cl.Buffer(self.gpu.ctx, cl.mem_flags.WRITE_ONLY | cl.mem_flags.USE_HOST_PTR, hostbuf=out)
        return cl.Buffer(self.gpu.ctx, cl.mem_flags.WRITE_ONLY, size=out.nbytes)

    def half(self, values: np.ndarray) -> np.ndarray:
        """values : float32 array of any shape -> float16 array of that shape, rounded to
        nearest even as ``values.astype(np.float16)`` (beyond half's range infinity)."""
        values, d_values = self._input(values)
        out = np.empty(values.shape, np.float16)
        d_out = self._output(out)
        n = values.size
        self.half_kernel(self.gpu.queue, (round_up(max(-(-n // 8), 1), 64),), None, d_values, np.int32(n), d_out)
        self.gpu.fetch(d_out, out)
        return out

    def srgb(self, rgba: np.ndarray, scale: float, code: np.ndarray, following: np.ndarray) -> np.ndarray:
        """rgba : (H, W, 4) float32 linear -> (H, W, 3) uint8 sRGB codes of rgb times
        ``scale`` (2^exposure), alpha dropped. code : (B,) uint8, the code at bin b's lower
        edge of [0, 1] (B = 65536); following : (B,) float32, the unscaled value where the
        next code begins, rounded up to float32 (pipelines/export.py's tables)."""
        rgba, d_rgba = self._input(rgba)
        if self._tables[0] is not code or self._tables[1] is not following:
            self._tables = (code, following, (self.gpu.to_device(code), self.gpu.to_device(following)))
        d_code, d_following = self._tables[2]
        out = np.empty(rgba.shape[:2] + (3,), np.uint8)
        d_out = self._output(out)
        n = rgba.shape[0] * rgba.shape[1]
        self.srgb_kernel(self.gpu.queue, (round_up(max(-(-n // 8), 1), 64),), None, d_rgba, np.int32(n),
                         np.float32(scale), d_code, d_following, d_out)
        self.gpu.fetch(d_out, out)
        return out
