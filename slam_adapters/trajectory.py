"""A camera trajectory: `T_w_cam0` per frame with a tracking status, and its file formats.

Formats:

- KITTI (`poses/NN.txt`): one line per frame, 12 numbers, the top 3x4 rows of
  `T_w_cam0`. No timestamps: frame i is line i.
- Indexed KITTI (kitti-odom-eval's result format): 13 numbers a line, the frame
  number then the 12; may hold only some frames, in increasing frame order.
- In trajectory files (not status files) values may be separated by commas as
  well as spaces, and '#' lines are comments; '# key: value' lines before the
  first pose are the header (`# metric: false` declares a monocular trajectory).
  One reader (`read_pose_file`) serves the format sniffer and every format, so
  what the sniffer accepts the reader reads.
- Rotations must be rotations: |R^T R - I| (largest entry) and |det R - 1| at
  most `ROTATION_TOL`, else a DataError naming the line (or, asked to, the nearest
  rotation with a `PoseFileWarning`).
- TUM (`timestamp tx ty tz qx qy qz qw`, '#' comments): position and Hamilton
  quaternion of `T_w_cam0`, one line per pose; may hold a subset of the frames
  (ORB-SLAM2's monocular output holds keyframes only).
- Status (`<stem>.status.txt` beside a KITTI file): one line per frame,
  `index STATUS` with STATUS one of the `PoseStatus` names, after '#' header lines
  naming the source and whether it is metric (so a re-read monocular trajectory
  is still scored with Sim(3)).
"""
from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from enum import IntEnum
from pathlib import Path

import numpy as np

from afmap_core import kitti_io
from afmap_core.atomic import write_text
from afmap_core.errors import DataError, PoseError
from slam_adapters.rotations import matrix_from_quat, quat_from_matrix


class PoseStatus(IntEnum):
    """How a frame's pose was obtained."""

    TRACKED = 0       # estimated from this frame's own measurements
    RECOVERED = 1     # the first tracked frame after a loss (the map was re-initialised)
    INTERPOLATED = 2  # between two estimated poses (SLERP + linear), no measurement of its own
    LOST = 3          # tracking failed: a prediction (constant velocity or hold), not a measurement

    @property
    def label(self) -> str:
        """The name runs write for it (metrics.json, the recording): "tracked", "lost", ..."""
        return self.name.lower()

    @classmethod
    def of(cls, status) -> "PoseStatus":
        """The PoseStatus of a PoseStatus, its value (0..3) or its name in any case
        ("LOST", "lost"); ValueError naming the value otherwise."""
        if isinstance(status, cls):
            return status
        if isinstance(status, (int, np.integer)) and not isinstance(status, bool):
            if int(status) in cls._value2member_map_:
                return cls(int(status))
        elif isinstance(status, str) and status.strip().upper() in cls.__members__:
            return cls[status.strip().upper()]
        names = ", ".join(f"{int(s)} {s.name}" for s in cls)
        raise ValueError(f"pose status {status!r} is none of {names}")


@dataclass
class Trajectory:
    """Poses of one sequence from one source.

    poses: (N, 4, 4) float64 `T_w_cam0` (the world is cam0 of frame 0 unless the source says
    otherwise). status: (N,) int8 `PoseStatus` values. times: (N,) float64 seconds.
    source: the pose source's name. metric: True where translations are in metres
    (stereo, LiDAR, ground truth); False for monocular scale. held: (N,) bool, the frames
    whose pose the source's file holds (the others are interpolated or held to fill the
    sequence); None: every frame. Metrics score only held frames.
    """

    poses: np.ndarray
    status: np.ndarray | None = None
    times: np.ndarray | None = None
    source: str = "unknown"
    metric: bool = True
    info: dict = field(default_factory=dict)
    held: np.ndarray | None = None

    def __post_init__(self) -> None:
        self.poses = np.asarray(self.poses, dtype=np.float64)
        if self.poses.ndim != 3 or self.poses.shape[1:] != (4, 4):
            raise PoseError(f"a trajectory holds (N, 4, 4) poses; got shape {self.poses.shape}")
        n = len(self.poses)
        if not np.all(np.isfinite(self.poses)):
            bad = int(np.nonzero(~np.isfinite(self.poses).all(axis=(1, 2)))[0][0])
            raise PoseError(f"pose of frame {bad} of source {self.source!r} holds NaN or "
                            "infinite values")
        if self.status is None:
            self.status = np.full(n, PoseStatus.TRACKED, dtype=np.int8)
        self.status = np.asarray(self.status, dtype=np.int8)
        if self.status.shape != (n,):
            raise PoseError(f"{len(self.status)} status values for {n} poses")
        if self.times is None:
            self.times = np.arange(n, dtype=np.float64) * 0.1
        self.times = np.asarray(self.times, dtype=np.float64)
        if self.times.shape != (n,):
            raise PoseError(f"{len(self.times)} timestamps for {n} poses")
        if self.held is not None:
            self.held = np.asarray(self.held, dtype=bool)
            if self.held.shape != (n,) or not self.held.any():
                raise PoseError(f"held frames: expected (N,) bool with N = {n} and at least one "
                                f"True; got shape {self.held.shape}")

    def __len__(self) -> int:
        return len(self.poses)

    @property
    def positions(self) -> np.ndarray:
        """(N, 3) camera centres in the world frame."""
        return self.poses[:, :3, 3]

    @property
    def path_length(self) -> float:
        """Metres (or map units) travelled along the positions."""
        return float(np.linalg.norm(np.diff(self.positions, axis=0), axis=1).sum())

    def count(self, status: PoseStatus) -> int:
        return int(np.count_nonzero(self.status == status))

    def status_counts(self) -> dict[str, int]:
        return {s.name: self.count(s) for s in PoseStatus}

    # ------------------------------------------------------------------ files
    def write_kitti(self, path: str | Path, with_status: bool = True) -> None:
        """Write KITTI format; with_status also writes `status_path(path)`."""
        kitti_io.write_poses(path, self.poses)
        if with_status:
            write_status(status_path(path), self.status, self.source, self.metric)

    def write_tum(self, path: str | Path) -> None:
        write_text(path, format_tum(self.times, self.poses))


def status_path(path: str | Path) -> Path:
    """`poses.txt` -> `poses.status.txt`."""
    path = Path(path)
    return path.with_name(path.stem + ".status.txt")


def write_status(path: str | Path, status: np.ndarray, source: str | None = None,
                 metric: bool | None = None) -> None:
    head = "# frame status (TRACKED, RECOVERED, INTERPOLATED, LOST)\n"
    if source is not None:
        head += f"# source: {source}\n"
    if metric is not None:
        head += f"# metric: {'true' if metric else 'false'}\n"
    lines = [f"{i} {PoseStatus(int(s)).name}\n" for i, s in enumerate(status)]
    write_text(path, head + "".join(lines))


def read_status_header(path: str | Path) -> dict[str, str]:
    """The '# key: value' header lines of a status file ({} if none)."""
    out = {}
    for line in kitti_io.read_text(path, "status file").splitlines():
        if not line.startswith("#"):
            break
        key, sep, value = line[1:].partition(":")
        if sep and key.strip() in ("source", "metric"):
            out[key.strip()] = value.strip()
    return out


def read_status(path: str | Path, n: int | None = None) -> np.ndarray:
    """(N,) int8 `PoseStatus` values from a status file; n: the expected frame count."""
    path = Path(path)
    if not path.is_file():
        raise DataError("status file is missing; expected one 'index STATUS' line per frame", path)
    out = []
    for lineno, line in enumerate(kitti_io.read_text(path, "status file").splitlines(), start=1):
        text = line.split("#", 1)[0].strip()
        if not text:
            continue
        parts = text.split()
        names = ", ".join(s.name for s in PoseStatus)
        if (len(parts) != 2 or not (parts[0].isascii() and parts[0].isdigit())
                or parts[1] not in PoseStatus.__members__):
            raise DataError(f"status line does not parse: {text[:80]!r}; expected 'index STATUS' "
                            f"with STATUS one of {names}", path, lineno)
        if int(parts[0]) != len(out):
            raise DataError(f"status line is for frame {parts[0]}; expected frame {len(out)} "
                            "(one line per frame, in order)", path, lineno)
        out.append(PoseStatus[parts[1]])
    if n is not None and len(out) != n:
        raise DataError(f"status file has {len(out)} lines but there are {n} poses", path)
    return np.asarray(out, dtype=np.int8)


def read_kitti(path: str | Path, times: np.ndarray | None = None, source: str | None = None,
               metric: bool | None = None, orthonormalize: bool = False) -> Trajectory:
    """A KITTI pose file (one pose per frame) as a Trajectory, with its status file if one
    lies beside it.

    source and metric default to what the file's '#' header says, else the status file's
    header, else the file's name and True. orthonormalize: see `read_pose_file`.
    """
    path = Path(path)
    pf = read_pose_file(path, orthonormalize)
    if pf.format != "kitti":
        raise DataError(f"trajectory is in {FORMAT_NAMES[pf.format]} format; expected "
                        f"{FORMAT_NAMES['kitti']}, one line per frame", path, int(pf.lines[0]))
    if times is not None and len(times) != len(pf.poses):
        raise DataError(f"pose file has {len(pf.poses)} poses but there are {len(times)} "
                        "timestamps; expected one pose per frame", path)
    status = None
    spath = status_path(path)
    if spath.is_file():
        status = read_status(spath, len(pf.poses))
    if metric is None:
        metric = declared_metric(pf)[0]
    head = read_status_header(spath) if spath.is_file() else {}
    source = source or pf.header.get("source", (None, 0))[0] or head.get("source")
    return Trajectory(pf.poses, status, times, source or f"file:{path}",
                      True if metric is None else metric)


def format_tum(times: np.ndarray, poses: np.ndarray) -> str:
    q = quat_from_matrix(np.asarray(poses)[:, :3, :3])
    lines = []
    for t, T, qq in zip(times, poses, q):
        values = [float(t), *T[:3, 3], *qq]
        lines.append(" ".join(repr(float(v)) for v in values) + "\n")
    return "# timestamp tx ty tz qx qy qz qw\n" + "".join(lines)


def read_tum(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """((M,) float64 timestamps, (M, 4, 4) float64 `T_w_cam0`) of a TUM trajectory file.

    Timestamps must increase strictly; quaternions must be non-zero.
    """
    pf = read_pose_file(path)
    if pf.format != "tum":
        raise DataError(f"trajectory is in {FORMAT_NAMES[pf.format]} format; expected "
                        f"{FORMAT_NAMES['tum']}", path, int(pf.lines[0]))
    return pf.times, pf.poses


# ------------------------------------------------------------------ one reader, every format
#: values per line -> format of a trajectory file.
FORMATS = {12: "kitti", 13: "kitti-indexed", 8: "tum"}
FORMAT_NAMES = {
    "kitti": "KITTI (12 numbers a line: the top 3x4 rows of T_w_cam0)",
    "kitti-indexed": "indexed KITTI (13 numbers a line: the frame number, then the 12 of KITTI)",
    "tum": "TUM (8 numbers a line: timestamp tx ty tz qx qy qz qw)",
}
#: Largest |R^T R - I| entry and |det R - 1| of a rotation read from a file. KITTI's own
#: files (6-7 significant digits) stay below 1e-6, a file printed with 4 decimals below
#: 1e-4; a rotation scaled by 1.001 or skewed by 0.06 deg is past it.
ROTATION_TOL = kitti_io.ROTATION_TOL


class PoseFileWarning(UserWarning):
    """A trajectory file was read with a repair (rotations projected onto rotations)."""


@dataclass
class PoseFile:
    """What a trajectory file holds, as read.

    format: a value of FORMATS. poses: (M, 4, 4) float64 `T_w_cam0`. lines: (M,) the line
    number of each pose. frames: (M,) int64 frame numbers (indexed KITTI), else None.
    times: (M,) float64 seconds (TUM), else None. header: key -> (value, line) of the
    '# key: value' lines before the first pose.
    """

    path: Path
    format: str
    poses: np.ndarray
    lines: np.ndarray
    frames: np.ndarray | None = None
    times: np.ndarray | None = None
    header: dict = field(default_factory=dict)


def _pose_lines(path: Path) -> tuple[dict, list[tuple[int, str, list[str]]]]:
    """(header, [(line number, text, values)]) of a trajectory file.

    Blank lines and lines starting with '#' are skipped; '# key: value' lines before the
    first pose are the header. Values are separated by spaces, tabs or commas.
    """
    if not path.is_file():
        raise DataError("trajectory file is missing; expected "
                        f"{', '.join(FORMAT_NAMES.values())} format", path)
    header, rows = {}, []
    for lineno, line in enumerate(kitti_io.read_text(path, "trajectory file").splitlines(),
                                  start=1):
        text = line.strip()
        if not text:
            continue
        if text.startswith("#"):
            key, sep, value = text[1:].partition(":")
            if sep and not rows:
                header[key.strip().lower()] = (value.strip(), lineno)
            continue
        rows.append((lineno, text, text.replace(",", " ").split()))
    if not rows:
        raise DataError("trajectory file holds no poses", path)
    return header, rows


def _format_of(n: int, path: Path, lineno: int) -> str:
    if n not in FORMATS:
        raise DataError(f"trajectory line has {n} values; expected 12 (KITTI: the top 3x4 rows "
                        "of T_w_cam0), 13 (indexed KITTI: the frame number, then the 12) or 8 "
                        "(TUM: timestamp tx ty tz qx qy qz qw)", path, lineno)
    return FORMATS[n]


def sniff_format(path: str | Path) -> str:
    """'kitti', 'kitti-indexed' or 'tum': the format of the first pose line of `path`.

    The lines `read_pose_file` reads, split the way it splits them: a file this accepts
    fails there only on a later line, and that line is named.
    """
    path = Path(path)
    _header, rows = _pose_lines(path)
    lineno, _text, values = rows[0]
    return _format_of(len(values), path, lineno)


def read_pose_file(path: str | Path, orthonormalize: bool = False) -> PoseFile:
    """Every pose of a KITTI, indexed KITTI or TUM trajectory file (format from its first
    pose line; every line must have as many values).

    A rotation that is not one (|R^T R - I| or |det R - 1| above ROTATION_TOL) is a
    DataError naming its line; with orthonormalize it is replaced by the nearest rotation
    (SVD) and one PoseFileWarning says how many were and where the worst was. A reflection
    (det R < 0) is refused either way: no rotation is near it.
    """
    path = Path(path)
    header, rows = _pose_lines(path)
    fmt = _format_of(len(rows[0][2]), path, rows[0][0])
    n = len(rows[0][2])
    what = "TUM line" if fmt == "tum" else "pose line"
    values = np.empty((len(rows), n))
    for i, (lineno, text, parts) in enumerate(rows):
        if len(parts) != n:
            raise DataError(f"{what} has {len(parts)} values; expected {n}: the "
                            f"{FORMAT_NAMES[fmt]} format of the first pose line (line "
                            f"{rows[0][0]})", path, lineno)
        try:
            values[i] = [float(v) for v in parts]
        except ValueError:
            raise DataError(f"{what} holds a value that is not a number: {text[:80]!r}",
                            path, lineno) from None
        if not np.all(np.isfinite(values[i])):
            raise DataError(f"{what} holds NaN or infinite values", path, lineno)
    lines = np.array([r[0] for r in rows])
    out = PoseFile(path, fmt, np.tile(np.eye(4), (len(rows), 1, 1)), lines, header=header)
    if fmt == "tum":
        _check_tum(values, lines, path)
        out.times = values[:, 0].copy()
        out.poses[:, :3, :3] = matrix_from_quat(values[:, 4:])
        out.poses[:, :3, 3] = values[:, 1:4]
        return out
    if fmt == "kitti-indexed":
        out.frames = _frame_numbers(values[:, 0], lines, rows, path)
        values = values[:, 1:]
    out.poses[:, :3] = values.reshape(-1, 3, 4)
    out.poses[:, :3, :3] = _checked_rotations(out.poses[:, :3, :3], lines, path, orthonormalize)
    return out


def _check_tum(values: np.ndarray, lines: np.ndarray, path: Path) -> None:
    with np.errstate(over="ignore"):
        zero = np.linalg.norm(values[:, 4:], axis=1) < 1e-9
    if zero.any():
        raise DataError("TUM line has a zero quaternion; expected a unit quaternion "
                        "qx qy qz qw", path, int(lines[np.argmax(zero)]))
    back = np.nonzero(np.diff(values[:, 0]) <= 0)[0]
    if back.size:
        k = int(back[0]) + 1
        raise DataError(f"TUM timestamp {float(values[k, 0])!r} does not increase (previous "
                        f"{float(values[k - 1, 0])!r}); expected poses in time order", path,
                        int(lines[k]))


def _frame_numbers(first: np.ndarray, lines: np.ndarray, rows, path: Path) -> np.ndarray:
    bad = (first < 0) | (first != np.round(first))
    if bad.any():
        k = int(np.argmax(bad))
        raise DataError(f"frame number {rows[k][2][0]!r} is not a whole number >= 0; expected "
                        "indexed KITTI lines 'FRAME r11 r12 r13 tx ... r33 tz'", path,
                        int(lines[k]))
    frames = first.astype(np.int64)
    back = np.nonzero(np.diff(frames) <= 0)[0]
    if back.size:
        k = int(back[0]) + 1
        raise DataError(f"frame number {frames[k]} does not follow frame {frames[k - 1]}; "
                        "expected increasing frame numbers, one line per frame", path,
                        int(lines[k]))
    return frames


def _checked_rotations(R: np.ndarray, lines: np.ndarray, path: Path,
                       orthonormalize: bool) -> np.ndarray:
    """kitti_io.checked_rotations, the one rule, with the file: source's advice and its
    PoseFileWarning when rotations were projected."""
    def warn(count: int, line: int, dev: float, det: float) -> None:
        warnings.warn(f"{path}: {count} pose rotation(s) are not rotations (worst at line "
                      f"{line}: |R^T R - I| = {dev:.3g}, det R = {det:.4f}); "
                      "projected onto the nearest rotation", PoseFileWarning, stacklevel=4)

    return kitti_io.checked_rotations(
        R, lines, path, orthonormalize, on_projected=warn,
        advice="the file: option orthonormalize (afmap poses --orthonormalize) projects it "
               "onto the nearest rotation")


def declared_metric(pf: PoseFile) -> tuple[bool | None, str]:
    """(metric or None, where that was said) from the file's '# metric:' header line, else
    the header of its status file (`status_path`), else (None, 'undeclared')."""
    if "metric" in pf.header:
        value, lineno = pf.header["metric"]
        if value.lower() not in ("true", "false"):
            raise DataError(f"header '# metric: {value}'; expected '# metric: true' (metres) "
                            "or '# metric: false' (monocular)", pf.path, lineno)
        return value.lower() == "true", f"header line {lineno}"
    spath = status_path(pf.path)
    if spath.is_file():
        head = read_status_header(spath)
        if "metric" in head:
            return head["metric"] == "true", f"{spath.name} header"
    return None, "undeclared"
