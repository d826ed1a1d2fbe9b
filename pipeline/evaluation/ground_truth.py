"""The ground truth a frame's depth is scored against, chosen once for every stage.

"dense": the synthetic generator's depth_<cam>/ maps; "lidar": the frame's scan projected
into the camera (afmap_core.geometry.lidar_depth); "none": neither. "auto" takes dense depth
where the sequence has it, else the LiDAR where it has one, else none.
"""
from __future__ import annotations

import numpy as np

from afmap_core.errors import DataError
from afmap_core.geometry import lidar_depth, resize_depth
from afmap_core.kitti import KittiSequence

GROUND_TRUTHS = ("auto", "dense", "lidar", "none")


def ground_truth_kind(seq: KittiSequence, cam: int, wanted: str = "auto", *,
                      dense: bool = True) -> str:
    """"dense", "lidar" or "none" for camera `cam` of `seq`; `wanted` one of GROUND_TRUTHS.

    "auto" takes the synthetic worlds' dense depth where there is one (unless `dense` is
    False: scoring at the image's own resolution, which only the LiDAR is projected at),
    else the projected LiDAR, else none. A kind asked for by name that the sequence lacks
    is a DataError naming it."""
    if wanted == "auto":
        if dense and seq.has_dense_depth(cam):
            return "dense"
        return "lidar" if seq.has_lidar else "none"
    if wanted == "dense" and not seq.has_dense_depth(cam):
        raise DataError(f"ground truth 'dense' needs depth_{cam}/", seq.path)
    if wanted == "lidar":
        seq.require_lidar()
    elif wanted not in GROUND_TRUTHS:
        raise ValueError(f"ground truth must be one of {', '.join(GROUND_TRUTHS)}, got {wanted!r}")
    return wanted


def ground_truth_depth(seq: KittiSequence, kind: str, t: int, cam: int, K: np.ndarray,
                       size: tuple[int, int]) -> np.ndarray | None:
    """(H, W) float32 metres (0 = no ground truth) of frame t at `size` = (W, H), K the
    intrinsics at that size; None for kind "none"."""
    if kind == "dense":
        return resize_depth(seq.dense_depth(t, cam), size)
    if kind == "lidar":
        return lidar_depth(seq.scan(t), seq.calib.T_cam_velo(cam), K, size)
    return None
