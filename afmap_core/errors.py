"""The project's error types.

Every error caused by bad input names the file (and line, where there is one),
the value that was wrong and what was expected, so a user can fix the input
without reading our code.
"""
from __future__ import annotations

from pathlib import Path


class AfmapError(Exception):
    """Base class of every error this project raises on purpose."""


class DataError(AfmapError):
    """Bad or missing input data: a file, a line in it, or a value."""

    def __init__(self, message: str, path: str | Path | None = None, line: int | None = None):
        self.path = None if path is None else Path(path)
        self.line = line
        where = ""
        if path is not None:
            where = f"{path}"
            if line is not None:
                where += f":{line}"
            where += ": "
        super().__init__(where + message)


class ConfigError(AfmapError):
    """A configuration with unknown keys, wrong types or impossible values."""


class CheckpointError(AfmapError):
    """A checkpoint that does not fit the model: missing, extra or wrong-shaped tensors."""


class PoseError(AfmapError):
    """Poses that cannot be used: singular, non-finite or mismatched in count."""


class OutputError(DataError):
    """An output that cannot be written: a read-only folder, a full disk, a writer that
    failed. Names the output file."""


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised where the process is so that it stops as a Ctrl-C does: what is
    finished is kept, the manifest says so, and the command says how to start again."""
