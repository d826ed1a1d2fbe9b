"""`file:PATH`: a trajectory computed by another system, fitted to a sequence's frames.

The format comes from the file's first pose line (`trajectory.read_pose_file`, one
reader for the sniffer and every format):

- KITTI (12 numbers a line): one pose per frame of the sequence, else a DataError. A
  status file beside it (as `afmap poses` writes) gives the per-frame status.
- Indexed KITTI (13 numbers a line, kitti-odom-eval's result format: the frame number,
  then the 12): any increasing subset of the frames.
- TUM (`timestamp tx ty tz qx qy qz qw`): may hold only some frames (ORB-SLAM2's
  monocular output holds keyframes). Each pose is associated with the frame whose
  times.txt entry is nearest, within `max_time_offset_s`.

Where the file holds only some frames, the frames between two held poses are
interpolated at their own time (SLERP of the rotation, linear translation) and
flagged INTERPOLATED; frames before the first or after the last held pose hold the
nearest pose and are flagged LOST. The trajectory's `held` mask names the frames the
file holds: metrics score only those, as kitti-odom-eval does.

Metric or monocular: the `metric` option (`afmap poses --not-metric`), else the file's
`# metric: true|false` header line, else its status file's header, else metric.
"""
from __future__ import annotations

from typing import Iterator

import numpy as np

from afmap_core.errors import DataError
from afmap_core.kitti import KittiSequence
from configs.poses import FileSourceConfig
from slam_adapters.base import PoseEstimate, PoseSource, from_trajectory
from slam_adapters.rotations import interpolate_pose
from slam_adapters.trajectory import (PoseStatus, Trajectory, declared_metric, read_pose_file,
                                      read_status, status_path)


class TrajectoryFileSource(PoseSource):
    metric = True

    def __init__(self, cfg: FileSourceConfig):
        self.cfg = cfg
        self.name = f"file:{cfg.path}"
        self.metric = True if cfg.metric is None else cfg.metric
        self._info: dict = {}

    def check(self, seq: KittiSequence) -> None:
        self.load(seq)

    def load(self, seq: KittiSequence) -> Trajectory:
        """The file's trajectory with one pose per frame of `seq` (`held`: the file's frames)."""
        path = self.cfg.path
        pf = read_pose_file(path, self.cfg.orthonormalize)
        declared, said = declared_metric(pf)
        if self.cfg.metric is not None:
            self.metric, said = self.cfg.metric, "option"
        else:
            self.metric = True if declared is None else declared
            said = "default: the file does not say" if declared is None else said
        self._info = {"format": pf.format, "metric": f"{str(self.metric).lower()} ({said})"}
        if pf.format == "kitti":
            if len(pf.poses) != len(seq):
                raise DataError(f"KITTI trajectory has {len(pf.poses)} poses but sequence "
                                f"{seq.name} has {len(seq)} frames; a KITTI-format file needs "
                                "one pose per frame (use indexed KITTI, frame number first, or "
                                "TUM format with timestamps for some frames only)", path)
            spath = status_path(path)
            status = read_status(spath, len(seq)) if spath.is_file() else None
            traj = Trajectory(pf.poses, status, seq.times.copy(), self.name, self.metric)
        elif pf.format == "kitti-indexed":
            if pf.frames[-1] >= len(seq):
                k = int(np.argmax(pf.frames >= len(seq)))
                raise DataError(f"pose of frame {pf.frames[k]} but sequence {seq.name} has "
                                f"{len(seq)} frames (0..{len(seq) - 1}): is the file for this "
                                "sequence?", path, int(pf.lines[k]))
            traj = fill_frames(pf.frames, seq.times[pf.frames], pf.poses, seq.times, self.name,
                               self.metric)
        else:
            traj = associate(pf.times, pf.poses, seq.times, self.cfg.max_time_offset_s,
                             self.name, self.metric, path)
        self._info["held"] = f"{int(traj.held.sum()) if traj.held is not None else len(traj)}"
        traj.info = dict(self._info)
        return traj

    def estimate(self, seq: KittiSequence, progress: bool = True) -> Trajectory:
        """The file's trajectory (no progress bar: it is read, not computed)."""
        return self.load(seq)

    def info(self) -> dict:
        return dict(self._info)

    def _stream(self, seq: KittiSequence) -> Iterator[PoseEstimate]:
        yield from from_trajectory(self.load(seq))


def associate(stamps: np.ndarray, poses: np.ndarray, frame_times: np.ndarray,
              max_offset: float | None, source: str, metric: bool, path=None) -> Trajectory:
    """A per-frame trajectory from timestamped poses (M,) (M, 4, 4) and frame times (N,)."""
    frame_times = np.asarray(frame_times, dtype=np.float64)
    if max_offset is None:
        dt = np.diff(frame_times)
        max_offset = 0.5 * float(np.median(dt)) if dt.size else 0.05
    j = np.clip(np.searchsorted(frame_times, stamps), 1, max(len(frame_times) - 1, 1))
    if len(frame_times) == 1:
        nearest = np.zeros(len(stamps), dtype=np.int64)
    else:
        left_closer = np.abs(stamps - frame_times[j - 1]) <= np.abs(stamps - frame_times[j])
        nearest = np.where(left_closer, j - 1, j)
    offset = np.abs(stamps - frame_times[nearest])
    if np.any(offset > max_offset):
        k = int(np.argmax(offset > max_offset))
        raise DataError(f"pose {k + 1} has timestamp {stamps[k]:.6f} s, {offset[k]:.3f} s from "
                        f"the nearest frame time ({frame_times[nearest[k]]:.6f} s); expected "
                        f"within {max_offset:.3f} s: is the file for this sequence?", path)
    if len(np.unique(nearest)) != len(nearest):
        k = int(np.nonzero(np.diff(nearest) == 0)[0][0]) + 1
        raise DataError(f"poses {k} and {k + 1} both belong to frame {nearest[k]}; expected at "
                        "most one pose per frame", path)
    return fill_frames(nearest, stamps, poses, frame_times, source, metric)


def fill_frames(frames: np.ndarray, stamps: np.ndarray, poses: np.ndarray,
                frame_times: np.ndarray, source: str, metric: bool) -> Trajectory:
    """A per-frame trajectory from the poses (M, 4, 4) of frames (M,) increasing, taken at
    stamps (M,) seconds: the frames between them interpolated at frame_times, the frames
    outside them held (LOST); `held` marks `frames`."""
    n = len(frame_times)
    out = np.empty((n, 4, 4))
    status = np.full(n, PoseStatus.INTERPOLATED, dtype=np.int8)
    out[frames] = poses
    status[frames] = PoseStatus.TRACKED
    for k, (a, b) in enumerate(zip(frames[:-1], frames[1:])):
        ta, tb = stamps[k], stamps[k + 1]
        for i in range(a + 1, b):
            u = (frame_times[i] - ta) / (tb - ta)
            out[i] = interpolate_pose(out[a], out[b], float(np.clip(u, 0.0, 1.0)))
    out[: frames[0]] = out[frames[0]]
    status[: frames[0]] = PoseStatus.LOST
    out[frames[-1] + 1:] = out[frames[-1]]
    status[frames[-1] + 1:] = PoseStatus.LOST
    held = np.zeros(n, dtype=bool)
    held[frames] = True
    return Trajectory(out, status, np.asarray(frame_times, dtype=np.float64).copy(), source,
                      metric, held=held)
