"""The ``skyfire`` command line (also ``python -m skyfire``).

    skyfire render CONFIG.toml [--frames 1-48|12|1-48x2] [--out PATTERN] [--method M] [--device D]
                               [--overwrite] [--workers N | --scheduler ADDRESS] [--quiet]
    skyfire preview CONFIG.toml [--frame 12 | --every N] [--movie] [--size PIXELS] [--out FILE]
    skyfire validate CONFIG.toml
    skyfire info
    skyfire bench core|cloud|explosion|batch|multiscatter [ARGS...]

Exit status: 0 done, 2 a usage, config or device error (printed as ``skyfire: error: ...``,
one line per problem, without a traceback), 1 an output that could not be written or a
frame that failed.
"""
from __future__ import annotations

import argparse
import importlib
import signal
import sys

from skyfire.render import METHODS
from skyfire.render.context import DeviceError, choose_device, list_devices

from .config import ConfigError, load_config
from .export import MissingAOVError


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="skyfire", description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)

    render = sub.add_parser("render", help="render the frames of a TOML scene config",
                            description="Render a config's frames to EXR (and PNG, movie). A rerun skips the "
                                        "frames that are complete and renders the missing and out-of-date ones.")
    render.add_argument("config", help="scene config (TOML)")
    render.add_argument("--out", help="output pattern with a frame number: a run of '#', %%04d or $F4, "
                                      "relative to the working directory (overrides [output] path)")
    render.add_argument("--frames", help='frames to render: "A-B", "A" or "A-BxN" (every Nth) '
                                         "(default: all of the config's)")
    render.add_argument("--method", choices=METHODS, help="overrides [render] method")
    render.add_argument("--device", help='OpenCL device: "P:D", "cpu", "gpu" or a name substring '
                                         "(default: PYOPENCL_CTX, else the CPU device; see `skyfire info`)")
    render.add_argument("--overwrite", action="store_true", default=None,
                        help="render every frame, replacing existing output files")
    where = render.add_mutually_exclusive_group()
    where.add_argument("--workers", type=int, metavar="N", help="render on a local Dask cluster of N processes")
    where.add_argument("--scheduler", metavar="ADDRESS", help="render on an existing Dask cluster "
                                                              "(tcp://host:8786); workers write the files")
    render.add_argument("--retries", type=int, default=2, help="Dask retries of a failed frame (default 2)")
    render.add_argument("--quiet", action="store_true", help="no progress bar or per-frame lines")
    render.add_argument("--verbose", action="store_true", help="a line per frame of what [render] quality chose "
                                                               "(resolutions, pixels_per_voxel, step, shadow_spacing)")

    preview = sub.add_parser("preview", help="a quick low-resolution PNG, contact sheet or movie",
                             description="Render at preview size: one frame's PNG, a contact sheet of every "
                                         "Nth frame, or a movie. Written beside the frames as "
                                         "<name>.preview.png or .preview.mp4 (replaced each time).")
    preview.add_argument("config", help="scene config (TOML)")
    which = preview.add_mutually_exclusive_group()
    which.add_argument("--frame", type=int, help="the frame to preview (default: the first)")
    which.add_argument("--every", type=int, metavar="N", help="a contact sheet (or movie) of every Nth frame")
    preview.add_argument("--movie", action="store_true", help="an MP4 of the frames (every one, or every Nth)")
    preview.add_argument("--size", type=int, default=320, help="pixels along the longer side (default 320)")
    preview.add_argument("--out", help="the preview file (default beside the frames)")
    preview.add_argument("--overwrite", action="store_true", help="replace an existing --out file")
    preview.add_argument("--device", help="OpenCL device (see `skyfire render --help`)")

    validate = sub.add_parser("validate", help="check a config (every key, file and frame) and render nothing")
    validate.add_argument("config", help="scene config (TOML)")

    sub.add_parser("info", help="list OpenCL devices and the default one")

    bench = sub.add_parser("bench", help="benchmarks: `skyfire bench core|cloud|explosion|batch|multiscatter ...`")
    bench.add_argument("args", nargs=argparse.REMAINDER, help="passed to skyfire.pipelines.bench.main")
    return parser


def _render(args) -> int:
    from .sequence import render_sequence
    if args.workers is not None and args.workers < 1:
        return _fail(f"--workers must be at least 1, got {args.workers}")
    summary = render_sequence(load_config(args.config), args.frames, args.out, method=args.method,
                              overwrite=args.overwrite, workers=args.workers, scheduler=args.scheduler,
                              device=args.device, retries=args.retries, progress="quiet" if args.quiet else "auto",
                              verbose=args.verbose)
    if not args.quiet:
        print("\n".join(summary.lines()), flush=True)
    elif summary.overflow:
        print(summary.overflow_note(), file=sys.stderr)
    return 1 if summary.failed else 0


def _preview(args) -> int:
    from .preview import preview
    from .sequence import _renderer
    config = load_config(args.config)
    if args.every is not None:
        if args.every < 1:
            return _fail(f"--every must be at least 1, got {args.every}")
        frames = range(config.frames.start, config.frames[-1] + 1, args.every)
    elif args.movie:
        frames = config.frames
    else:
        frames = config.select_frames(None if args.frame is None else str(args.frame))[:1]
    if args.size < 1:
        return _fail(f"--size must be at least 1, got {args.size}")
    path = preview(config, frames, out=args.out, movie=args.movie, long_side=args.size,
                   overwrite=args.overwrite, renderer=_renderer(args.device))
    print(f"{path} ({len(frames)} frame{'s' * (len(frames) > 1)})")
    return 0


def _validate(args) -> int:
    config = load_config(args.config)
    data = config.data
    print(f"{args.config}: ok ({len(config.frames)} frame{'s' * (len(config.frames) > 1)} "
          f"{config.frames.start}-{config.frames[-1]}, {len(data.get('lights', []))} lights, "
          f"{len(data.get('volumes', []))} volumes; writes {config.output.path})")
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
        if e.name == "mitsuba":  # an optional extra (the reference): its message says how to get it
            return _fail(str(e))
        package = (e.name or "?").partition(".")[0]
        return _fail(f"`skyfire bench` needs the package {package!r}, a dependency of skyfire: pip install {package}")


def _fail(message, status: int = 2) -> int:
    for line in str(message).splitlines() or [""]:
        print(f"skyfire: error: {line}", file=sys.stderr)
    return status


_COMMANDS = {"render": _render, "preview": _preview, "validate": _validate, "info": _info, "bench": _bench}


def _terminate(signum, frame):
    # SIGTERM (a farm manager's or a user's kill) unwinds like Ctrl-C: a file being
    # written is removed instead of left behind under its temporary name
    raise SystemExit(128 + signum)


def main(argv: list[str] | None = None) -> int:
    """Run the command line on ``argv`` (default ``sys.argv[1:]``); returns the exit status."""
    args = _parser().parse_args(argv)
    previous = signal.signal(signal.SIGTERM, _terminate)
    try:
        return _COMMANDS[args.command](args)
    except (ConfigError, DeviceError, FileExistsError, MissingAOVError) as e:
        return _fail(e)
    except ModuleNotFoundError as e:
        return _fail(e)
    except OSError as e:
        return _fail(e, 1)
    finally:
        signal.signal(signal.SIGTERM, previous)


if __name__ == "__main__":
    sys.exit(main())
