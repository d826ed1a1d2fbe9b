"""Reading and writing the files of the KITTI odometry layout.

One function per file kind, used by the reader, the synthetic generator and the
tests alike, so that what we write is exactly what we read:

- poses (`poses/NN.txt`): one line per frame, 12 numbers, the top 3x4 rows of
  `T_w_cam0` (float64 on read).
- times (`times.txt`): one timestamp in seconds per line, strictly increasing.
- images (`image_0..3/NNNNNN.png`): grey (H, W) uint8 for cams 0/1, colour
  (H, W, 3) uint8 RGB for cams 2/3.
- scans (`velodyne/NNNNNN.bin`): N x 4 float32 (x, y, z, reflectance) in the
  velodyne frame.
- depth maps (side folders of the synthetic generator): 16-bit PNG of depth x 256,
  0 invalid (KITTI's depth convention); float32 metres in memory.

All writers are atomic.
"""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from afmap_core.atomic import atomic_path, write_text
from afmap_core.errors import DataError

# Keep OpenCV from spawning its own thread pool next to torch's.
cv2.setNumThreads(1)


def read_text(path: str | Path, what: str = "file") -> str:
    """The text of `path`; DataError (not UnicodeDecodeError) when it is not UTF-8 text."""
    path = Path(path)
    try:
        return path.read_bytes().decode("utf-8")
    except UnicodeDecodeError as exc:
        raise DataError(f"{what} is not text (byte {exc.start} is not UTF-8); expected a text "
                        "file", path) from None
    except IsADirectoryError:
        raise DataError(f"{what} is a folder; expected a text file", path) from None


#: How far from a rotation a pose file's R may be (|R^T R - I| and |det R - 1|, max entry).
ROTATION_TOL = 1e-3


def checked_rotations(R: np.ndarray, lines: np.ndarray, path: Path, orthonormalize: bool = False,
                      advice: str = "", on_projected=None) -> np.ndarray:
    """R (N, 3, 3) of a pose file whose pose n is on line lines[n] -> R, checked.

    A matrix that is not a rotation (|R^T R - I| or |det R - 1| above ROTATION_TOL) is a
    DataError naming its line (`advice` appended); with orthonormalize it is replaced by the
    nearest rotation (SVD) and on_projected(count, worst line, |R^T R - I|, det R) is called.
    A reflection (det R < 0) is refused either way: no rotation is near it. Every reader of
    poses (ground truth, trajectory files) keeps this one rule.
    """
    with np.errstate(over="ignore", invalid="ignore"):  # 1e300 entries: inf, a non-rotation
        dev = np.abs(np.swapaxes(R, 1, 2) @ R - np.eye(3)).max(axis=(1, 2))
        det = np.linalg.det(R)
    bad = ~((dev <= ROTATION_TOL) & (np.abs(det - 1.0) <= ROTATION_TOL))
    if not bad.any():
        return R
    flipped = bad & (det <= 0)
    if flipped.any() and (orthonormalize or flipped.argmax() <= bad.argmax()):
        k = int(np.argmax(flipped))
        raise DataError(f"pose rotation is a reflection (det R = {det[k]:.4f}); expected a "
                        f"rotation (det R = 1 within {ROTATION_TOL:g})", path, int(lines[k]))
    hopeless = bad & ~(np.isfinite(dev) & np.isfinite(det))  # no nearest rotation to find
    if not orthonormalize or hopeless.any():
        k = int(np.argmax(hopeless if hopeless.any() else bad))
        raise DataError(f"pose rotation is not a rotation: |R^T R - I| = {dev[k]:.3g}, det R "
                        f"= {det[k]:.4f}; expected both within {ROTATION_TOL:g} of a rotation's "
                        "(0 and 1)" + (f"; {advice}" if advice else ""), path, int(lines[k]))
    U, _, Vt = np.linalg.svd(R[bad])
    R = R.copy()
    R[bad] = U @ Vt
    k = int(np.argmax(np.where(bad, dev + np.abs(det - 1.0), -1.0)))
    if on_projected is not None:
        on_projected(int(bad.sum()), int(lines[k]), float(dev[k]), float(det[k]))
    return R


def read_poses(path: str | Path) -> np.ndarray:
    """(N, 4, 4) float64 `T_w_cam0` per line of a KITTI pose file (ground truth: rotations
    that are not rotations are refused, checked_rotations)."""
    path = Path(path)
    if not path.is_file():
        raise DataError("pose file is missing; expected one line of 12 numbers per frame", path)
    poses, lines = [], []
    for lineno, line in enumerate(read_text(path, "pose file").splitlines(), start=1):
        if not line.strip():
            continue
        parts = line.split()
        if len(parts) != 12:
            raise DataError(f"pose line has {len(parts)} values; expected 12 numbers "
                            "(the top 3x4 rows of T_w_cam0)", path, lineno)
        try:
            values = np.array([float(v) for v in parts], dtype=np.float64)
        except ValueError:
            raise DataError(f"pose line holds a value that is not a number: "
                            f"{line.strip()[:80]!r}", path, lineno) from None
        if not np.all(np.isfinite(values)):
            raise DataError("pose line holds NaN or infinite values", path, lineno)
        T = np.eye(4)
        T[:3] = values.reshape(3, 4)
        poses.append(T)
        lines.append(lineno)
    if not poses:
        raise DataError("pose file holds no poses", path)
    poses = np.stack(poses)
    checked_rotations(poses[:, :3, :3], np.array(lines), path, advice=(
        "a ground-truth file must hold rotations (to use this one anyway: --poses file:PATH "
        "--set poses.orthonormalize=true)"))
    return poses


def format_poses(poses: np.ndarray) -> str:
    """KITTI text of (N, 4, 4) poses; round-trips float64 exactly."""
    poses = np.asarray(poses, dtype=np.float64)
    return "".join(" ".join(repr(float(v)) for v in T[:3].ravel()) + "\n" for T in poses)


def write_poses(path: str | Path, poses: np.ndarray) -> None:
    write_text(path, format_poses(poses))


def read_times(path: str | Path) -> np.ndarray:
    """(N,) float64 timestamps in seconds, strictly increasing."""
    path = Path(path)
    if not path.is_file():
        raise DataError("times file is missing; expected times.txt with one timestamp "
                        "(seconds) per frame", path)
    times = []
    for lineno, line in enumerate(read_text(path, "times file").splitlines(), start=1):
        if not line.strip():
            continue
        try:
            t = float(line.strip())
        except ValueError:
            raise DataError(f"timestamp does not parse: {line.strip()[:80]!r}; expected one "
                            "number (seconds)", path, lineno) from None
        if not np.isfinite(t):
            raise DataError("timestamp is NaN or infinite", path, lineno)
        if times and t <= times[-1]:
            what = "repeats" if t == times[-1] else "is earlier than"
            raise DataError(f"timestamp {t!r} {what} the previous one ({times[-1]!r}); "
                            "expected strictly increasing times, one per frame", path, lineno)
        times.append(t)
    if not times:
        raise DataError("times file is empty; expected one timestamp per frame", path)
    return np.asarray(times, dtype=np.float64)


def write_times(path: str | Path, times: np.ndarray) -> None:
    write_text(path, "".join(f"{float(t):.6e}\n" for t in times))


def read_image(path: str | Path, colour: bool) -> np.ndarray:
    """(H, W) uint8 grey or (H, W, 3) uint8 RGB."""
    path = Path(path)
    if not path.is_file():
        raise DataError("image file is missing", path)
    img = cv2.imread(str(path), cv2.IMREAD_COLOR if colour else cv2.IMREAD_GRAYSCALE)
    if img is None:
        raise DataError("image cannot be read; expected a PNG file", path)
    if colour:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    return img


PNG_END = b"\x00\x00\x00\x00IEND\xaeB`\x82"


def image_is_truncated(path: str | Path) -> bool:
    """Whether a PNG lacks its end chunk or a JPEG its end marker (a copy cut short): read
    from the file's last bytes only, so a whole sequence is checked in a moment."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in (".png", ".jpg", ".jpeg"):
        return False
    try:
        with open(path, "rb") as f:
            f.seek(0, 2)
            size = f.tell()
            f.seek(max(0, size - 64))
            tail = f.read()
    except OSError:
        return False  # the reader says what is wrong with it
    if suffix == ".png":
        return not tail.endswith(PNG_END)
    return b"\xff\xd9" not in tail


def png_size(path: str | Path) -> tuple[int, int] | None:
    """(width, height) from a PNG file's header; None when it is not a readable PNG."""
    try:
        with open(path, "rb") as f:
            head = f.read(24)
    except OSError:
        return None
    if len(head) < 24 or head[:8] != b"\x89PNG\r\n\x1a\n" or head[12:16] != b"IHDR":
        return None
    return int.from_bytes(head[16:20], "big"), int.from_bytes(head[20:24], "big")


def write_image(path: str | Path, image: np.ndarray) -> None:
    """Write (H, W) uint8 grey or (H, W, 3) uint8 RGB as PNG."""
    image = np.asarray(image)
    if image.dtype != np.uint8:
        raise ValueError(f"images are uint8 on disk; got {image.dtype}")
    if image.ndim == 3:
        image = cv2.cvtColor(image, cv2.COLOR_RGB2BGR)
    with atomic_path(path) as tmp:
        if not cv2.imwrite(str(tmp), image):
            raise DataError("image could not be written", path)


def read_scan(path: str | Path) -> np.ndarray:
    """(N, 4) float32 (x, y, z, reflectance) in the velodyne frame."""
    path = Path(path)
    if not path.is_file():
        raise DataError("velodyne scan is missing", path)
    size = path.stat().st_size
    if size % 16:
        raise DataError(f"velodyne scan is {size} bytes, not a multiple of 16; expected N points "
                        "of 4 float32 (x, y, z, reflectance): the file is truncated", path)
    scan = np.fromfile(path, dtype=np.float32).reshape(-1, 4)
    if not np.all(np.isfinite(scan)):
        raise DataError("velodyne scan holds NaN or infinite values", path)
    return scan


def write_scan(path: str | Path, scan: np.ndarray) -> None:
    scan = np.ascontiguousarray(scan, dtype=np.float32)
    if scan.ndim != 2 or scan.shape[1] != 4:
        raise ValueError(f"a scan is (N, 4) float32; got shape {scan.shape}")
    with atomic_path(path) as tmp:
        scan.tofile(tmp)


def read_depth_png(path: str | Path) -> np.ndarray:
    """(H, W) float32 metres from a 16-bit PNG of depth x 256; 0 is invalid."""
    path = Path(path)
    if not path.is_file():
        raise DataError("depth map is missing", path)
    raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if raw is None or raw.dtype != np.uint16 or raw.ndim != 2:
        raise DataError("depth map cannot be read; expected a one-channel 16-bit PNG of "
                        "depth x 256", path)
    return raw.astype(np.float32) / 256.0


def depth_png_values(depth: np.ndarray) -> np.ndarray:
    """(H, W) uint16 of float metres as a KITTI depth PNG stores them (x 256, 0 invalid)."""
    depth = np.asarray(depth, dtype=np.float64)
    d = np.where(np.isfinite(depth) & (depth > 0), depth, 0.0)
    return np.clip(np.round(d * 256.0), 0, 65535).astype(np.uint16)


def as_stored_depth(depth: np.ndarray) -> np.ndarray:
    """(H, W) float32 metres exactly as `read_depth_png` reads back `write_depth_png(depth)`."""
    return depth_png_values(depth).astype(np.float32) / 256.0


def write_depth_png(path: str | Path, depth: np.ndarray) -> None:
    """Write (H, W) float metres as 16-bit PNG of depth x 256 (0 invalid, max 255.99 m)."""
    raw = depth_png_values(depth)
    with atomic_path(path) as tmp:
        if not cv2.imwrite(str(tmp), raw):
            raise DataError("depth map could not be written", path)


def read_mask_png(path: str | Path) -> np.ndarray:
    """(H, W) bool from an 8-bit PNG (non-zero is True)."""
    path = Path(path)
    raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if raw is None or raw.ndim != 2:
        raise DataError("mask cannot be read; expected a one-channel 8-bit PNG", path)
    return raw > 0


def write_mask_png(path: str | Path, mask: np.ndarray) -> None:
    raw = np.where(np.asarray(mask, dtype=bool), 255, 0).astype(np.uint8)
    with atomic_path(path) as tmp:
        if not cv2.imwrite(str(tmp), raw):
            raise DataError("mask could not be written", path)
