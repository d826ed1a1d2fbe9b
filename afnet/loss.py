"""The paper's training loss (Sec. 3.4): depth L1 on three depths plus a confidence loss.

L_d = mean_valid |d_s - d*| + mean_valid |d_m - d*| + mean_valid |d_fuse - d*|
      (each term the mean over pixels with ground truth, as the release's
      trainer computes its two L1 terms)
L_c = mean_{Omega_s} |M_s - (1 - |d_s - d*| / d*)| + mean_{Omega_m} |M_m - (1 - |d_m - d*| / d*)|
      with Omega_b = {valid pixels with |d_b - d*| < d*}
L   = L_d + L_c (+ w_v L_v)

L_v (optional, weight ``volume_weight``; not in the paper) supervises the cost
volume itself: the soft-argmax over the D log-spaced planes of the reduced cost
gives a log-depth per 1/4-resolution cell, L1 against log d*, plus 0.1 x the
cross-entropy on the plane nearest d*. It teaches the matching to carry depth, so
that the multi-view decoder is not left to take it from image cues
(benchmarks/RESULTS_probe.md; the matching stage, pipeline/training/matching_stage.py, trains it
alone).

Ground truth outside the model's depth range (``model_depth_range``, its
ModelConfig.min_depth..max_depth) can be left out of every term: the soft-argmax over anchors
in that range cannot reach it, so such pixels (the synthetic world's far
facades and hills, 6.6 % of training pixels beyond 60 m, up to 255 m) only add an
irreducible L1 whose gradient drags every far prediction to the cap.

The confidence maps supervised are the heads' raw (unclipped) confidence
channels, and the target 1 - relative error is detached: the confidence learns
to predict the error, it does not pull the depth. The released trainer has the
two depth terms only; the fused term and L_c follow the paper.
"""
from __future__ import annotations

from dataclasses import dataclass

import torch

from .model import DepthResult
from .validation import InputShapeError


@dataclass
class LossTerms:
    """Scalar tensors: total = depth_single + depth_multi + fused_weight * depth_fuse + conf_single + conf_multi
    (+ volume_weight * volume; + the training config's photometric_weight * photometric, which the
    trainer adds)."""

    total: torch.Tensor
    depth_single: torch.Tensor
    depth_multi: torch.Tensor
    depth_fuse: torch.Tensor
    conf_single: torch.Tensor
    conf_multi: torch.Tensor
    volume: torch.Tensor | None = None
    photometric: torch.Tensor | None = None  # the self-supervised term (afnet.photometric), when trained
    pose: torch.Tensor | None = None  # AFNet-Pose's pose term (afnet.pose_correction), when trained

    def as_floats(self) -> dict[str, float]:
        return {k: float(v.detach()) for k, v in self.__dict__.items() if v is not None}


def _masked_mean(x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    # An empty mask gives 0 (with a gradient path), not NaN.
    return (x * mask).sum() / mask.sum().clamp(min=1)


def confidence_target(depth: torch.Tensor, depth_gt: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(target 1 - |d - d*| / d*, mask Omega = |d - d*| < d* and d* > 0), detached; shapes as inputs."""
    depth = depth.detach()
    err = (depth - depth_gt).abs()
    valid = depth_gt > 0
    rel = err / torch.where(valid, depth_gt, torch.ones_like(depth_gt))
    return 1 - rel, valid & (err < depth_gt)


def nearest_plane(log_depth: torch.Tensor, log_bins: torch.Tensor) -> torch.Tensor:
    """Index (long, log_depth's shape) of the plane nearest each log-depth; log_bins (D,)
    ascending. Log-uniform planes take the rounding of the release's step (the same
    indices as before inverse-depth planes existed); others the nearest midpoint."""
    steps = log_bins[1:] - log_bins[:-1]
    step = float(steps[0])
    if float((steps - step).abs().max()) <= 1e-4 * abs(step):
        return ((log_depth - log_bins[0]) / step).round().clamp(0, len(log_bins) - 1).long()
    mids = (0.5 * (log_bins[1:] + log_bins[:-1])).contiguous()
    return torch.bucketize(log_depth.contiguous(), mids)


def cell_centres(x: torch.Tensor, scale: int) -> torch.Tensor:
    """(B, C, H, W) at input resolution -> (B, C, H/s, W/s): the centre pixel of each s x s
    cell of a cost volume at 1/s (s = 4 or 2, the model's matching_scale)."""
    return x[:, :, scale // 2::scale, scale // 2::scale]


def cost_volume_loss(cost: torch.Tensor, depth_gt: torch.Tensor, plane_depths: torch.Tensor,
                     valid: torch.Tensor, ce_weight: float = 0.1) -> torch.Tensor:
    """L_v: cost (B, D, h, w) logits over the planes plane_depths (D,) metres, ascending
    (log-spaced or uniform in inverse depth); depth_gt and valid (B, 1, H, W) at input
    resolution (H = s h, s = 4 or 2: the model's matching_scale), sampled at each cell's
    centre pixel. -> scalar L1(soft-argmax log-depth, log d*) + ce_weight x CE on the plane
    nearest d* in log-depth."""
    s = depth_gt.shape[-1] // cost.shape[-1]
    if s not in (2, 4) or depth_gt.shape[-2:] != (s * cost.shape[-2], s * cost.shape[-1]):
        raise InputShapeError(f"cost volume {tuple(cost.shape[-2:])} is not 1/4 or 1/2 of the ground truth "
                              f"{tuple(depth_gt.shape[-2:])}")
    gt = cell_centres(depth_gt, s)[:, 0]
    mask = cell_centres(valid, s)[:, 0] > 0
    if not mask.any():
        return cost.sum() * 0
    log_bins = torch.log(plane_depths).to(cost.dtype)
    log_gt = torch.log(gt.clamp(min=float(plane_depths[0])))
    l1, ce = volume_terms(cost, log_gt, mask, log_bins)
    return l1 + ce_weight * ce


def volume_terms(cost: torch.Tensor, log_gt: torch.Tensor, mask: torch.Tensor, log_bins: torch.Tensor
                 ) -> tuple[torch.Tensor, torch.Tensor]:
    """The two terms of L_v apart: cost (B, D, h, w) logits over the planes log_bins (D,)
    (log metres, ascending); log_gt (B, h, w) log metres and mask (B, h, w) bool, the cells
    that count (at least one). -> (L1 of the soft-argmax log-depth, CE on the nearest plane)."""
    log_hat = (cost.softmax(1) * log_bins.view(1, -1, 1, 1)).sum(1)
    l1 = (log_hat - log_gt).abs()[mask].mean()
    target = nearest_plane(log_gt, log_bins)
    ce = torch.nn.functional.cross_entropy(cost, target, reduction="none")[mask].mean()
    return l1, ce


def afnet_loss(result: DepthResult, depth_gt: torch.Tensor, fused_weight: float = 1.0,
               model_depth_range: tuple[float, float] | None = None,
               multi_samples: torch.Tensor | None = None, volume_weight: float = 0.0,
               plane_depths: torch.Tensor | None = None,
               image_samples: torch.Tensor | None = None) -> LossTerms:
    """The paper's loss for one batch.

    result: the model output; depth_gt (B, 1, H, W) metres, 0 (or negative /
    non-finite) where there is no ground truth. fused_weight: weight of the d_fuse
    L1 term (use 0 with fusion "none", where d_fuse is d_multi). model_depth_range:
    (lo, hi) metres, the model's depth range; ground truth outside [lo, hi] counts as
    missing (None: all positive ground truth counts). multi_samples: (B,) bool, the samples whose
    multi-view L1 term counts (None: all). Samples with perturbed poses can be
    left out of it, so the multi-view branch is never taught to give the right
    depth from wrong poses (which it can only do by ignoring them); the fused,
    single-view and confidence terms still see every sample. image_samples: (B,) bool,
    the samples whose single-view, fused and confidence terms count (None: all); a
    scaled world (its scale told by the poses only) is left out of them.
    """
    if depth_gt.shape != result.d_multi.shape:
        raise InputShapeError(f"depth_gt has shape {tuple(depth_gt.shape)}, the prediction "
                              f"{tuple(result.d_multi.shape)}: give ground truth at input resolution")
    depth_gt = torch.nan_to_num(depth_gt, nan=0.0, posinf=0.0, neginf=0.0)
    if model_depth_range is not None:
        lo, hi = model_depth_range
        depth_gt = torch.where((depth_gt >= lo) & (depth_gt <= hi), depth_gt, torch.zeros_like(depth_gt))
    valid_all = (depth_gt > 0).float()
    valid, valid_multi = valid_all, valid_all
    if multi_samples is not None:
        valid_multi = valid_all * multi_samples.to(valid_all.dtype).view(-1, 1, 1, 1)
    if image_samples is not None:
        valid = valid_all * image_samples.to(valid_all.dtype).view(-1, 1, 1, 1)
    l1 = {name: _masked_mean((getattr(result, name) - depth_gt).abs(),
                             valid_multi if name == "d_multi" else valid)
          for name in ("d_single", "d_multi", "d_fuse")}
    conf = {}
    for branch in ("single", "multi"):
        target, omega = confidence_target(result.depth(branch), depth_gt)
        if image_samples is not None:
            omega = omega & image_samples.to(omega.device).view(-1, 1, 1, 1)
        raw = getattr(result, f"conf_{branch}_raw")
        conf[branch] = _masked_mean((raw - target).abs(), omega.float())
    total = l1["d_single"] + l1["d_multi"] + fused_weight * l1["d_fuse"] + conf["single"] + conf["multi"]
    volume = None
    if volume_weight > 0:
        if result.cost is None or plane_depths is None:
            raise InputShapeError("volume_weight > 0 needs the cost volume (the model in training "
                                  "mode) and its plane depths")
        volume = cost_volume_loss(result.cost, depth_gt, plane_depths, valid_multi)
        total = total + volume_weight * volume
    return LossTerms(total, l1["d_single"], l1["d_multi"], l1["d_fuse"], conf["single"], conf["multi"], volume)
