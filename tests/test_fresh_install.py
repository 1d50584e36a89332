"""What a new user meets: every module imports, and the command line's normal use prints
nothing on stderr (no warning of a dependency, no traceback), each in a process of its
own, as a user runs it (modules the test process already imported would hide warnings)."""
import os
import subprocess
import sys
from pathlib import Path

import pytest

from .test_config import BASE, write_config

PACKAGES = ("skyfire", "skyfire.phenomena", "skyfire.render", "skyfire.kernels", "skyfire.pipelines")


def run(*args: str, cwd: Path, env: dict | None = None) -> subprocess.CompletedProcess:
    """A command in a new interpreter with the user's default warning filters (and the
    environment variables ``env`` besides)."""
    env = {**{k: v for k, v in os.environ.items() if k not in ("PYTHONWARNINGS", "PYOPENCL_COMPILER_OUTPUT")},
           **(env or {})}
    return subprocess.run([sys.executable, *args], cwd=cwd, env=env, capture_output=True, text=True, timeout=600)


def skyfire(*args: str, cwd: Path, env: dict | None = None) -> subprocess.CompletedProcess:
    """`skyfire ARGS`: the installed entry point beside this interpreter, where there is one."""
    script = Path(sys.executable).with_name("skyfire")
    if script.exists():
        return run(str(script), *args, cwd=cwd, env=env)
    return run("-m", "skyfire.pipelines.cli", *args, cwd=cwd, env=env)


def test_every_module_imports_without_a_warning(tmp_path):
    code = ("import importlib, pkgutil, warnings\n"
            "warnings.simplefilter('error')\n"
            f"for name in {PACKAGES!r}:\n"
            "    package = importlib.import_module(name)\n"
            "    for m in pkgutil.iter_modules(package.__path__, name + '.'):\n"
            "        if not m.ispkg:\n"
            "            importlib.import_module(m.name)\n"
            "import colour  # what the previews and colour tables use\n")
    done = run("-c", code, cwd=tmp_path)
    assert done.returncode == 0 and done.stderr == "", done.stderr


@pytest.mark.parametrize("args", [("--help",), ("info",)], ids=["help", "info"])
def test_command_prints_no_warning(tmp_path, args):
    done = skyfire(*args, cwd=tmp_path)
    assert done.returncode == 0 and done.stdout and done.stderr == "", done.stderr


def test_tiny_render_prints_no_warning(tmp_path):
    config = write_config(tmp_path / "shot", {**BASE, "output": {"path": "out/f.####.exr", "png": True}})
    done = skyfire("render", str(config), cwd=tmp_path)
    assert done.returncode == 0 and done.stderr == "", done.stderr
    assert sorted(p.name for p in (config.parent / "out").iterdir()) == ["f.0001.exr", "f.0001.png"]


FIRST_STORM = """
[camera]
position = [0.0, -0.4, -5.0]
look_at = [0.0, 0.0, 0.0]
fov_y = 40.0
width = 24
height = 17

[output]
path = "out/f.####.exr"
png = true

[[lights]]
type = "directional"
direction = [0.3, -0.8, 0.5]
irradiance = 2.0

[[volumes]]
type = "cloud"
placement = "cumulus"
count = 300
seed = 1
bbox_min = [-1.0, 0.0, -0.8]
bbox_max = [1.0, 0.9, 0.8]
resolution = 20
sigma_t = 8.0

# at its return stroke, from the cloud's base down
[[volumes]]
type = "lightning"
start_time = -0.32
start = [0.0, 0.3, 0.0]
target = [0.2, -1.3, -0.1]
resolution = 24
"""


def test_a_first_render_builds_its_kernels_without_a_word(tmp_path):
    # a cloud's splat and a bolt drawn over it, with PoCL's and PyOpenCL's caches empty as
    # on a new machine: what the kernel compiler prints (warnings it writes to stderr
    # itself, past PyOpenCL's filters) reaches the user's terminal on their first render
    (tmp_path / "shot.toml").write_text(FIRST_STORM)
    done = skyfire("render", "shot.toml", cwd=tmp_path,
                   env={"POCL_CACHE_DIR": str(tmp_path / "pocl"), "XDG_CACHE_HOME": str(tmp_path / "cache")})
    assert done.returncode == 0 and done.stderr == "", done.stderr
