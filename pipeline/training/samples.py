"""Three-frame training samples from KITTI-layout sequences.

A sample is a reference frame with its source frames (afnet.sequence.select_sources), the
intrinsics and world-to-camera extrinsics of the chosen camera, and ground-truth
depth: the dense depth of synthetic sequences, or the LiDAR scan projected into
the camera for real KITTI.

Tensors (one sample; a batch adds a leading B):
    images      (N, 3, H, W) uint8, reference first (grey cameras replicated to 3)
    K           (4, 4) float32 intrinsics at (H, W)
    extrinsics  (N, 4, 4) float32 world-to-camera E = inv(T_w_cam)
    depth       (1, H, W) float32 metres, 0 invalid
    dynamic     (1, H, W) bool, dynamic-object pixels (all False when unknown)
    sky         (N, 1, H, W) bool, per view the pixels with no depth where the depth is dense
                (the generator's sky; all False for LiDAR or no ground truth)
    self_supervised  () bool: a frame of a drive without depth ground truth, trained by the
                photometric term (afnet.photometric) alone; its depth is all 0
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from afmap_core.errors import DataError
from afmap_core.geometry import resize_depth, resize_image
from afmap_core.kitti import KittiSequence
from afnet.sequence import select_sources
from pipeline.evaluation.ground_truth import ground_truth_depth, ground_truth_kind


@dataclass
class LoadedSequence:
    """One sequence held in memory at the training size (frames x ...)."""

    name: str
    images: np.ndarray      # (F, H, W, 3) uint8
    depth: np.ndarray       # (F, H, W) float32
    dynamic: np.ndarray     # (F, H, W) bool
    K: np.ndarray           # (3, 3) at (H, W)
    T_w_cam: np.ndarray     # (F, 4, 4)
    self_supervised: bool = False  # no depth ground truth: the photometric term trains it
    dense: bool = False     # dense depth (synthetic): 0 is the sky, not "no measurement"

    def __len__(self) -> int:
        return len(self.images)

    def has_depth(self, t: int) -> bool:
        """Frame t has a depth target (a window of it trains the depth)."""
        return bool((self.depth[t] > 0).any())

    def frames(self, first: int, stop: int) -> "LoadedSequence":
        """The frames [first, stop) alone (a window never reaches outside them)."""
        if not 0 <= first < stop <= len(self):
            raise DataError(f"frames [{first}, {stop}) are not inside the {len(self)} frames "
                            f"of {self.name}")
        sl = slice(first, stop)
        return LoadedSequence(f"{self.name}[{first}:{stop}]", self.images[sl], self.depth[sl],
                              self.dynamic[sl], self.K, self.T_w_cam[sl], self.self_supervised,
                              self.dense)


def mirror(images: torch.Tensor, depth: torch.Tensor, K: torch.Tensor, extrinsics: torch.Tensor,
           which: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Left-right mirror of the samples `which` (B,) bool of a batch.

    images (B, N, 3, H, W), depth (B, 1, H, W), K (B, 4, 4) at (H, W), extrinsics
    (B, N, 4, 4) world-to-camera. Mirroring the image is mirroring x in every camera
    frame (and the world): u' = W - 1 - u, so cx' = W - 1 - cx and E' = F E F with
    F = diag(-1, 1, 1, 1). Returns new tensors; the rest of the batch is unchanged.
    """
    if not bool(which.any()):
        return images, depth, K, extrinsics
    images, depth, K, extrinsics = images.clone(), depth.clone(), K.clone(), extrinsics.clone()
    W = images.shape[-1]
    F = torch.diag(torch.tensor([-1.0, 1.0, 1.0, 1.0], dtype=extrinsics.dtype, device=extrinsics.device))
    images[which] = images[which].flip(-1)
    depth[which] = depth[which].flip(-1)
    K[which, 0, 2] = (W - 1) - K[which, 0, 2]
    extrinsics[which] = F @ extrinsics[which] @ F
    return images, depth, K, extrinsics


def load_sequence(seq: KittiSequence, cam: int, size: tuple[int, int],
                  poses_w_cam0: np.ndarray | None = None, ground_truth: str = "auto",
                  progress: bool = False) -> LoadedSequence:
    """Read every frame of camera `cam` resized to `size` = (W, H).

    ground_truth: "dense" (synthetic depth_<cam>/), "lidar" (projected scans),
    "auto" (dense when present, else LiDAR) or "none" (no depth read: a self-supervised
    sequence, depth all 0). poses default to the ground truth.
    """
    seq.require_camera(cam)
    if poses_w_cam0 is None:
        if seq.gt_poses is None:
            raise DataError("training needs poses: the sequence has no ground truth and no "
                            "pose source was given", seq.path)
        poses_w_cam0 = seq.gt_poses
    if ground_truth not in ("auto", "dense", "lidar", "none"):
        raise ValueError(f"ground_truth must be 'dense', 'lidar', 'auto' or 'none', got {ground_truth!r}")
    self_supervised = ground_truth == "none"
    if not self_supervised:
        ground_truth = ground_truth_kind(seq, cam, ground_truth)
        if ground_truth == "none":
            seq.require_lidar()  # training needs some: the error names the LiDAR it would read
    w, h = size
    n = len(seq)
    images = np.empty((n, h, w, 3), np.uint8)
    depth = np.zeros((n, h, w), np.float32)
    dynamic = np.zeros((n, h, w), bool)
    K = None
    iterator = range(n)
    if progress:
        from tqdm import tqdm
        iterator = tqdm(iterator, desc=f"load {seq.path.name}", leave=False)
    for i in iterator:
        img = seq.image(i, cam)
        if img.ndim == 2:
            img = np.repeat(img[..., None], 3, axis=2)
        img_s, K = resize_image(img, seq.calib.K(cam), (w, h))
        images[i] = img_s
        if not self_supervised:
            depth[i] = ground_truth_depth(seq, ground_truth, i, cam, K, (w, h))
        if seq.has_dynamic_masks(cam):
            dynamic[i] = resize_depth(seq.dynamic_mask(i, cam).astype(np.uint8), (w, h)) > 0
    if not self_supervised and int((depth > 0).sum()) == 0:
        raise DataError(f"no usable frames: no frame of camera {cam} has any valid "
                        "ground-truth depth", seq.path)
    return LoadedSequence(seq.path.name, images, depth, dynamic, K,
                          seq.calib.T_w_cam(poses_w_cam0, cam), self_supervised,
                          dense=ground_truth == "dense")


class WindowDataset(torch.utils.data.Dataset):
    """Every (reference, sources) window of a list of loaded sequences
    (windows as in afnet.sequence.select_sources: adjacent frames, or with
    min_baseline > 0 the nearest frames at least that many metres away)."""

    def __init__(self, sequences: list[LoadedSequence], num_sources: int = 2,
                 min_baseline: float = 0.0, repeats: list[int] | None = None):
        """repeats: per sequence, how often each of its windows is in the index
        (default once)."""
        if not sequences:
            raise DataError("no usable frames: the training data list is empty")
        self.sequences = sequences
        self.num_sources = num_sources
        self.min_baseline = min_baseline
        repeats = repeats or [1] * len(sequences)
        self.index = [(s, t) for s, seq in enumerate(sequences) for t in range(len(seq))
                      if len(seq) > num_sources and (seq.self_supervised or seq.has_depth(t))
                      for _ in range(repeats[s])]
        if not self.index:
            raise DataError("no usable frames: no sequence has a frame with valid depth and "
                            f"{num_sources} source frames")

    def __len__(self) -> int:
        return len(self.index)

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        s, t = self.index[i]
        seq = self.sequences[s]

        sources, _ = select_sources(t, seq.T_w_cam[:, :3, 3], self.num_sources, self.min_baseline)
        views = [t] + sources
        K4 = np.eye(4, dtype=np.float32)
        K4[:3, :3] = seq.K
        E = np.linalg.inv(seq.T_w_cam[views]).astype(np.float32)
        return {
            "images": torch.from_numpy(seq.images[views]).permute(0, 3, 1, 2).contiguous(),
            "K": torch.from_numpy(K4),
            "extrinsics": torch.from_numpy(E),
            "depth": torch.from_numpy(seq.depth[t][None].copy()),
            "dynamic": torch.from_numpy(seq.dynamic[t][None].copy()),
            "self_supervised": torch.tensor(seq.self_supervised),
            "sky": torch.from_numpy((seq.depth[views] == 0)[:, None] if seq.dense
                                    else np.zeros((len(views), 1) + seq.depth.shape[1:], bool)),
        }
