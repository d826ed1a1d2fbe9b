"""Atomic file writes: a reader never sees a half-written output.

Every output goes to a temporary file in the same folder and is moved into
place with `os.replace`, which is atomic on POSIX file systems. An interrupted
run leaves either the old file or the new one, never a torn one.

A write that fails is never published: the temporary file is removed, a full disk
(ENOSPC, a used-up quota) is an OutputError naming the output and the free space
(`disk_full`), and a writer that reports failure by its result rather than by raising
(open3d, cv2) is checked with `check_written` before the move.
"""
from __future__ import annotations

import contextlib
import errno
import json
import math
import os
import shutil
import tempfile
from pathlib import Path
from typing import Iterator

from afmap_core.errors import OutputError

#: errno values that mean the file system is full (a quota that is used up counts as full).
DISK_FULL = (errno.ENOSPC, errno.EDQUOT)


def free_space(path: str | Path) -> str:
    """'1.9 MB free on DIR' for the file system holding `path` (its nearest existing folder)."""
    folder = Path(path).absolute()
    while not folder.is_dir() and folder != folder.parent:
        folder = folder.parent
    try:
        free = float(shutil.disk_usage(folder).free)
    except OSError:
        return f"free space on {folder} unknown"
    for unit in ("B", "KB", "MB", "GB", "TB"):
        if free < 1024 or unit == "TB":
            break
        free /= 1024
    amount = f"{free:.0f}" if unit == "B" else f"{free:.1f}"
    return f"{amount} {unit} free on {folder}"


def disk_full(path: str | Path) -> OutputError:
    """The error of an output that did not fit on its disk: the file and the free space."""
    return OutputError(f"no space left on the device ({free_space(path)}); nothing was written "
                       "under this name: free some space and run the command again", path)


def check_written(ok, path: str | Path, writer: str) -> None:
    """OutputError naming `path`, `writer` and the free space where a writer that reports
    failure by its result (open3d's write_*, cv2.imwrite) returned False."""
    if not ok:
        raise OutputError(f"{writer} could not write it ({free_space(path)}); nothing was "
                          "written under this name", path)


@contextlib.contextmanager
def atomic_path(path: str | Path, suffix: str | None = None) -> Iterator[Path]:
    """Yield a temporary path beside `path`; on success move it onto `path`.

    The temporary name keeps the final suffix so that libraries choosing a
    format by extension (cv2.imwrite, open3d) still work.
    """
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=suffix or path.suffix or ".tmp",
                                   dir=path.parent)
    except OSError as exc:  # a read-only or missing folder: name the output, not a temporary
        raise OutputError(f"cannot write here ({exc.strerror or exc}); expected a folder this "
                          "process may write to", path) from None
    os.close(fd)
    tmp_path = Path(tmp)
    # mkstemp makes 0600 files; outputs get the usual umask-based mode.
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp_path, 0o666 & ~umask)
    try:
        yield tmp_path
        os.replace(tmp_path, path)
    except BaseException as exc:
        with contextlib.suppress(FileNotFoundError):
            tmp_path.unlink()
        if isinstance(exc, OSError) and exc.errno in DISK_FULL:
            raise disk_full(path) from None  # names the output, not its temporary file
        raise


def write_bytes(path: str | Path, data: bytes) -> None:
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


def write_text(path: str | Path, text: str) -> None:
    write_bytes(path, text.encode("utf-8"))


def finite_json(obj):
    """`obj` with every NaN or infinite float replaced by None (JSON's null): bare NaN tokens
    are not JSON, and strict parsers (JavaScript's) reject them."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: finite_json(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [finite_json(v) for v in obj]
    return obj


def write_json(path: str | Path, obj) -> None:
    """`obj` as strict JSON (non-finite numbers written as null, finite_json)."""
    text = json.dumps(finite_json(obj), indent=2, sort_keys=True, allow_nan=False)
    write_text(path, text + "\n")
