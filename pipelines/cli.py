"""The ``skyfire`` command line.

    skyfire render CONFIG.toml [--out PATH] [--frames A-B] [--method M] [--device D] [--overwrite]
    skyfire info
    skyfire bench core [ARGS...]

Exit status: 0 done, 2 a usage, config or device error (printed as ``skyfire: error: ...``,
without a traceback), 1 an output that could not be written.
"""
from __future__ import annotations

import argparse
import importlib
import sys
import time

from skyfire.render import METHODS
from skyfire.render.context import DeviceError, choose_device, list_devices

from .config import ConfigError, load_config
from .export import check_outputs, frame_metadata


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="skyfire", description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)

    render = sub.add_parser("render", help="render the frames of a TOML scene config")
    render.add_argument("config", help="scene config (TOML)")
    render.add_argument("--out", help="output pattern with a run of '#' for the frame number, "
                                      "relative to the working directory (overrides [output] path)")
    render.add_argument("--frames", help='frames to render, "A-B" or "A" (default: all of the config\'s)')
    render.add_argument("--method", choices=METHODS, help="overrides [render] method")
    render.add_argument("--device", help='OpenCL device: "P:D", "cpu", "gpu" or a name substring '
                                         "(default: PYOPENCL_CTX, else the CPU device; see `skyfire info`)")
    render.add_argument("--overwrite", action="store_true", default=None,
                        help="replace existing output files")

    sub.add_parser("info", help="list OpenCL devices and the default one")

    bench = sub.add_parser("bench", help="benchmarks: `skyfire bench core ...`")
    bench.add_argument("args", nargs=argparse.REMAINDER, help="passed to skyfire.pipelines.bench.main")
    return parser


def _render(args) -> int:
    config = load_config(args.config).with_overrides(method=args.method, out=args.out,
                                                     overwrite=args.overwrite)
    frames = config.select_frames(args.frames)
    # Every frame's inputs and outputs are checked before the first render.
    config.check(frames)
    check_outputs([p for f in frames for p in config.output.paths(f)], config.output.overwrite)

    from skyfire.render import Renderer  # pulls in pyopencl
    renderer = Renderer(args.device)
    device = renderer.gpu.description
    for f in frames:
        scene, settings = config.scene(f)
        start = time.perf_counter()
        frame = renderer.render(scene, settings)
        seconds = time.perf_counter() - start
        ways = {k: frame.metadata[k] for k in ("composite", "shading") if k in frame.metadata}
        metadata = frame_metadata(frame=f, time=config.time(f), scene=scene, settings=settings,
                                  device=device, seconds=seconds, timings=frame.timings, ways=ways)
        written = config.output.write(f, frame.rgba, metadata)
        # what the renderer kept from the frame before (inputs that did not change)
        grids = frame.metadata["textures_kept"]
        kept = [f"{grids} grid{'s' * (grids > 1)} kept"] if grids else []
        if frame.metadata.get("shadows_kept"):
            kept.append("shadows kept")
        print(f"frame {f}: {', '.join(map(str, written))} ({seconds:.2f} s{''.join(', ' + k for k in kept)})",
              flush=True)
    return 0


def _info(args) -> int:
    devices = list_devices()
    default = choose_device(None)
    default_key = (default.platform.name, default.platform.version, default.name.strip())
    marked = False
    for d in devices:
        is_default = not marked and (d["platform"], d["platform_version"], d["device"]) == default_key
        marked |= is_default
        print(f"{'*' if is_default else ' '} {d['index']}  {d['platform']} ({d['platform_version']}) / "
              f"{d['device']}  [{d['type']}, {d['compute_units']} compute units, {d['global_mem_mb']} MiB]")
    print("* default device (choose another with --device or PYOPENCL_CTX)")
    return 0


def _bench(args) -> int:
    try:
        bench = importlib.import_module("skyfire.pipelines.bench")
        return bench.main(args.args)
    except ModuleNotFoundError as e:
        if e.name == "skyfire.pipelines.bench":
            return _fail("`skyfire bench` is not available: this installation has no "
                         "skyfire.pipelines.bench module (pipelines/bench.py)")
        package = (e.name or "?").partition(".")[0]
        return _fail(f"`skyfire bench` needs the package {package!r}, a dependency of skyfire: pip install {package}")


def _fail(message, status: int = 2) -> int:
    print(f"skyfire: error: {message}", file=sys.stderr)
    return status


_COMMANDS = {"render": _render, "info": _info, "bench": _bench}


def main(argv: list[str] | None = None) -> int:
    """Run the command line on ``argv`` (default ``sys.argv[1:]``); returns the exit status."""
    args = _parser().parse_args(argv)
    try:
        return _COMMANDS[args.command](args)
    except (ConfigError, DeviceError, FileExistsError) as e:
        return _fail(e)
    except OSError as e:
        return _fail(e, 1)


if __name__ == "__main__":
    sys.exit(main())
