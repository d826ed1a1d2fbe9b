"""`afmap`: the command line of the project, one subcommand per stage.

Each subcommand lives in its own module under `pipeline/cli/commands/` and exposes
`register(subparsers)`, which adds its parser and sets `func(args) -> int`.
Modules are imported lazily when their command runs, so `afmap --help` is fast
and one stage's heavy imports (torch, open3d) never slow another.
"""
from __future__ import annotations

import argparse
import importlib
import os
import shlex
import sys

from afmap_core.errors import AfmapError

# name -> (module, one-line help). Order is the order of the stages.
COMMANDS: dict[str, tuple[str, str]] = {
    "info": ("pipeline.cli.commands.info", "describe a KITTI-layout sequence folder"),
    "synth": ("pipeline.cli.commands.synth", "generate a synthetic KITTI-layout sequence"),
    "poses": ("pipeline.cli.commands.poses", "estimate camera poses with a pose source and score them"),
    "train": ("pipeline.cli.commands.train", "train AFNet from a YAML config"),
    "run": ("pipeline.cli.commands.run", "map a sequence: poses, AFNet depth, TSDF map, rerun recording"),
    "depth": ("pipeline.cli.commands.depth", "AFNet depth per frame as KITTI depth PNGs, scored on LiDAR"),
    "table": ("pipeline.cli.commands.table", "the paper's SLAM-pose depth table over sequences"),
    "noise-bench": ("pipeline.cli.commands.noise_bench", "the paper's synthetic pose-noise benchmark"),
    "batch": ("pipeline.cli.commands.batch", "many mapping runs on Ray (local, or a cluster with --address)"),
    "demo": ("pipeline.cli.commands.demo", "generate a synthetic sequence and map it end to end"),
    "view": ("pipeline.cli.commands.view", "open runs' recordings in rerun's viewer (native, or --web)"),
}


def _load(module_name: str):
    try:
        return importlib.import_module(module_name)
    except ModuleNotFoundError as exc:
        if exc.name == module_name:
            return None
        raise


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="afmap",
        description="Offline SLAM-plus-depth mapping of KITTI odometry sequences with AFNet. "
                    "Run 'afmap COMMAND --help' for the options of a command.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (module_name, help_text) in COMMANDS.items():
        module = _load(module_name) if only in (None, name) else None
        if module is not None:
            module.register(sub)
        else:
            p = sub.add_parser(name, help=help_text + ("" if module or only else " (not built yet)"),
                               description=help_text)
            p.set_defaults(func=_not_built(name))
    return parser


def _not_built(name: str):
    def run(args) -> int:
        print(f"afmap {name}: this stage is not built yet in this version of afmap",
              file=sys.stderr)
        return 2
    return run


def _one_line_warnings() -> None:
    """Warnings as one line each ("afmap: warning: ..."), not Python's two with a source line."""
    import warnings

    warnings.formatwarning = lambda message, category, *rest: f"afmap: warning: {message}\n"


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    # --debug anywhere on the line (or AFMAP_DEBUG=1): show tracebacks instead of one line.
    debug = "--debug" in argv or os.environ.get("AFMAP_DEBUG", "") not in ("", "0")
    argv = [a for a in argv if a != "--debug"]
    # Import only the command asked for, unless the user asks for the overview.
    only = argv[0] if argv and argv[0] in COMMANDS else None
    parser = build_parser(only)
    parser.add_argument("--debug", action="store_true",
                        help="show the full traceback of an error (also AFMAP_DEBUG=1)")
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 0
    if not debug:
        _one_line_warnings()
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        if debug:
            raise
        again = shlex.join(["afmap", *argv])
        if args.command == "run":
            print(f"\nafmap run: interrupted; what was finished is kept. Resume with:\n  {again}",
                  file=sys.stderr)
        else:
            print(f"\nafmap {args.command}: interrupted. To start again: {again}",
                  file=sys.stderr)
        return 130
    except AfmapError as exc:
        if debug:
            raise
        # One line, even where a message quotes a library's multi-line text.
        print(f"afmap {args.command}: error: " + " ".join(s.strip() for s in str(exc).splitlines()),
              file=sys.stderr)
        return 1
    except OSError as exc:
        if debug:
            raise
        where = f"{exc.filename}: " if exc.filename else ""
        print(f"afmap {args.command}: error: {where}{exc.strerror or exc}", file=sys.stderr)
        return 1
    except Exception as exc:  # noqa: BLE001 - a bug of ours: one line, the traceback on request
        if debug:
            raise
        print(f"afmap {args.command}: internal error: {type(exc).__name__}: {exc} "
              "(a bug in afmap; rerun with --debug for the traceback and report it)",
              file=sys.stderr)
        return 1
