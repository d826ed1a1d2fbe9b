"""Photometric augmentation of three-frame samples.

The same global change (brightness, contrast, gamma, colour balance) is applied
to every view of a sample, plus a small independent brightness change per view,
like the exposure changes between real frames. Geometry is never changed, so
poses and intrinsics stay valid.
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
