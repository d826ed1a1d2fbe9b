"""Depth of a real drive scored on its LiDAR at full resolution, frames [first, stop) only.

What the shipped checkpoint's real-image figures come from (scripts/score_real.py,
scripts/ship_checkpoint.py, tests/test_real_depth.py): every frame of the drive is run
as in a mapping run (its window by the model's source rule, the poses of a pose
source), and the frames asked for are scored, each branch's depth upsampled
bilinearly to the image's size against the LiDAR projected at the image's size:
the standard KITTI protocol (1e-3..80 m, Garg crop), raw and with per-image median
scaling, beside a constant per image equal to its LiDAR median (what a network must
beat).
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from afnet.sequence import SequenceDepthEstimator
from configs.model import BRANCHES
from pipeline.data.sequence_spec import open_sequence
from pipeline.evaluation.depth_metrics import (
    PROTOCOLS, depth_metrics, mean_metrics, scale_ratio_summary, to_image_size)
from pipeline.evaluation.ground_truth import ground_truth_depth, ground_truth_kind
from slam_adapters import get_pose_source
from slam_adapters.base import grey_image

#: The real KITTI raw excerpt beside the checkout (../shared; AFMAP_SHARED elsewhere).
DEFAULT_DRIVE = (Path(os.environ.get("AFMAP_SHARED", Path(__file__).resolve().parents[3] / "shared"))
                 / "data" / "kitti_raw" / "2011_09_26" / "2011_09_26_drive_0000_sync")


def score_real(model, drive: str | Path, first: int, stop: int, poses: str = "kiss-icp", camera: int = 2,
               protocol: str = "kitti", size: tuple[int, int] | None = None, grey: bool = False) -> dict:
    """grey: feed the network the colour frames converted to grey (as KITTI's grey cameras 0/1 and the
    ORB sources see them), to measure the colour-to-grey gap on the same LiDAR.

    -> {"frames": [...], branch: {"raw": metrics, "median_scaled": metrics}, "constant_median": metrics,
    "depth": {t: (H, W) fused depth at full resolution}, "gt": {t: (H, W) LiDAR depth}}."""

    seq = open_sequence(str(drive), progress=False)
    T_w_cam0 = get_pose_source(poses).estimate(seq).poses
    gt_kind = ground_truth_kind(seq, camera, "lidar")
    K_img = seq.calib.K(camera)
    # size: inference at another size than the training one
    def image(t):
        return grey_image(seq, t, camera) if grey else seq.image(t, camera)

    stage = SequenceDepthEstimator.for_camera(model, seq, camera, T_w_cam0, image=image, size=size)
    proto = PROTOCOLS[protocol]
    rows = {b: {"raw": [], "median_scaled": []} for b in BRANCHES}
    constant, fused, gts = [], {}, {}
    for t in range(first, stop):
        w, h = seq.image_size(camera)
        gt = ground_truth_depth(seq, gt_kind, t, camera, K_img, (w, h))
        d = stage.estimate(t)
        for b in BRANCHES:
            full = to_image_size(d.depth(b), (w, h))
            rows[b]["raw"].append(depth_metrics(full, gt, proto))
            rows[b]["median_scaled"].append(depth_metrics(full, gt, proto, median_scaling=True))
            if b == "fuse":
                fused[t] = full
        valid = proto.valid_mask(gt)
        constant.append(depth_metrics(np.full_like(gt, np.median(gt[valid])), gt, proto))
        gts[t] = gt
    out = {"frames": [first, stop], "poses": poses, "protocol": proto.describe(),
           "constant_median": mean_metrics(constant)}
    for b in BRANCHES:
        out[b] = {k: mean_metrics(v) for k, v in rows[b].items()}
        out[b]["median_scaled"]["scale_ratio"] = scale_ratio_summary(rows[b]["median_scaled"])["median"]
    out["depth"], out["gt"] = fused, gts
    out["images"] = {t: image(t) for t in range(first, stop)}
    return out


def draw(result: dict, path: Path, count: int = 4) -> None:
    """image | fused depth | LiDAR (same colour map and range) for `count` frames."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    frames = sorted(result["depth"])
    picks = [frames[int(i)] for i in np.linspace(0, len(frames) - 1, count)]
    fig, axes = plt.subplots(count, 3, figsize=(15, 1.6 * count + 0.4))
    for row, t in zip(np.atleast_2d(axes), picks):
        gt = result["gt"][t]
        ys, xs = np.nonzero(gt)
        row[0].imshow(result["images"][t])
        row[1].imshow(result["depth"][t], cmap="magma_r", vmin=0, vmax=50)
        row[2].imshow(np.zeros_like(gt), cmap="gray", vmin=0, vmax=1)
        row[2].scatter(xs, ys, c=gt[ys, xs], s=0.05, cmap="magma_r", vmin=0, vmax=50)
        row[2].set_xlim(0, gt.shape[1]), row[2].set_ylim(gt.shape[0], 0)
        for ax, title in zip(row, (f"frame {t}", "fused depth (0-50 m)", "LiDAR (0-50 m)")):
            ax.set_title(title, fontsize=8)
            ax.axis("off")
    fig.tight_layout()
    fig.savefig(path, dpi=70)
    plt.close(fig)


def table(result: dict) -> str:
    lines = ["| depth | AbsRel | SqRel | RMSE | delta<1.25 | AbsRel median-scaled | delta<1.25 median-scaled | scale ratio |",
             "|---|---|---|---|---|---|---|---|"]
    for b in BRANCHES:
        r, m = result[b]["raw"], result[b]["median_scaled"]
        lines.append(f"| {b} | {r['abs_rel']:.3f} | {r['sq_rel']:.3f} | {r['rmse']:.2f} | {r['a1']:.3f} | "
                     f"{m['abs_rel']:.3f} | {m['a1']:.3f} | {m.get('scale_ratio', float('nan')):.3f} |")
    c = result["constant_median"]
    lines.append(f"| constant = LiDAR median | {c['abs_rel']:.3f} | {c['sq_rel']:.3f} | {c['rmse']:.2f} | "
                 f"{c['a1']:.3f} | - | - | - |")
    return "\n".join(lines)


