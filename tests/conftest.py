import importlib.util
import os
import re
import tempfile
from pathlib import Path

import numpy as np
import pytest

# Debian's oclgrind package (21.10); docs/pocl-notes.md
OCLGRIND_ICD = "/usr/lib/oclgrind/liboclgrind-rt-icd.so"
# PyOpenCL asks every device for OpenCL 2.x and 3.0 parameters when it builds a program;
# Oclgrind, an OpenCL 1.2 device, answers CL_INVALID_VALUE: PyOpenCL's probes, not skyfire's calls
PYOPENCL_PROBE = re.compile(r"Oclgrind - OpenCL runtime error detected\s+Function: clGetDeviceInfo\s+"
                            r"Error:\s+CL_INVALID_VALUE\s+For argument 'param_name'\s*")


def pytest_addoption(parser):
    parser.addoption("--oclgrind", action="store_true",
                     help="run the tests marked 'oclgrind' on Oclgrind, with its checks of memory accesses, data "
                          "races and API calls; any error it reports fails the test (docs/pocl-notes.md)")


def pytest_configure(config):
    config.addinivalue_line("markers", "oclgrind: small enough to run on Oclgrind (pytest --oclgrind)")
    if not config.getoption("--oclgrind"):
        return
    if not Path(OCLGRIND_ICD).exists():
        raise pytest.UsageError(f"--oclgrind needs Oclgrind's OpenCL driver {OCLGRIND_ICD}: apt-get install oclgrind")
    scratch = Path(tempfile.mkdtemp(prefix="skyfire-oclgrind-"))
    (scratch / "oclgrind.icd").write_text(OCLGRIND_ICD + "\n")
    # before the first platform query: the ICD loader reads the vendors folder then
    os.environ["OCL_ICD_VENDORS"] = str(scratch)
    os.environ.update(OCLGRIND_DATA_RACES="1", OCLGRIND_CHECK_API="1", OCLGRIND_LOG=str(scratch / "oclgrind.log"))
    import pyopencl as cl
    index = next((i for i, p in enumerate(cl.get_platforms()) if "Oclgrind" in p.name), None)
    if index is None:
        raise pytest.UsageError(f"--oclgrind: no Oclgrind platform among {[p.name for p in cl.get_platforms()]}")
    os.environ["PYOPENCL_CTX"] = f"{index}:0"
    config.oclgrind_log = scratch / "oclgrind.log"
    poison_fresh_buffers()


def poison_fresh_buffers():
    """Every fresh device buffer starts as bytes 0xff (a float NaN, an int -1): a kernel that
    reads what nobody wrote gets NaN into its result or an index Oclgrind sees out of bounds.
    Oclgrind's own uninitialised-value check cannot be used: it takes no account of fills and
    host pointers, and crashes on the compositors (docs/pocl-notes.md)."""
    import pyopencl as cl

    from skyfire.render.context import GPU
    empty = GPU.empty

    def poisoned(self, nbytes):
        buf = empty(self, nbytes)
        cl.enqueue_fill_buffer(self.queue, buf, np.uint8(0xFF), 0, buf.size)
        return buf
    GPU.empty = poisoned


@pytest.fixture(autouse=True)
def oclgrind_reports(request):
    """With --oclgrind: fail the test if Oclgrind reported anything while it ran."""
    log = getattr(request.config, "oclgrind_log", None)
    if log is None:
        yield
        return
    start = log.stat().st_size if log.exists() else 0
    yield
    with open(log, "rb") as f:
        f.seek(start)
        reports = PYOPENCL_PROBE.sub("", f.read().decode(errors="replace")).strip()
    if reports:
        pytest.fail(f"Oclgrind reported:\n{reports[:4000]}", pytrace=False)


def pytest_collection_modifyitems(config, items):
    """With --oclgrind, only the tests marked oclgrind. Tests marked mitsuba compare against
    Mitsuba 3, an optional extra: skipped, saying why, where it is not installed. (One hook:
    a second definition of it in this module would replace the first.)"""
    if config.getoption("--oclgrind"):
        chosen = [item for item in items if item.get_closest_marker("oclgrind")]
        config.hook.pytest_deselected(items=[item for item in items if not item.get_closest_marker("oclgrind")])
        items[:] = chosen
    if importlib.util.find_spec("mitsuba") is not None:
        return
    skip = pytest.mark.skip(reason="needs Mitsuba 3 as reference: pip install -e '.[reference]' (mitsuba==3.9.1)")
    for item in items:
        if "mitsuba" in item.keywords:
            item.add_marker(skip)


@pytest.fixture(scope="session")
def renderer():
    """One OpenCL context for the whole suite (programs build once, as in production)."""
    from skyfire.render import Renderer
    return Renderer()


def smooth_density(shape, seed=0, blobs=6):
    """(nz, ny, nx) float32: a sum of gaussian blobs, smooth at the voxel scale, zero-ish
    at the faces: a stand-in cloud with a known, reproducible shape."""
    rng = np.random.default_rng(seed)
    z, y, x = np.meshgrid(*[np.linspace(-1, 1, n) for n in shape], indexing="ij")
    d = np.zeros(shape)
    for _ in range(blobs):
        c = rng.uniform(-0.4, 0.4, 3)
        r = rng.uniform(0.2, 0.45)
        d += rng.uniform(0.5, 1.5) * np.exp(-((x - c[0]) ** 2 + (y - c[1]) ** 2 + (z - c[2]) ** 2) / r**2)
    return d.astype(np.float32)
