"""Depth error metrics under the AFNet protocol (default) or the standard KITTI one.

AFNet's protocol (../shared/DESIGN.md): ground truth in (1, 60) m, per-image
metrics averaged over images, no median scaling, the bottom 352 rows x centred
1216 columns crop at full KITTI resolution (scaled with the image below it).
The standard KITTI protocol (Eigen et al. 2014 as the field reports it since
Garg et al. 2016 and Monodepth): LiDAR projected at the image's full
resolution, ground truth in (1e-3, 80) m, the Garg crop (`KITTI_PROTOCOL`) or
the Eigen crop (`KITTI_EIGEN_PROTOCOL`), each figure also with per-image median
scaling (`depth_metrics(..., median_scaling=True)`: the prediction times
median(gt) / median(pred) over the valid pixels, then clipped; the ratio is
reported as `scale_ratio`).

Two depth ranges are in play here and are kept apart: the protocol's
(`DepthProtocol.min_depth/max_depth`, which ground-truth pixels count and where
predictions are clipped) and the model's (`ModelConfig.min_depth/max_depth`,
the range its depth hypotheses span: what it can predict at all). The fusion's
(`TsdfConfig.min_depth/max_depth`) is a third; docs/conventions.md lists them.

A network predicting at a smaller size (e.g. 320x96) is scored on its depth
upsampled to the ground truth's size (`to_image_size`, bilinear), never on
ground truth shrunk to the network's.

Predictions are clipped into the protocol's range before scoring, as the
released evaluation does. A frame with no valid ground-truth pixel has no
metrics (None): it is counted and reported, never averaged in as NaN.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

METRIC_NAMES = ("abs_rel", "sq_rel", "rmse", "rmse_log", "log10", "a1", "a2", "a3")

# KITTI's full-resolution image size that the AFNet crop is defined at.
KITTI_FULL_SIZE = (1241, 376)



@dataclass(frozen=True)
class DepthProtocol:
    """Which pixels count and how predictions are clipped.

    min_depth..max_depth is the protocol's depth range: ground truth inside it (exclusive)
    is scored and predictions are clipped into it. It is not the model's range."""

    name: str
    min_depth: float
    max_depth: float
    crop: str | None  # "afnet" | "garg" | "eigen" | None

    def crop_mask(self, height: int, width: int) -> np.ndarray:
        """(H, W) bool of the pixels inside the protocol's crop."""
        mask = np.zeros((height, width), dtype=bool)
        if self.crop is None:
            mask[:] = True
        elif self.crop == "afnet":
            if height >= 352 and width >= 1216:
                ch, cw = 352, 1216
            else:  # scaled with the image
                ch = int(round(height * 352 / KITTI_FULL_SIZE[1]))
                cw = int(round(width * 1216 / KITTI_FULL_SIZE[0]))
            left = (width - cw) // 2
            mask[height - ch:, left:left + cw] = True
        elif self.crop == "garg":
            mask[int(0.40810811 * height):int(0.99189189 * height),
                 int(0.03594771 * width):int(0.96405229 * width)] = True
        elif self.crop == "eigen":
            mask[int(0.3324324 * height):int(0.91351351 * height),
                 int(0.0359477 * width):int(0.96405229 * width)] = True
        else:
            raise ValueError(f"unknown crop {self.crop!r}; expected 'afnet', 'garg', 'eigen' "
                             "or None")
        return mask

    def valid_mask(self, gt: np.ndarray) -> np.ndarray:
        gt = np.asarray(gt)
        finite = np.isfinite(gt)
        inside = finite & (np.where(finite, gt, 0) > self.min_depth) & \
            (np.where(finite, gt, 0) < self.max_depth)
        return inside & self.crop_mask(*gt.shape[-2:])

    def describe(self) -> dict:
        """The protocol as written into metrics files."""
        return {"name": self.name, "min_depth": self.min_depth, "max_depth": self.max_depth,
                "crop": self.crop}


AFNET_PROTOCOL = DepthProtocol("afnet", 1.0, 60.0, "afnet")
KITTI_PROTOCOL = DepthProtocol("kitti", 1e-3, 80.0, "garg")
KITTI_EIGEN_PROTOCOL = DepthProtocol("kitti-eigen", 1e-3, 80.0, "eigen")
PROTOCOLS = {"afnet": AFNET_PROTOCOL, "kitti": KITTI_PROTOCOL,
             "kitti-eigen": KITTI_EIGEN_PROTOCOL}


def to_image_size(depth: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """(H, W) float32 depth resized bilinearly to size = (width, height).

    How a network's low-resolution depth is brought to the image's full
    resolution before it is written or scored (the standard KITTI protocol
    scores at the resolution of the projected LiDAR).
    """
    depth = np.asarray(depth, dtype=np.float32)
    if (depth.shape[1], depth.shape[0]) == tuple(size):
        return depth.copy()
    return cv2.resize(depth, tuple(int(v) for v in size), interpolation=cv2.INTER_LINEAR)


def errors(pred: np.ndarray, gt: np.ndarray) -> dict[str, float]:
    """The eight metrics over matched 1-D arrays of positive depths (metres)."""
    pred = np.asarray(pred, dtype=np.float64)
    gt = np.asarray(gt, dtype=np.float64)
    ratio = np.maximum(gt / pred, pred / gt)
    diff = pred - gt
    return {
        "abs_rel": float(np.mean(np.abs(diff) / gt)),
        "sq_rel": float(np.mean(diff ** 2 / gt)),
        "rmse": float(np.sqrt(np.mean(diff ** 2))),
        "rmse_log": float(np.sqrt(np.mean((np.log(pred) - np.log(gt)) ** 2))),
        "log10": float(np.mean(np.abs(np.log10(pred) - np.log10(gt)))),
        "a1": float(np.mean(ratio < 1.25)),
        "a2": float(np.mean(ratio < 1.25 ** 2)),
        "a3": float(np.mean(ratio < 1.25 ** 3)),
    }


def depth_metrics(pred: np.ndarray, gt: np.ndarray, protocol: DepthProtocol = AFNET_PROTOCOL,
                  mask: np.ndarray | None = None, median_scaling: bool = False
                  ) -> dict[str, float] | None:
    """Metrics of one (H, W) prediction against (H, W) ground truth (0 = invalid).

    mask: optional (H, W) bool restricting the pixels further (e.g. dynamic regions).
    median_scaling: multiply the prediction by median(gt) / median(pred) over the
    valid pixels first (before clipping, as Monodepth's evaluation does); the ratio
    is returned as `scale_ratio`.
    Returns None when no pixel is valid. Non-finite or non-positive predictions
    at valid pixels are clipped into the protocol's range like any other.
    """
    pred = np.asarray(pred, dtype=np.float64)
    gt = np.asarray(gt, dtype=np.float64)
    if pred.shape != gt.shape:
        raise ValueError(f"prediction {pred.shape} and ground truth {gt.shape} differ in shape")
    valid = protocol.valid_mask(gt)
    if mask is not None:
        valid &= np.asarray(mask, dtype=bool)
    n = int(valid.sum())
    if n == 0:
        return None
    p = np.nan_to_num(pred[valid], nan=protocol.min_depth, posinf=protocol.max_depth,
                      neginf=protocol.min_depth)
    g = gt[valid]
    ratio = None
    if median_scaling:
        usable = p > 0
        med = float(np.median(p[usable])) if usable.any() else 0.0
        ratio = float(np.median(g)) / med if med > 0 else 1.0
        p = p * ratio
    p = np.clip(p, protocol.min_depth, protocol.max_depth)
    out = errors(p, g)
    out["valid_pixels"] = n
    if ratio is not None:
        out["scale_ratio"] = ratio
    return out


def scale_ratio_summary(per_frame: list[dict[str, float] | None]) -> dict[str, float]:
    """Median and spread of the per-image median-scaling ratios (Monodepth's report:
    median of the ratios, and the standard deviation of ratio / median)."""
    r = np.array([m["scale_ratio"] for m in per_frame if m is not None and "scale_ratio" in m])
    if r.size == 0:
        return {"median": math.nan, "std_over_median": math.nan, "frames": 0}
    med = float(np.median(r))
    return {"median": med, "std_over_median": float(np.std(r / med)), "frames": int(r.size)}


def mean_metrics(per_frame: list[dict[str, float] | None]) -> dict[str, float]:
    """Average over frames that have metrics; counts the ones that had none.

    Returns the metric means plus `frames` (scored) and `frames_without_gt`.
    With no scored frame the means are NaN and `frames` is 0, so a caller can
    report "no valid ground truth" instead of a number.
    """
    scored = [m for m in per_frame if m is not None]
    out: dict[str, float] = {}
    for name in METRIC_NAMES:
        out[name] = float(np.mean([m[name] for m in scored])) if scored else math.nan
    out["frames"] = len(scored)
    out["frames_without_gt"] = len(per_frame) - len(scored)
    return out
