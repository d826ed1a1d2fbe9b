"""Self-supervised photometric loss: depth learned from frames that have no depth ground truth.

The reference image is rebuilt from each of its source images, warped with a predicted
reference depth and the sample's true relative poses (`afnet.geometry.warp_images`). With
metric poses (ground truth, LiDAR odometry) the only depth that rebuilds the reference is
the metric one, so the term teaches metric depth from images and poses alone. As in
Monodepth2 (Godard et al., ICCV 2019):

- the error of a warped source is 0.85 (1 - SSIM) / 2 + 0.15 |I - I'| (3x3 SSIM, mean over
  colour channels);
- per pixel the best source counts (a pixel occluded in one source is seen in the other),
  and a source pixel that falls outside its image does not count;
- auto-masking: pixels where an unwarped source already matches the reference at least as
  well as every warped one (the camera standing still, objects moving with it, texture-less
  sky) are left out;
- plus SMOOTHNESS_WEIGHT x the edge-aware smoothness of the mean-normalised inverse depth.

Tensors: images01 (B, N, 3, H, W) in [0, 1], reference first; extrinsics (B, N, 4, 4)
world-to-camera, the true poses; K (B, 4, 4) or (B, 3, 3) at (H, W); depth (B, 1, H, W)
metres at (H, W); samples (B,) bool, the samples the term sees.
"""
from __future__ import annotations

import torch
import torch.nn.functional as F

from afnet.geometry import relative_poses, warp_images

SSIM_WEIGHT = 0.85
SMOOTHNESS_WEIGHT = 1e-3
_C1, _C2 = 0.01 ** 2, 0.03 ** 2


def ssim(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """(B, C, H, W) images in [0, 1] -> (B, C, H, W) SSIM over 3x3 windows (reflection padding)."""
    x, y = F.pad(x, (1, 1, 1, 1), mode="reflect"), F.pad(y, (1, 1, 1, 1), mode="reflect")
    mx, my = F.avg_pool2d(x, 3, 1), F.avg_pool2d(y, 3, 1)
    sx = F.avg_pool2d(x * x, 3, 1) - mx * mx
    sy = F.avg_pool2d(y * y, 3, 1) - my * my
    sxy = F.avg_pool2d(x * y, 3, 1) - mx * my
    return ((2 * mx * my + _C1) * (2 * sxy + _C2)) / ((mx * mx + my * my + _C1) * (sx + sy + _C2))


def reconstruction_error(target: torch.Tensor, image: torch.Tensor) -> torch.Tensor:
    """(B, 3, H, W) each -> (B, 1, H, W): 0.85 (1 - SSIM) / 2 + 0.15 L1, mean over channels."""
    d_ssim = ((1 - ssim(target, image)) / 2).clamp(0, 1).mean(1, keepdim=True)
    l1 = (target - image).abs().mean(1, keepdim=True)
    return SSIM_WEIGHT * d_ssim + (1 - SSIM_WEIGHT) * l1


def smoothness(depth: torch.Tensor, image: torch.Tensor) -> torch.Tensor:
    """Edge-aware smoothness of the mean-normalised inverse depth: depth (B, 1, H, W) metres,
    image (B, 3, H, W) -> scalar."""
    disp = 1.0 / depth.clamp(min=1e-3)
    disp = disp / disp.mean(dim=(2, 3), keepdim=True).clamp(min=1e-6)
    dx = (disp[..., :, 1:] - disp[..., :, :-1]).abs()
    dy = (disp[..., 1:, :] - disp[..., :-1, :]).abs()
    wx = torch.exp(-(image[..., :, 1:] - image[..., :, :-1]).abs().mean(1, keepdim=True))
    wy = torch.exp(-(image[..., 1:, :] - image[..., :-1, :]).abs().mean(1, keepdim=True))
    return (dx * wx).mean() + (dy * wy).mean()


def photometric_loss(images01: torch.Tensor, extrinsics: torch.Tensor, K: torch.Tensor,
                     depth: torch.Tensor, samples: torch.Tensor | None = None) -> torch.Tensor:
    """The self-supervised term of one batch (see the module docstring) -> scalar; 0, with a
    gradient path, when no sample is selected or no pixel survives the masks."""
    if samples is not None:
        idx = torch.nonzero(samples.to(depth.device), as_tuple=False).flatten()
        if idx.numel() == 0:
            return depth.sum() * 0
        images01, extrinsics, K, depth = images01[idx], extrinsics[idx], K[idx], depth[idx]
    ref, src = images01[:, 0], images01[:, 1:]
    T_src_ref = relative_poses(extrinsics)
    warped, valid = warp_images(src, depth, K[:, :3, :3], T_src_ref)
    S = src.shape[1]
    err = torch.stack([reconstruction_error(ref, warped[:, s]) for s in range(S)], 1)  # (b, S, 1, H, W)
    err = torch.where(valid, err, torch.full_like(err, 1e3))
    with torch.no_grad():
        unwarped = torch.stack([reconstruction_error(ref, src[:, s]) for s in range(S)], 1)
    best, _ = err.min(1)
    keep = (best < unwarped.min(1).values) & valid.any(1)
    term = (best * keep).sum() / keep.sum().clamp(min=1)
    return term + SMOOTHNESS_WEIGHT * smoothness(depth, ref)
