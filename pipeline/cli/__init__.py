"""`afmap`: the command line of the project, one subcommand per stage.

A typer app: each subcommand is a typed function in its own module under
`pipeline/cli/commands/` (its `register(app)` adds it), built from the shared
options of `pipeline.cli.options` and the choice sets of the pydantic configs.
Typer gets it through `options.deferred`, so parsing only binds the arguments;
`main` runs the command once the whole line has parsed, so every command reports
errors, Ctrl-C and exit codes the same way. The stages that pull torch, open3d,
rerun or ray are imported inside the command functions, so `afmap --help` and each
command's `--help` stay fast.
"""
from __future__ import annotations

import contextlib
import os
import shlex
import signal
import sys
import threading
from typing import Annotated

import typer

from afmap_core.errors import AfmapError, Terminated
from pipeline.cli import options
from pipeline.cli.commands import (batch, demo, depth, eval_split, info, noise_bench, poses,
                                   run, synth, table, train, view)

try:  # typer >= 0.22 carries its own copy of click
    from typer._click.exceptions import ClickException
except ImportError:  # pragma: no cover - older typer on the click package
    from click.exceptions import ClickException

#: In the order of the stages (and of `afmap --help`).
COMMAND_MODULES = (info, synth, poses, train, run, depth, eval_split, table, noise_bench, batch,
                   demo, view)

DESCRIPTION = ("Offline SLAM-plus-depth mapping of KITTI odometry sequences with AFNet. "
               "Run 'afmap COMMAND --help' for the options of a command; the commands with a "
               "config take --config, --set KEY=VALUE and --print-config alike.")


def build_app() -> typer.Typer:
    """The `afmap` typer app with every command."""
    app = typer.Typer(name="afmap", help=DESCRIPTION, rich_markup_mode=None,
                      add_completion=False, pretty_exceptions_enable=False,
                      context_settings={"help_option_names": ["-h", "--help"]})

    @app.callback()
    def _afmap(debug: Annotated[bool, typer.Option(
            "--debug", help="show the full traceback of an error (also AFMAP_DEBUG=1); "
                            "allowed anywhere on the line")] = False) -> None:
        """--debug is taken off the line by `main`; declared here for --help."""

    for module in COMMAND_MODULES:
        module.register(app)
    return app


def build_command():
    """The click command typer makes of the app (what `main` parses with)."""
    return typer.main.get_command(build_app())


def _one_line_warnings() -> None:
    """Warnings as one line each ("afmap: warning: ..."), not Python's two with a source line."""
    import warnings

    warnings.formatwarning = lambda message, category, *rest: f"afmap: warning: {message}\n"


def _normalise(command, argv: list[str]) -> tuple[str | None, list[str]]:
    """(the command name, argv with deprecated spellings replaced and several values after
    one list option, `--set a=1 b=2`, spelt as typer reads them, `--set a=1 --set b=2`).

    Both are done here because click has neither: an option of several values after one
    flag (argparse's nargs="+"), nor a hidden second name of an option."""
    name = next((a for a in argv if not a.startswith("-")), None)
    sub = command.commands.get(name) if name else None
    if sub is None:
        return name, argv
    aliases = {**options.DEPRECATED_ALIASES["*"], **options.DEPRECATED_ALIASES.get(name, {})}
    several = {o for p in sub.params if getattr(p, "multiple", False) for o in p.opts}
    out: list[str] = []
    i = 0
    while i < len(argv):
        arg = argv[i]
        if arg == "--":
            out += argv[i:]
            break
        flag, eq, value = arg.partition("=")
        if flag in aliases:
            print(f"afmap {name}: warning: {flag} is deprecated; use {aliases[flag]}",
                  file=sys.stderr)
            arg = flag = aliases[flag] + eq + value
        i += 1
        if arg in several:
            values = []
            while i < len(argv) and not argv[i].startswith("-"):
                values.append(argv[i])
                i += 1
            if not values and arg == "--set":  # a bare --set sets nothing
                continue
            out += [x for v in values for x in (arg, v)] or [arg]
        else:
            out.append(arg)
    return name, out



def parse(argv: list[str]):
    """(command name, its run as a callable) for a command line; SystemExit for --help
    (0) and for a usage error (2, after printing it), as argparse did."""
    command = build_command()
    name, argv = _normalise(command, argv)
    try:
        job = command.main(args=argv, prog_name="afmap", standalone_mode=False)
    except ClickException as exc:
        exc.show()
        raise SystemExit(exc.exit_code) from None
    if not isinstance(job, options.CommandRun):  # --help (or -h) was printed
        raise SystemExit(job or 0)
    return name, job


def _terminate(signum, frame) -> None:
    """SIGTERM: raise Terminated (a KeyboardInterrupt) so the command stops as on Ctrl-C;
    a second SIGTERM while it cleans up ends the process at once."""
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    raise Terminated("SIGTERM")


@contextlib.contextmanager
def _sigterm_as_interrupt():
    """While the command runs, SIGTERM is handled as Ctrl-C is (main thread only)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGTERM, _terminate)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def _reader_gone() -> bool:
    """stdout is a pipe whose reader has closed it; if so, stdout now goes to /dev/null, so
    that Python's own flush at exit does not complain about it a second time."""
    import select

    try:
        fd = sys.stdout.fileno()
        poll = select.poll()
        poll.register(fd, select.POLLOUT)
        gone = any(events & select.POLLERR for _, events in poll.poll(0))
    except (AttributeError, OSError, ValueError):  # no real stdout (captured, closed)
        return False
    if gone:
        os.dup2(os.open(os.devnull, os.O_WRONLY), fd)
    return gone


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    # --debug anywhere on the line (or AFMAP_DEBUG=1): show tracebacks instead of one line.
    debug = "--debug" in argv or os.environ.get("AFMAP_DEBUG", "") not in ("", "0")
    line = [a for a in argv if a != "--debug"]
    if not line:
        build_command().main(args=["--help"], prog_name="afmap", standalone_mode=False)
        return 0
    name, job = parse(line)
    if not debug:
        _one_line_warnings()
    try:
        with _sigterm_as_interrupt():
            return int(job() or 0)
    except KeyboardInterrupt as exc:
        if debug:
            raise
        again = shlex.join(["afmap", *argv])
        how = "terminated (SIGTERM)" if isinstance(exc, Terminated) else "interrupted"
        if name == "run":
            print(f"\nafmap run: {how}; what was finished is kept. Resume with:\n  {again}",
                  file=sys.stderr)
        else:
            print(f"\nafmap {name}: {how}. To start again: {again}", file=sys.stderr)
        return 143 if isinstance(exc, Terminated) else 130
    except AfmapError as exc:
        if debug:
            raise
        # One line, even where a message quotes a library's multi-line text.
        print(f"afmap {name}: error: " + " ".join(s.strip() for s in str(exc).splitlines()),
              file=sys.stderr)
        return 1
    except OSError as exc:
        if isinstance(exc, BrokenPipeError) and _reader_gone():
            return 141  # `afmap ... | head`: the reader has what it wanted; stop quietly, as cat does
        if debug:
            raise
        where = f"{exc.filename}: " if exc.filename else ""
        print(f"afmap {name}: error: {where}{exc.strerror or exc}", file=sys.stderr)
        return 1
    except Exception as exc:  # noqa: BLE001 - a bug of ours: one line, the traceback on request
        if debug:
            raise
        print(f"afmap {name}: internal error: {type(exc).__name__}: {exc} "
              "(a bug in afmap; rerun with --debug for the traceback and report it)",
              file=sys.stderr)
        return 1
