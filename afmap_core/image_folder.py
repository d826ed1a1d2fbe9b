"""An image folder with one intrinsics file: the inputs of `afmap depth --images`.

- `read_intrinsics(path, camera)`: the (3, 3) float64 pinhole K, in pixels of the
  images as stored, from a plain 3x3 matrix or a KITTI `KEY: numbers` line (the
  lines parsed by `afmap_core.calib_text`);
- `list_images(folder)`: the folder's images (`IMAGE_SUFFIXES`), sorted by name;
- `read_image_size(path)`: an image file's (width, height) in pixels, read from its
  header where it is a PNG.

Each is a DataError naming the file (and line) on input it cannot use.
"""
from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from afmap_core import kitti_io
from afmap_core.calib_text import check_matrix, parse_calib_text
from afmap_core.errors import DataError

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")

_MATRIX_KEY = re.compile(r"(P|K|P_rect|K_rect)(_?\d+)?")


def read_intrinsics(path: str | Path, camera: int | None = None) -> np.ndarray:
    """(3, 3) float64 K from an intrinsics file.

    Accepted: a 3x3 matrix (three lines of three numbers, or one line of nine),
    or KITTI lines `KEY: numbers` (`P2: 12 numbers`, `P_rect_02: ...`, `K_02: 9
    numbers`, `K: 9 numbers`). With several projection lines, `camera` picks
    P{camera} / P_rect_0{camera}; with one, it is used. Anything that is not a
    finite number, or a K that is not [[fx, s, cx], [0, fy, cy], [0, 0, 1]] with
    fx, fy > 0, is a DataError naming the file and line.
    """
    path = Path(path)
    if not path.is_file():
        raise DataError("intrinsics file is missing; expected a 3x3 K or a KITTI 'P2: ...' line",
                        path)
    # KITTI calib files carry other keys (calib_time, S_02, R_02, ...): only matrices are read.
    keyed, rows = parse_calib_text(path.read_text(), path, what="intrinsics", keys=_MATRIX_KEY,
                                   bare_rows=True, comments=True, commas=True, finite=True)
    if keyed:
        K, lineno = _pick_keyed(keyed, camera, path)
    elif len(rows) == 1 and rows[0][0].size == 9:
        K, lineno = rows[0][0].reshape(3, 3), rows[0][1]
    elif len(rows) == 3 and all(r.size == 3 for r, _ in rows):
        K, lineno = np.stack([r for r, _ in rows]), rows[0][1]
    else:
        raise DataError("intrinsics do not parse; expected a 3x3 K (three lines of three "
                        "numbers, or nine numbers) or a KITTI line 'P2: 12 numbers'", path)
    if not (K[0, 0] > 0 and K[1, 1] > 0 and abs(K[1, 0]) < 1e-9 and np.allclose(K[2], [0, 0, 1])):
        raise DataError(f"intrinsics are not a camera matrix: {K.round(4).tolist()}; expected "
                        "[[fx, s, cx], [0, fy, cy], [0, 0, 1]] with fx, fy > 0", path, lineno)
    return K


def _pick_keyed(keyed: dict, camera: int | None, path: Path) -> tuple[np.ndarray, int]:
    if len(keyed) == 1:
        key = next(iter(keyed))
    else:
        want = [f"P{camera}", f"P_rect_0{camera}", f"K_0{camera}", f"K{camera}"] \
            if camera is not None else []
        key = next((k for k in want if k in keyed), None)
        if key is None:
            raise DataError(f"intrinsics file has several matrices ({', '.join(keyed)}); pick "
                            f"one with --camera N (P{{N}} / P_rect_0{{N}})", path)
    values, lineno = keyed[key]
    M = check_matrix(values, key, {(3, 4): "a KITTI 3x4 P", (3, 3): "a 3x3 K"}, path, lineno,
                     what="intrinsics")
    return M[:, :3].copy(), lineno


def list_images(folder: str | Path) -> list[Path]:
    """The images (.png, .jpg) of `folder`, sorted by name; DataError when there are none."""
    folder = Path(folder)
    if not folder.is_dir():
        raise DataError("image folder is missing", folder)
    paths = sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
    if not paths:
        raise DataError(f"image folder has no {', '.join(IMAGE_SUFFIXES)} files", folder)
    return paths


def read_image_size(path: Path) -> tuple[int, int]:
    """(width, height) of an image file; DataError when it is not a readable PNG or JPEG."""
    wh = kitti_io.png_size(path) if path.suffix.lower() == ".png" else None
    if wh is None:
        from PIL import Image, UnidentifiedImageError

        try:
            with Image.open(path) as im:
                wh = im.size
        except (OSError, UnidentifiedImageError):
            raise DataError("image cannot be read; expected a PNG or JPEG file", path) from None
    return tuple(int(v) for v in wh)
