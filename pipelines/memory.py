"""What a frame needs of this machine's memory, roughly, so that sizes which cannot fit are
refused (naming their key) before any work, instead of the process being killed midway."""

from __future__ import annotations

import functools
import os

# Per output pixel: device image, host copy, half copy, preview, AOV layers.
BYTES_PER_PIXEL = 160
# Per voxel of a volume's grid: density, shaded light, transmittance.
BYTES_PER_VOXEL = 24
# Peak host memory while generating one particle (a cumulus and an explosion of 10^6
# particles peaked at 370-380 bytes each: positions, radii, the growth's candidates).
BYTES_PER_PARTICLE = 400


@functools.lru_cache(maxsize=1)
def memory_bytes() -> int:
    """This machine's physical memory, bytes."""
    return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")


def size_text(n: float) -> str:
    """A byte count for people: '12.3 GiB'."""
    for unit in ("bytes", "KiB", "MiB", "GiB", "TiB", "PiB"):
        if n < 1024 or unit == "PiB":
            return f"{n:.0f} {unit}" if unit == "bytes" else f"{n:.1f} {unit}"
        n /= 1024


def check_particles(count) -> None:
    """ValueError naming 'count' where generating ``count`` particles cannot fit in memory
    (other values of count are the generator's to judge)."""
    if isinstance(count, int) and count * BYTES_PER_PARTICLE > memory_bytes():
        raise ValueError(f"'count' {count} particles need about {size_text(count * BYTES_PER_PARTICLE)} "
                         f"of memory to generate, more than this machine's {size_text(memory_bytes())}")
