"""Training windows from a KITTI split: `data.split` of a training config -> sequences.

A split (afmap_core.kitti_splits: the released `2011_09_26 0002 train 69` lines, Monodepth's,
or image paths) over a data root in KITTI's layouts (rawdata/<date>/<drive> beside
train|val/<drive>/proj_depth/groundtruth/image_02) gives, per drive and camera, one
`SplitSequence`: every frame of the drive, each split frame the reference of a window whose
sources are its neighbours in the drive (afnet.sequence.select_sources over the whole drive,
as `afmap eval` takes them), posed by the drive's OXTS (`poses: gt`) or any pose source
(`file:DIR` reads DIR/<drive>.txt, as `afmap eval` writes them), the target the frame's
annotated depth (`gt: annotated`, the paper's) or its projected LiDAR (`gt: lidar`).

A split of 22k frames at 352x1216 would not fit in memory (40 GB of images and more of
depth), so a SplitSequence reads each frame when a window asks for it: images resized to the
training size (as the network is fed them everywhere here; the release crops instead),
depth moved to that size point by point (each annotated pixel back-projected with the
image's K and projected with the training size's, nearest kept: the rule the LiDAR is
projected with), nothing read for frames outside the split but the sources' images.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from afmap_core.errors import DataError
from afmap_core.geometry import project_points_to_depth, resize_image, scale_intrinsics
from afmap_core.kitti_splits import SplitDrive, read_annotated_depth, read_split, resolve_split
from configs.train import SplitData
from pipeline.evaluation.ground_truth import ground_truth_depth
from pipeline.training.samples import LoadedSequence
from slam_adapters import get_pose_source


class FrameArray:
    """A (F, *frame_shape) array whose frames are read when indexed (an int, a list of ints or
    a slice), so a sequence of thousands of frames costs nothing until a window reads one."""

    def __init__(self, n: int, frame_shape: tuple[int, ...], dtype,
                 read: Callable[[int], np.ndarray]):
        self.n, self.frame_shape, self.dtype, self.read = n, tuple(frame_shape), dtype, read

    @property
    def shape(self) -> tuple[int, ...]:
        return (self.n, *self.frame_shape)

    def __len__(self) -> int:
        return self.n

    def __getitem__(self, key) -> np.ndarray:
        if isinstance(key, (int, np.integer)):
            i = int(key) + (self.n if key < 0 else 0)
            if not 0 <= i < self.n:
                raise IndexError(f"frame {int(key)} outside 0..{self.n - 1}")
            return self.read(i)
        indices = range(self.n)[key] if isinstance(key, slice) else [int(i) for i in key]
        if not len(indices):
            return np.empty((0, *self.frame_shape), self.dtype)
        return np.stack([self[i] for i in indices])


@dataclass
class SplitSequence(LoadedSequence):
    """A drive of a split at the training size, read frame by frame (`FrameArray`s);
    `references`: its split frames (drive indices), the only ones with a target."""

    references: frozenset[int] = field(default_factory=frozenset)

    def has_depth(self, t: int) -> bool:
        return t in self.references


def annotated_depth_at(depth: np.ndarray, K_image: np.ndarray, K: np.ndarray,
                       size: tuple[int, int]) -> np.ndarray:
    """(h, w) float32 metres of a sparse (H, W) depth map (0 = none) with intrinsics K_image,
    at `size` = (w, h) with intrinsics K: every valid pixel back-projected and projected
    again, the nearest kept where several land on one pixel (never blended)."""
    v, u = np.nonzero(depth > 0)
    z = depth[v, u].astype(np.float64)
    rays = np.linalg.solve(np.asarray(K_image, np.float64),
                           np.stack([u, v, np.ones_like(u)]).astype(np.float64))
    return project_points_to_depth((rays * z).T, K, size)


def split_poses(split: SplitData, group: SplitDrive) -> np.ndarray:
    """(N, 4, 4) T_w_cam0 of every frame of the drive: its OXTS (`gt`), DIR/<drive>.txt
    (`file:DIR`), or the pose source `split.poses` run on it."""
    spec = split.poses
    if spec.startswith("file:") and Path(spec[5:]).is_dir():
        spec = f"file:{Path(spec[5:]) / (group.label + '.txt')}"
    source = get_pose_source(spec, **split.pose_options)
    try:
        source.check(group.drive)
    except DataError as exc:
        raise DataError(f"data.split poses {split.poses!r}, drive {group.label}: {exc}") from None
    return source.estimate(group.drive, progress=False).poses


def split_sequence(split: SplitData, group: SplitDrive, size: tuple[int, int]) -> SplitSequence:
    """The `SplitSequence` of one drive of the split at `size` = (W, H)."""
    drive, cam = group.drive, group.camera
    w, h = size
    W, H = drive.image_size(cam)
    K_image = drive.calib.K(cam)
    K = scale_intrinsics(K_image, w / W, h / H)
    poses = split_poses(split, group)
    if len(poses) != len(drive) or not np.isfinite(poses).all():
        raise DataError(f"data.split poses {split.poses!r} gave {len(poses)} poses for the "
                        f"{len(drive)} frames of {group.label}, not all of them finite; training "
                        "needs a pose for every frame", drive.path)
    annotated = {f.index: f.annotated for f in group.frames}

    def image(t: int) -> np.ndarray:
        img = drive.image(t, cam)
        if img.ndim == 2:
            img = np.repeat(img[..., None], 3, axis=2)
        return resize_image(img, K_image, size)[0]

    def depth(t: int) -> np.ndarray:
        if t not in annotated:
            return np.zeros((h, w), np.float32)
        if split.gt == "lidar":
            return ground_truth_depth(drive, "lidar", t, cam, K, size)
        return annotated_depth_at(read_annotated_depth(annotated[t], (W, H)), K_image, K, size)

    n = len(drive)
    return SplitSequence(group.label, FrameArray(n, (h, w, 3), np.uint8, image),
                         FrameArray(n, (h, w), np.float32, depth),
                         FrameArray(n, (h, w), bool, lambda t: np.zeros((h, w), bool)), K,
                         drive.calib.T_w_cam(poses, cam), references=frozenset(annotated))


def split_sequences(split: SplitData, file: str | Path, size: tuple[int, int]
                    ) -> list[SplitSequence]:
    """One `SplitSequence` per drive and camera of the split `file` over `split.data_root`,
    in the order the split first names them; every line checked first (a missing day, drive,
    frame or ground truth is a DataError naming the line and the file)."""
    groups = resolve_split(read_split(file), split.data_root, split.gt)
    return [split_sequence(split, g, size) for g in groups]
