"""Photometric augmentation of three-frame samples.

The same global change (brightness, contrast, gamma, colour balance) is applied
to every view of a sample, plus a small independent brightness change per view,
like the exposure changes between real frames; and, with some probability per
sample, every view turned grey (the luma of KITTI's grey cameras 0/1, replicated to
three channels as the network is fed them). Geometry is never changed, so poses and
intrinsics stay valid.
"""
from __future__ import annotations

import torch


def photometric(images: torch.Tensor, generator: torch.Generator, strength: float = 1.0
                ) -> torch.Tensor:
    """images (B, N, 3, H, W) float in [0, 1] -> augmented, same shape, clamped to [0, 1]."""
    if strength <= 0:
        return images
    B, N = images.shape[:2]

    def u(lo, hi, *shape):
        r = torch.rand(*shape, generator=generator, device=images.device)
        return lo + (hi - lo) * r

    s = strength
    brightness = u(1 - 0.2 * s, 1 + 0.2 * s, B, 1, 1, 1, 1)
    contrast = u(1 - 0.2 * s, 1 + 0.2 * s, B, 1, 1, 1, 1)
    gamma = u(1 - 0.1 * s, 1 + 0.1 * s, B, 1, 1, 1, 1)
    colour = u(1 - 0.08 * s, 1 + 0.08 * s, B, 1, 3, 1, 1)
    per_view = u(1 - 0.04 * s, 1 + 0.04 * s, B, N, 1, 1, 1)
    mean = images.mean(dim=(2, 3, 4), keepdim=True)
    x = (images - mean) * contrast + mean
    x = x.clamp(0, 1) ** gamma
    x = x * brightness * colour * per_view
    return x.clamp(0, 1)


#: ITU-R BT.601 luma, the weights of OpenCV's COLOR_RGB2GRAY (what slam_adapters.base.grey_image
#: and a grey KITTI camera give the network).
LUMA = (0.299, 0.587, 0.114)


def greyscale(images: torch.Tensor, generator: torch.Generator, prob: float) -> torch.Tensor:
    """images (B, N, 3, H, W) float in [0, 1] -> the same shape, each sample's views turned
    grey (luma replicated to 3 channels) with probability `prob`, the others unchanged."""
    if prob <= 0:
        return images
    B = images.shape[0]
    pick = torch.rand(B, generator=generator, device=images.device) < prob
    if not bool(pick.any()):
        return images
    w = torch.tensor(LUMA, dtype=images.dtype, device=images.device).view(1, 1, 3, 1, 1)
    grey = (images * w).sum(dim=2, keepdim=True).expand_as(images)
    return torch.where(pick.view(B, 1, 1, 1, 1), grey, images)
