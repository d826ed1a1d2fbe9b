"""A real drive without LiDAR scored against stereo: semi-global matching as the reference.

KITTI odometry sequences (06 and 00 in ../shared) have grey stereo pairs (cameras 0 and 1)
and no scans. OpenCV's semi-global block matching on the rectified pair, kept only where the
left and right disparities agree within a pixel, gives depth f B / d at full resolution:
the one metric depth reference for a drive the network has never seen LiDAR of. It is
reliable where the disparity is large: at KITTI's f = 707 px and B = 0.54 m a pixel of
disparity error is 5 % of the depth at 20 m, so the protocol here stops at STEREO_MAX_DEPTH_M.

`score_stereo` runs the network on the left camera as a mapping run does (its windows by the
model's source rule, the sequence's ground-truth poses) and reports each branch against this
reference: AbsRel, delta < 1.25 and the median ratio of the network's depth to the stereo
depth per depth band (a ratio above 1: the network places that band too far).
"""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from afnet.sequence import SequenceDepthEstimator
from configs.model import BRANCHES
from pipeline.data.sequence_spec import open_sequence
from pipeline.evaluation.depth_metrics import (
    DepthProtocol, depth_metrics, mean_metrics, to_image_size)

STEREO_MAX_DEPTH_M = 40.0
STEREO_PROTOCOL = DepthProtocol("stereo", 3.0, STEREO_MAX_DEPTH_M, "garg")
BANDS_M = ((3.0, 10.0), (10.0, 20.0), (20.0, 40.0))
_MAX_DISPARITY = 128
_BLOCK = 5


def _sgbm() -> cv2.StereoSGBM:
    return cv2.StereoSGBM_create(minDisparity=0, numDisparities=_MAX_DISPARITY, blockSize=_BLOCK,
                                 P1=8 * _BLOCK ** 2, P2=32 * _BLOCK ** 2, disp12MaxDiff=-1,
                                 uniquenessRatio=10, speckleWindowSize=100, speckleRange=2,
                                 mode=cv2.STEREO_SGBM_MODE_SGBM)


def stereo_depth(left: np.ndarray, right: np.ndarray, focal_px: float, baseline_m: float) -> np.ndarray:
    """(H, W) uint8 rectified grey pair -> (H, W) float32 depth in metres of the left image, 0
    where the matching fails or the left-right check (1 px) rejects it."""
    matcher = _sgbm()
    d_left = matcher.compute(left, right).astype(np.float32) / 16.0
    # The right image's disparities: the same matcher on the mirrored pair, mirrored back.
    d_right = matcher.compute(right[:, ::-1].copy(), left[:, ::-1].copy())[:, ::-1].astype(np.float32) / 16.0
    H, W = left.shape
    u = np.arange(W, dtype=np.float32)[None].repeat(H, 0)
    ur = np.round(u - d_left).astype(int)
    inside = (d_left > 0) & (ur >= 0) & (ur < W)
    back = np.zeros_like(d_left)
    rows = np.arange(H)[:, None].repeat(W, 1)
    back[inside] = d_right[rows[inside], ur[inside]]
    ok = inside & (np.abs(back - d_left) <= 1.0)
    depth = np.zeros_like(d_left)
    depth[ok] = focal_px * baseline_m / d_left[ok]
    return depth


def _band_ratios(pred: np.ndarray, ref: np.ndarray, valid: np.ndarray) -> dict[str, float | None]:
    out = {}
    for lo, hi in BANDS_M:
        m = valid & (ref >= lo) & (ref < hi)
        out[f"{lo:g}-{hi:g} m"] = float(np.median(pred[m] / ref[m])) if m.sum() >= 50 else None
    return out


def score_stereo(model, sequence: str | Path, first: int = 0, stop: int | None = None,
                 left: int = 0, right: int = 1, size: tuple[int, int] | None = None) -> dict:
    """-> {"frames": [first, stop), "protocol", branch: metrics + "band_ratio": {band: median
    pred / stereo}, "stereo_coverage": share of the protocol's pixels with a stereo depth}."""
    seq = open_sequence(str(sequence), progress=False)
    if seq.gt_poses is None:
        raise ValueError(f"{sequence}: scoring against stereo runs the network with the "
                         "ground-truth poses, and this sequence has none")
    stop = len(seq) if stop is None else stop
    K = seq.calib.K(left)
    B = seq.calib.baseline(right, left)
    stage = SequenceDepthEstimator.for_camera(model, seq, left, seq.gt_poses, size=size)
    rows = {b: [] for b in BRANCHES}
    ratios = {b: [] for b in BRANCHES}
    coverage = []
    for t in range(first, stop):
        ref = stereo_depth(seq.image(t, left), seq.image(t, right), float(K[0, 0]), B)
        valid = STEREO_PROTOCOL.valid_mask(ref)
        coverage.append(valid.sum() / max(STEREO_PROTOCOL.crop_mask(*ref.shape).sum(), 1))
        d = stage.estimate(t)
        for b in BRANCHES:
            full = to_image_size(d.depth(b), ref.shape[::-1])
            rows[b].append(depth_metrics(full, ref, STEREO_PROTOCOL))
            ratios[b].append(_band_ratios(full, ref, valid))
    out = {"frames": [first, stop], "protocol": STEREO_PROTOCOL.describe(),
           "stereo_coverage": float(np.mean(coverage))}
    for b in BRANCHES:
        out[b] = mean_metrics(rows[b])
        out[b]["band_ratio"] = {k: (float(np.median(v)) if (v := [r[k] for r in ratios[b] if r[k] is not None])
                                    else None) for k in ratios[b][0]}
    return out


def table(result: dict) -> str:
    bands = list(result["fuse"]["band_ratio"])
    lines = ["| depth | AbsRel | RMSE | delta<1.25 | " + " | ".join(f"ratio {k}" for k in bands) + " |",
             "|---|---|---|---|" + "---|" * len(bands)]
    for b in BRANCHES:
        m = result[b]
        r = " | ".join("-" if m["band_ratio"][k] is None else f"{m['band_ratio'][k]:.3f}" for k in bands)
        lines.append(f"| {b} | {m['abs_rel']:.3f} | {m['rmse']:.2f} | {m['a1']:.3f} | {r} |")
    return "\n".join(lines)
