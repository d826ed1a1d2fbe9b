"""`file:PATH`: a trajectory computed by another system, fitted to a sequence's frames.

- KITTI format: one pose per frame of the sequence, else a DataError. A status file
  beside it (as `afmap poses` writes) gives the per-frame status and, unless the
  `metric` option says otherwise, whether the trajectory is metric.
- TUM format (`timestamp tx ty tz qx qy qz qw`): may hold only some frames
  (ORB-SLAM2's monocular output holds keyframes). Each pose is associated with
  the frame whose times.txt entry is nearest, within `max_time_offset_s`; frames
  between two associated poses are interpolated at their own time (SLERP of the
  rotation, linear translation) and flagged INTERPOLATED; frames before the first
  or after the last pose hold the nearest pose and are flagged LOST.
"""
from __future__ import annotations

from typing import Iterator

import numpy as np

from configs.poses import FileSourceConfig
from pipeline.errors import DataError
from pipeline.kitti import KittiSequence
from slam_adapters.base import PoseEstimate, PoseSource, from_trajectory
from slam_adapters.rotations import interpolate_pose
from slam_adapters.trajectory import (PoseStatus, Trajectory, read_kitti, read_tum,
                                      sniff_format)


class TrajectoryFileSource(PoseSource):
    metric = True

    def __init__(self, cfg: FileSourceConfig):
        self.cfg = cfg
        self.name = f"file:{cfg.path}"
        self.metric = True if cfg.metric is None else cfg.metric

    def check(self, seq: KittiSequence) -> None:
        sniff_format(self.cfg.path)

    def load(self, seq: KittiSequence) -> Trajectory:
        """The file's trajectory with one pose per frame of `seq`."""
        path = self.cfg.path
        if sniff_format(path) == "kitti":
            traj = read_kitti(path, source=self.name, metric=self.cfg.metric)
            self.metric = traj.metric
            if len(traj) != len(seq):
                raise DataError(f"KITTI trajectory has {len(traj)} poses but sequence {seq.name} "
                                f"has {len(seq)} frames; a KITTI-format file needs one pose per "
                                "frame (use TUM format with timestamps for keyframes only)", path)
            traj.times = seq.times.copy()
            return traj
        times, poses = read_tum(path)
        return associate(times, poses, seq.times, self.cfg.max_time_offset_s, self.name,
                         self.metric, path)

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
    n = len(frame_times)
    out = np.empty((n, 4, 4))
    status = np.full(n, PoseStatus.INTERPOLATED, dtype=np.int8)
    out[nearest] = poses
    status[nearest] = PoseStatus.TRACKED
    for a, b in zip(nearest[:-1], nearest[1:]):
        ta, tb = stamps[np.searchsorted(nearest, a)], stamps[np.searchsorted(nearest, b)]
        for i in range(a + 1, b):
            u = (frame_times[i] - ta) / (tb - ta)
            out[i] = interpolate_pose(out[a], out[b], float(np.clip(u, 0.0, 1.0)))
    out[: nearest[0]] = out[nearest[0]]
    status[: nearest[0]] = PoseStatus.LOST
    out[nearest[-1] + 1:] = out[nearest[-1]]
    status[nearest[-1] + 1:] = PoseStatus.LOST
    return Trajectory(out, status, frame_times.copy(), source, metric)
