"""Writers for the KITTI odometry layout (the reader's inverse).

`SequenceWriter` writes one sequence folder frame by frame: the synthetic
generator and the tests use it, so what they make is a real KITTI-layout folder
that `KittiSequence` reads with no special case.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from afmap_core import kitti_io
from afmap_core.atomic import write_text
from afmap_core.calibration import Calibration, format_calib
from afmap_core.kitti import frame_name


class SequenceWriter:
    """Write `<root>/sequences/<name>/...` and `<root>/poses/<name>.txt`.

    Images, scans and side outputs are written as they come; times and poses
    are collected and written by `close()` (poses only if any were given).
    """

    def __init__(self, root: str | Path, name: str, calib: Calibration):
        self.root = Path(root)
        self.name = name
        self.path = self.root / "sequences" / name
        self.path.mkdir(parents=True, exist_ok=True)
        self.calib = calib
        write_text(self.path / "calib.txt", format_calib(calib))
        self._times: list[float] = []
        self._poses: list[np.ndarray] = []

    def add_frame(self, time: float, images: dict[int, np.ndarray] | None = None,
                  scan: np.ndarray | None = None, pose: np.ndarray | None = None,
                  dense_depth: dict[int, np.ndarray] | None = None,
                  dynamic_mask: dict[int, np.ndarray] | None = None) -> int:
        """Write one frame; returns its index."""
        index = len(self._times)
        name = frame_name(index)
        for cam, img in (images or {}).items():
            kitti_io.write_image(self.path / f"image_{cam}" / f"{name}.png", img)
        if scan is not None:
            kitti_io.write_scan(self.path / "velodyne" / f"{name}.bin", scan)
        for cam, depth in (dense_depth or {}).items():
            kitti_io.write_depth_png(self.path / f"depth_{cam}" / f"{name}.png", depth)
        for cam, mask in (dynamic_mask or {}).items():
            kitti_io.write_mask_png(self.path / f"dynamic_{cam}" / f"{name}.png", mask)
        self._times.append(float(time))
        if pose is not None:
            self._poses.append(np.asarray(pose, dtype=np.float64))
        return index

    def close(self) -> None:
        kitti_io.write_times(self.path / "times.txt", np.asarray(self._times))
        if self._poses:
            if len(self._poses) != len(self._times):
                raise ValueError(f"{len(self._poses)} poses for {len(self._times)} frames")
            kitti_io.write_poses(self.root / "poses" / f"{self.name}.txt", np.stack(self._poses))

    def __enter__(self) -> "SequenceWriter":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
