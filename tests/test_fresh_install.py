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


def run(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    """A command in a new interpreter with the user's default warning filters."""
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONWARNINGS", "PYOPENCL_COMPILER_OUTPUT")}
    return subprocess.run([sys.executable, *args], cwd=cwd, env=env, capture_output=True, text=True, timeout=300)


def skyfire(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    """`skyfire ARGS`: the installed entry point beside this interpreter, where there is one."""
    script = Path(sys.executable).with_name("skyfire")
    if script.exists():
        return run(str(script), *args, cwd=cwd)
    return run("-m", "skyfire.pipelines.cli", *args, cwd=cwd)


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
