"""OpenCL device choice and program building: one context, programs built once, kernels
fetched once (``cl.Kernel``), shared by every kernel owner and every frame."""
from __future__ import annotations

import os
import re
import warnings
from importlib import resources

import numpy as np

NO_PLATFORM_HELP = (
    "no OpenCL platform found. skyfire needs one OpenCL device; the CPU one comes with "
    "`pip install pocl-binary-distribution` (a dependency of skyfire through pyopencl[pocl]); "
    "on Debian/Ubuntu `apt-get install pocl-opencl-icd` adds a faster build. A GPU vendor's "
    "OpenCL driver works too: choose it with --device or PYOPENCL_CTX."
)

# -cl-kernel-arg-info: the argument types, so that kernels are fetched typed (GPU.kernel)
BUILD_OPTIONS = ("-cl-denorms-are-zero", "-cl-mad-enable", "-cl-kernel-arg-info")


def round_up(n: int, m: int) -> int:
    """n rounded up to a multiple of m (global sizes are whole work-groups)."""
    return (n + m - 1) // m * m


class DeviceError(RuntimeError):
    """No usable OpenCL device, or the one asked for does not exist."""


_INCLUDE = re.compile(r'\s*#\s*include\s+"([\w.]+)"\s*$')
_PRAGMA_ONCE = re.compile(r"\s*#\s*pragma\s+once\s*$")


def kernel_source(filename: str) -> str:
    """``kernels/<filename>`` with each ``#include "header.h"`` replaced by the header's
    text, every header once (``#pragma once``; all includes are unconditional). The
    program's text then names no folder: PyOpenCL and PoCL cache a build by its source
    and options, and an ``-I`` path made every checkout, venv or CI clone compile every
    kernel anew (minutes of the test suite)."""
    root, seen = resources.files("skyfire.kernels"), set()

    def expand(name: str) -> list[str]:
        lines = []
        for line in (root / name).read_text().splitlines():
            if m := _INCLUDE.match(line):
                if m.group(1) not in seen:
                    seen.add(m.group(1))
                    lines += expand(m.group(1))
            elif not _PRAGMA_ONCE.match(line):
                lines.append(line)
        return lines

    return "\n".join(expand(filename)) + "\n"


def _cl():
    import pyopencl as cl
    return cl


def _platforms():
    cl = _cl()
    try:
        plats = cl.get_platforms()
    except cl.Error:
        plats = []
    if not plats:
        raise DeviceError(NO_PLATFORM_HELP)
    return plats


def _pocl_version(platform) -> tuple:
    m = re.search(r"PoCL (\d+)\.(\d+)", platform.version)
    return (int(m.group(1)), int(m.group(2))) if m else (0, 0)


def list_devices() -> list[dict]:
    """Every OpenCL device: ``index`` ("platform:device", as PYOPENCL_CTX), names, type."""
    cl = _cl()
    out = []
    for pi, p in enumerate(_platforms()):
        for di, d in enumerate(p.get_devices()):
            out.append({
                "index": f"{pi}:{di}", "platform": p.name, "platform_version": p.version,
                "device": d.name.strip(),
                "type": " | ".join(k for k in ("CPU", "GPU", "ACCELERATOR") if d.type & getattr(cl.device_type, k)),
                "compute_units": d.max_compute_units, "global_mem_mb": d.global_mem_size // 2**20,
            })
    return out


def _default_device():
    """A CPU device, preferring the newest PoCL (Debian's 3.1, built for the host CPU, is
    faster than pip's generic 3.0: docs/benchmarks.md)."""
    cl = _cl()
    best, best_key = None, None
    for p in _platforms():
        for d in p.get_devices():
            key = (bool(d.type & cl.device_type.CPU), "Portable" in p.name, _pocl_version(p))
            if best_key is None or key > best_key:
                best, best_key = d, key
    return best


def choose_device(spec: str | None = None):
    """spec : None (PYOPENCL_CTX, else the default CPU device), "P:D" indices as in
    PYOPENCL_CTX, "cpu" / "gpu", or a case-insensitive substring of "platform device"."""
    cl = _cl()
    if spec is None:
        spec = os.environ.get("PYOPENCL_CTX") or None
    if spec is None:
        return _default_device()
    devices = [(p, d) for p in _platforms() for d in p.get_devices()]
    s = str(spec).strip()
    m = re.fullmatch(r"(\d+)(?::(\d+))?", s)
    if m:
        plats = _platforms()
        pi, di = int(m.group(1)), int(m.group(2) or 0)
        if pi < len(plats) and di < len(plats[pi].get_devices()):
            return plats[pi].get_devices()[di]
    elif s.lower() in ("cpu", "gpu", "accelerator"):
        kind = getattr(cl.device_type, s.upper())
        hits = [d for p, d in devices if d.type & kind]
        if hits:
            return hits[0]
    else:
        hits = [d for p, d in devices if s.lower() in f"{p.name} {p.version} {d.name}".lower()]
        if hits:
            return hits[0]
    known = "; ".join(f"{x['index']} {x['platform']} / {x['device']}" for x in list_devices())
    raise DeviceError(f"no OpenCL device matches {spec!r}; available: {known} (see `skyfire info`)")


class GPU:
    """A context and queue on one device; builds each program once and hands out each
    kernel once. Every kernel owner of one renderer shares one of these."""

    def __init__(self, device: str | None = None):
        cl = _cl()
        self.device = choose_device(device)
        self.ctx = cl.Context([self.device])
        self.queue = cl.CommandQueue(self.ctx)
        self._programs: dict = {}
        self._kernels: dict = {}
        self._kept: dict = {}

    @property
    def description(self) -> str:
        return f"{self.device.platform.name} {self.device.platform.version} / {self.device.name.strip()}"

    def program(self, filename: str, defines: dict | None = None):
        """Build ``kernels/<filename>`` (its headers inlined: kernel_source) once per set of
        ``-D`` values (only values that shape code go there; per-frame values are kernel
        arguments)."""
        cl = _cl()
        key = (filename, tuple(sorted((defines or {}).items())))
        if key not in self._programs:
            src = kernel_source(filename)
            opts = list(BUILD_OPTIONS)
            if self.simulator:
                # Oclgrind (21.10) cannot run the noalias scopes that inlining restrict
                # pointers leaves in LLVM's code, nor LLVM's sqrt intrinsic (common.h's
                # sqrt_inline); it checks kernels, it need not be fast
                opts += ["-Drestrict=", "-DOCLGRIND=1"]
            opts += [f"-D{k}={v}" for k, v in sorted((defines or {}).items())]
            with warnings.catch_warnings():
                # a build log with notes only (clang's, some drivers') is not the user's
                # business; errors still raise, and PYOPENCL_COMPILER_OUTPUT=1 shows the log
                if not os.environ.get("PYOPENCL_COMPILER_OUTPUT"):
                    warnings.simplefilter("ignore", cl.CompilerWarning)
                self._programs[key] = cl.Program(self.ctx, src).build(options=opts)
        return self._programs[key]

    def kernel(self, filename: str, name: str, defines: dict | None = None):
        """Kernel `name` of program `filename`, fetched once and typed: PyOpenCL sets an
        argument of a known type far faster than an untyped one that is not a buffer (its
        dispatch on the Python type; docs/pocl-notes.md, section 1). A device that gives no
        argument types, or a type PyOpenCL's cltypes does not name, leaves the kernel
        untyped (slower to launch, the same)."""
        cl = _cl()
        key = (filename, name, tuple(sorted((defines or {}).items())))
        if key not in self._kernels:
            k = self._kernels[key] = cl.Kernel(self.program(filename, defines), name)
            try:
                k.set_scalar_arg_dtypes([_arg_dtype(k, i) for i in range(k.num_args)])
            except (cl.Error, AttributeError):
                pass
        return self._kernels[key]

    def rows(self, gsize: tuple) -> tuple | None:
        """Local size for a launch of exactly gsize work-items: a work-group per row along
        dimension 0 (PoCL's fastest choice) where the device allows it, else its own."""
        if gsize[0] > min(self.device.max_work_group_size, self.device.max_work_item_sizes[0]):
            return None
        return (gsize[0],) + (1,) * (len(gsize) - 1)

    def to_device(self, array: np.ndarray):
        cl = _cl()
        a = np.ascontiguousarray(array)
        return cl.Buffer(self.ctx, cl.mem_flags.READ_ONLY | cl.mem_flags.COPY_HOST_PTR, hostbuf=a)

    @property
    def simulator(self) -> bool:
        """Whether the device is Oclgrind, which interprets kernels to check their memory
        accesses (docs/memory-safety.md)."""
        return "Oclgrind" in self.device.platform.name

    @property
    def host_memory(self) -> bool:
        """Whether the device works in host memory (a CPU device): a buffer over a host
        array then costs no copy. Not Oclgrind, which says it is a CPU but keeps its own
        copy of a buffer (its uninitialised-value check does not see what a host pointer
        holds)."""
        return bool(self.device.type & _cl().device_type.CPU) and not self.simulator

    def wrap(self, array: np.ndarray):
        """A read-only device buffer over a C-contiguous host array, without copying it on
        a host_memory device (the array must not change while kernels use it)."""
        cl = _cl()
        return cl.Buffer(self.ctx, cl.mem_flags.READ_ONLY | cl.mem_flags.USE_HOST_PTR,
                         hostbuf=np.ascontiguousarray(array))

    def empty(self, nbytes: int):
        cl = _cl()
        return cl.Buffer(self.ctx, cl.mem_flags.READ_WRITE, size=max(int(nbytes), 4))

    def kept(self, name: str, nbytes: int, fill: float | None = None):
        """A device buffer of at least nbytes kept under `name` across frames: a fresh one
        costs the OS's zeroing of its pages at first touch (docs/pocl-notes.md, section 6).
        fill: float32 value a fresh buffer starts with (for kernels that leave parts of it
        as they were)."""
        buf = self._kept.get(name)
        if buf is None or buf.size < nbytes:
            buf = self._kept[name] = self.empty(nbytes)
            if fill is not None:
                _cl().enqueue_fill_buffer(self.queue, buf, np.float32(fill), 0, buf.size)
        return buf

    def to_host(self, buf, shape, dtype=np.float32) -> np.ndarray:
        cl = _cl()
        out = np.empty(shape, dtype)
        cl.enqueue_copy(self.queue, out, buf)
        return out

    def output(self, name: str, shape, dtype=np.float32):
        """(array, buffer) for a result kernels write and the host keeps: a fresh host
        array and a buffer over it. On a host_memory device the buffer is the array's own
        memory (no copy back); elsewhere a buffer kept under
        `name`. Read the array after fetch(buffer, array)."""
        out = np.empty(shape, dtype)
        if self.host_memory:
            cl = _cl()
            return out, cl.Buffer(self.ctx, cl.mem_flags.WRITE_ONLY | cl.mem_flags.USE_HOST_PTR, hostbuf=out)
        return out, self.kept(name, out.nbytes)

    def in_place(self, name: str, array: np.ndarray):
        """A buffer through which kernels read and update a C-contiguous host array: on a
        host_memory device the array's own memory, elsewhere a buffer kept under `name`
        with the array copied in. Read the array after fetch(buffer, array)."""
        cl = _cl()
        if self.host_memory:
            return cl.Buffer(self.ctx, cl.mem_flags.READ_WRITE | cl.mem_flags.USE_HOST_PTR, hostbuf=array)
        buf = self.kept(name, array.nbytes)
        cl.enqueue_copy(self.queue, buf, array)
        return buf

    def fetch(self, buf, out: np.ndarray) -> np.ndarray:
        """Wait for the kernels writing `out` through buf (from output()) and return it."""
        cl = _cl()
        if self.host_memory:
            # mapping a USE_HOST_PTR buffer makes the host memory current (OpenCL 1.2,
            # 5.4.2: the mapped pointer is derived from host_ptr); no copy on a CPU
            mapped, _ = cl.enqueue_map_buffer(self.queue, buf, cl.map_flags.READ, 0, out.shape, out.dtype,
                                              is_blocking=True)
            mapped.base.release(self.queue)
            self.queue.finish()
        else:
            cl.enqueue_copy(self.queue, out, buf)
        return out


def _arg_dtype(k, i: int):
    """None for a pointer argument of kernel k, else the dtype of by-value argument i (its
    OpenCL C type name, e.g. int or float4, in PyOpenCL's cltypes)."""
    cl = _cl()
    import pyopencl.cltypes as cltypes
    if k.get_arg_info(i, cl.kernel_arg_info.ADDRESS_QUALIFIER) != cl.kernel_arg_address_qualifier.PRIVATE:
        return None
    return np.dtype(getattr(cltypes, k.get_arg_info(i, cl.kernel_arg_info.TYPE_NAME).strip()))
