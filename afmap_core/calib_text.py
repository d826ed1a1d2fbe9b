"""KITTI calibration text: `KEY: numbers` lines, parsed once for every calibration reader.

The odometry `calib.txt` (`afmap_core.calibration`), a raw drive's `calib_*.txt`
(`afmap_core.kitti_raw`) and `afmap depth`'s intrinsics file
(`afmap_core.image_folder`) are all lines `KEY: numbers`. `parse_calib_text`
turns such text into `{key: (float64 values, line number)}`; `matrix` and
`check_matrix` give one of them as a matrix of a shape, or a DataError naming the
file, the line and what was expected. Where the readers differ, the parser has an
option:

- `shape`: every line must hold a matrix of this shape (the odometry file's 3x4 lines),
  checked line by line as it is read;
- `skip_text`: a line whose values are not numbers is left out (a raw file's
  `calib_time: 09-Jan-2012 13:57:47`) instead of being an error;
- `keys`: only keys that match are read, the other lines are skipped unread;
- `bare_rows`: lines of numbers without a key are kept as rows (a plain 3x3 K);
- `comments` (`#` to the end of a line), `commas` (commas between numbers) and
  `finite` (NaN or infinity is an error as the line is read) for hand-written files.
"""
from __future__ import annotations

import math
import re
from pathlib import Path
from typing import NamedTuple

import numpy as np

from afmap_core.errors import DataError

Shape = tuple[int, int]
Entries = dict[str, tuple[np.ndarray, int]]


class CalibText(NamedTuple):
    """entries: {key: (float64 values, 1-based line number)}, the last line of a key winning;
    rows: (values, line number) of each line without a key, in order (with `bare_rows`)."""

    entries: Entries
    rows: list[tuple[np.ndarray, int]]


def _describe(shape: Shape) -> str:
    return f"a {shape[0]}x{shape[1]} matrix, row by row"


def parse_calib_text(text: str, path: str | Path, *, what: str = "calibration", shape: Shape | None = None,
                     skip_text: bool = False, keys: re.Pattern | None = None,
                     bare_rows: bool = False, comments: bool = False, commas: bool = False,
                     finite: bool = False) -> CalibText:
    """`KEY: numbers` lines of `text` (read from `path`, named in errors) -> CalibText.

    what: the file's kind in messages ("calibration", "intrinsics"). A line without a
    key is an error unless `bare_rows`; blank lines are skipped. See the module's
    docstring for the options.
    """
    expected = "numbers" if shape is None else f"{math.prod(shape)} numbers"
    entries: Entries = {}
    rows: list[tuple[np.ndarray, int]] = []
    for lineno, line in enumerate(text.splitlines(), start=1):
        body = line.split("#", 1)[0] if comments else line
        if not body.strip():
            continue
        key = None
        if ":" in body:
            key, body = body.split(":", 1)
            key = key.strip()
            if keys is not None and not keys.fullmatch(key):
                continue
        elif not bare_rows:
            raise DataError(f"{what} line does not parse: {line.strip()[:80]!r}; "
                            f"expected 'KEY: {expected}'", path, lineno)
        try:
            values = np.array([float(v) for v in (body.replace(",", " ") if commas else body)
                               .split()], dtype=np.float64)
        except ValueError:
            if skip_text and key is not None:
                continue
            name = "" if key is None else f" '{key}'"
            raise DataError(f"{what} line{name} holds a value that is not a number: "
                            f"{body.strip()[:80]!r}; expected {expected}", path, lineno) from None
        if shape is not None:
            check_matrix(values, key, shape, path, lineno, what=what)
        if finite and not np.all(np.isfinite(values)):
            name = "" if key is None else f" '{key}'"
            raise DataError(f"{what} line{name} holds NaN or infinite values: "
                            f"{body.strip()[:80]!r}; expected finite {expected}", path, lineno)
        if key is None:
            rows.append((values, lineno))
        else:
            entries[key] = (values, lineno)
    return CalibText(entries, rows)


def check_matrix(values: np.ndarray, key: str | None, shape: Shape | dict[Shape, str],
                 path: str | Path, lineno: int | None, *, what: str = "calibration") -> np.ndarray:
    """`values` of line `lineno` reshaped to `shape`, or a DataError naming the line.

    shape: one (rows, cols), or {shape: what it is} of the shapes the line may hold, the
    first of the size of `values` being taken. The values must be finite.
    """
    shapes = shape if isinstance(shape, dict) else {shape: _describe(shape)}
    line = f"{what} line" if key is None else f"{what} line '{key}'"
    match = next((s for s in shapes if math.prod(s) == values.size), None)
    if match is None:
        wanted = " or ".join(f"{math.prod(s)} ({d})" for s, d in shapes.items())
        raise DataError(f"{line} has {values.size} numbers; expected {wanted}", path, lineno)
    if not np.all(np.isfinite(values)):
        raise DataError(f"{line} holds NaN or infinite values; expected {values.size} finite "
                        "numbers", path, lineno)
    return values.reshape(match)


def matrix(entries: Entries, key: str, shape: Shape, path: str | Path, *,
           what: str = "calibration") -> np.ndarray:
    """The `key:` line of `entries` as a checked matrix of `shape`; a DataError naming the
    file when there is no such line, or its line when it is not one."""
    if key not in entries:
        raise DataError(f"{what} file has no '{key}:' line; expected {math.prod(shape)} numbers "
                        f"({_describe(shape)})", path)
    values, lineno = entries[key]
    return check_matrix(values, key, shape, path, lineno, what=what)
