"""The one interface every pose source keeps.

A source streams one `PoseEstimate` per frame, in frame order, so that a mapping
run can use each pose as soon as it exists; `estimate` collects the stream into
a `Trajectory`. `check` raises a DataError naming what the sequence lacks
before any work starts (and `stream` calls it eagerly, not on first `next`).
"""
from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Iterator

import cv2
import numpy as np

from afmap_core.kitti import KittiSequence
from slam_adapters.trajectory import PoseStatus, Trajectory


@dataclass(frozen=True)
class PoseEstimate:
    """The pose of one frame. T_w_cam0: (4, 4) float64."""

    index: int
    time: float
    T_w_cam0: np.ndarray
    status: PoseStatus


class PoseSource(ABC):
    """A way of getting `T_w_cam0` for every frame of a sequence.

    name: the registry spec ('gt', 'orb-stereo', ...). metric: whether translations come
    out in metres (stereo, LiDAR, ground truth) rather than a monocular map's unit.
    """

    name: str = "abstract"
    metric: bool = True

    def check(self, seq: KittiSequence) -> None:
        """Raise a DataError naming what `seq` lacks for this source (nothing by default)."""

    def stream(self, seq: KittiSequence) -> Iterator[PoseEstimate]:
        """One PoseEstimate per frame of `seq`, in order. Checks `seq` before returning."""
        self.check(seq)
        return self._stream(seq)

    @abstractmethod
    def _stream(self, seq: KittiSequence) -> Iterator[PoseEstimate]:
        ...

    def estimate(self, seq: KittiSequence, progress: bool = True) -> Trajectory:
        """The whole trajectory of `seq`, with a progress bar if `progress`."""
        stream = self.stream(seq)
        if progress:
            from tqdm import tqdm
            stream = tqdm(stream, total=len(seq), desc=f"poses ({self.name})", unit="frame")
        poses = np.empty((len(seq), 4, 4))
        status = np.empty(len(seq), dtype=np.int8)
        n = 0
        for est in stream:
            poses[est.index] = est.T_w_cam0
            status[est.index] = est.status
            n += 1
        if n != len(seq):
            raise RuntimeError(f"pose source {self.name!r} gave {n} poses for {len(seq)} frames")
        return Trajectory(poses, status, seq.times.copy(), self.name, self.metric,
                          info=self.info())

    def info(self) -> dict:
        """What the source wants to report about its last run (counts, scale, ...)."""
        return {}


def from_trajectory(traj: Trajectory) -> Iterator[PoseEstimate]:
    """Stream a finished trajectory (for sources that need the whole sequence first)."""
    for i in range(len(traj)):
        yield PoseEstimate(i, float(traj.times[i]), traj.poses[i].copy(),
                           PoseStatus(int(traj.status[i])))


def grey_image(seq: KittiSequence, index: int, cam: int) -> np.ndarray:
    """(H, W) uint8 image of camera `cam` (colour cameras converted to grey)."""
    img = seq.image(index, cam)
    return img if img.ndim == 2 else cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)


def to_cam0(seq: KittiSequence, cam: int, T_c_first_c_i: np.ndarray) -> np.ndarray:
    """`T_w_cam0` of a frame from camera `cam`'s pose relative to its own first frame.

    The rig is rigid: `T_w_cam0 = T_cam0_cam @ T_camfirst_cam_i @ T_cam_cam0`.
    """
    if cam == 0:
        return T_c_first_c_i
    T_c_c0 = seq.calib.T_cam_cam0(cam)
    return np.linalg.inv(T_c_c0) @ T_c_first_c_i @ T_c_c0
