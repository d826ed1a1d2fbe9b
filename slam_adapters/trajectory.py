"""A camera trajectory: `T_w_cam0` per frame with a tracking status, and its file formats.

Formats:

- KITTI (`poses/NN.txt`): one line per frame, 12 numbers, the top 3x4 rows of
  `T_w_cam0`. No timestamps: frame i is line i.
- TUM (`timestamp tx ty tz qx qy qz qw`, '#' comments): position and Hamilton
  quaternion of `T_w_cam0`, one line per pose; may hold a subset of the frames
  (ORB-SLAM2's monocular output holds keyframes only).
- Status (`<stem>.status.txt` beside a KITTI file): one line per frame,
  `index STATUS` with STATUS one of the `PoseStatus` names, after '#' header lines
  naming the source and whether it is metric (so a re-read monocular trajectory
  is still scored with Sim(3)).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from enum import IntEnum
from pathlib import Path

import numpy as np

from pipeline import kitti_io
from pipeline.atomic import write_text
from pipeline.errors import DataError, PoseError
from slam_adapters.rotations import matrix_from_quat, quat_from_matrix


class PoseStatus(IntEnum):
    """How a frame's pose was obtained."""

    TRACKED = 0       # estimated from this frame's own measurements
    RECOVERED = 1     # the first tracked frame after a loss (the map was re-initialised)
    INTERPOLATED = 2  # between two estimated poses (SLERP + linear), no measurement of its own
    LOST = 3          # tracking failed: a prediction (constant velocity or hold), not a measurement


@dataclass
class Trajectory:
    """Poses of one sequence from one source.

    poses: (N, 4, 4) float64 `T_w_cam0` (the world is cam0 of frame 0 unless the source says
    otherwise). status: (N,) int8 `PoseStatus` values. times: (N,) float64 seconds.
    source: the pose source's name. metric: True where translations are in metres
    (stereo, LiDAR, ground truth); False for monocular scale.
    """

    poses: np.ndarray
    status: np.ndarray | None = None
    times: np.ndarray | None = None
    source: str = "unknown"
    metric: bool = True
    info: dict = field(default_factory=dict)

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
    for line in Path(path).read_text().splitlines():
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
    for lineno, line in enumerate(path.read_text().splitlines(), start=1):
        text = line.split("#", 1)[0].strip()
        if not text:
            continue
        parts = text.split()
        names = ", ".join(s.name for s in PoseStatus)
        if len(parts) != 2 or not parts[0].isdigit() or parts[1] not in PoseStatus.__members__:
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
               metric: bool | None = None) -> Trajectory:
    """A KITTI pose file as a Trajectory, with its status file if one lies beside it.

    source and metric default to what the status file's header says, else the file's name
    and True.
    """
    path = Path(path)
    poses = kitti_io.read_poses(path)
    spath = status_path(path)
    status = None
    if spath.is_file():
        status = read_status(spath, len(poses))
        head = read_status_header(spath)
        source = source or head.get("source")
        if metric is None and "metric" in head:
            metric = head["metric"] == "true"
    metric = True if metric is None else metric
    if times is not None and len(times) != len(poses):
        raise DataError(f"pose file has {len(poses)} poses but there are {len(times)} "
                        "timestamps; expected one pose per frame", path)
    return Trajectory(poses, status, times, source or f"file:{path}", metric)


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
    path = Path(path)
    if not path.is_file():
        raise DataError("trajectory file is missing; expected TUM lines "
                        "'timestamp tx ty tz qx qy qz qw'", path)
    times, rows = [], []
    for lineno, line in enumerate(path.read_text().splitlines(), start=1):
        text = line.strip()
        if not text or text.startswith("#"):
            continue
        parts = text.replace(",", " ").split()
        if len(parts) != 8:
            raise DataError(f"TUM line has {len(parts)} values; expected 8 "
                            "(timestamp tx ty tz qx qy qz qw)", path, lineno)
        try:
            values = [float(v) for v in parts]
        except ValueError:
            raise DataError(f"TUM line holds a value that is not a number: {text[:80]!r}",
                            path, lineno) from None
        if not np.all(np.isfinite(values)):
            raise DataError("TUM line holds NaN or infinite values", path, lineno)
        if np.linalg.norm(values[4:]) < 1e-9:
            raise DataError("TUM line has a zero quaternion; expected a unit quaternion "
                            "qx qy qz qw", path, lineno)
        if times and values[0] <= times[-1]:
            raise DataError(f"TUM timestamp {values[0]!r} does not increase (previous "
                            f"{times[-1]!r}); expected poses in time order", path, lineno)
        times.append(values[0])
        rows.append(values[1:])
    if not rows:
        raise DataError("trajectory file holds no poses", path)
    rows = np.asarray(rows)
    poses = np.tile(np.eye(4), (len(rows), 1, 1))
    poses[:, :3, :3] = matrix_from_quat(rows[:, 3:])
    poses[:, :3, 3] = rows[:, :3]
    return np.asarray(times), poses


def sniff_format(path: str | Path) -> str:
    """'kitti' (12 numbers a line) or 'tum' (8), from the first data line of `path`."""
    path = Path(path)
    if not path.is_file():
        raise DataError("trajectory file is missing; expected KITTI (12 numbers a line) or "
                        "TUM (timestamp tx ty tz qx qy qz qw) format", path)
    with path.open() as f:
        for lineno, line in enumerate(f, start=1):
            text = line.strip()
            if not text or text.startswith("#"):
                continue
            n = len(text.replace(",", " ").split())
            if n == 12:
                return "kitti"
            if n == 8:
                return "tum"
            raise DataError(f"trajectory line has {n} values; expected 12 (KITTI: the top 3x4 "
                            "rows of T_w_cam0) or 8 (TUM: timestamp tx ty tz qx qy qz qw)",
                            path, lineno)
    raise DataError("trajectory file holds no poses", path)
