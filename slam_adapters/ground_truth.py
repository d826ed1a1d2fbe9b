"""`gt`: the sequence's own ground-truth poses (`<root>/poses/NN.txt`, or a raw drive's OXTS)."""
from __future__ import annotations

from typing import Iterator

from afmap_core.errors import DataError
from afmap_core.kitti import KittiSequence
from afmap_core.kitti_raw import ground_truth_hint
from slam_adapters.base import PoseEstimate, PoseSource
from slam_adapters.trajectory import PoseStatus


class GroundTruthSource(PoseSource):
    name = "gt"
    metric = True

    def check(self, seq: KittiSequence) -> None:
        if seq.gt_poses is None:
            hint, path = ground_truth_hint(seq)
            raise DataError(f"pose source 'gt' needs ground truth but sequence {seq.name} has "
                            f"none; {hint} (KITTI odometry has ground truth for sequences 00-10 "
                            "only, KITTI raw in each drive's oxts/)", path)

    def _stream(self, seq: KittiSequence) -> Iterator[PoseEstimate]:
        for i in range(len(seq)):
            yield PoseEstimate(i, float(seq.times[i]), seq.gt_poses[i].copy(), PoseStatus.TRACKED)
