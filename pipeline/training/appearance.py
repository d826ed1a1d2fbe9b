"""Appearance randomisation of synthetic samples, taken from real frames.

The generator's worlds share one renderer: one sky, one tone curve, noise-free and
sharp images. A network trained on them alone learns that look. `randomise` changes
each sample's look, the same way in every view of the sample (so the matching between
views still holds), with each change drawn independently per sample:

- colour statistics: each channel's mean and standard deviation moved towards those of
  a real frame drawn from `colour_reference` (Reinhard's transfer, in RGB, by a random
  amount), or, without a reference, a random colour cast and saturation;
- exposure: a gain of +- `exposure_ev` stops and a gamma;
- sky: the pixels with no depth in a dense-depth view (the generator's sky) replaced by
  a random vertical gradient, from overexposed white to blue-grey, as real skies vary;
- blur: a Gaussian of sigma up to `blur_sigma` px (defocus, motion);
- vignetting: a radial fall-off of up to `vignetting`;
- sensor noise: shot noise (proportional to sqrt of the signal) and read noise, drawn
  independently per view, as a real sensor's is.

KITTI's grey cameras are `AugmentConfig.grey_prob` (augment.greyscale), applied after.
Geometry is never touched: poses, intrinsics and depth stay valid.

Tensors: images (B, N, 3, H, W) float in [0, 1], sky (B, N, 1, H, W) bool (all False
where a view's depth is not dense, e.g. LiDAR or self-supervised real frames).
"""
from __future__ import annotations

import math

import numpy as np
import torch
import torch.nn.functional as F

from configs.train import AppearanceConfig


def colour_statistics(images: np.ndarray) -> np.ndarray:
    """images (F, H, W, 3) uint8 -> (F, 6) float32: per frame the mean and standard deviation
    of each channel in [0, 1] (R, G, B means, then R, G, B deviations)."""
    x = images.reshape(len(images), -1, 3).astype(np.float32) / 255.0
    return np.concatenate([x.mean(1), x.std(1)], axis=1).astype(np.float32)


def _u(gen: torch.Generator, lo: float, hi: float, *shape) -> torch.Tensor:
    return lo + (hi - lo) * torch.rand(*shape, generator=gen)


def _gaussian_blur(x: torch.Tensor, sigma: torch.Tensor) -> torch.Tensor:
    """x (M, C, H, W), sigma (M,) px -> blurred, a separable Gaussian per image."""
    radius = max(1, int(math.ceil(3 * float(sigma.max()))))
    t = torch.arange(-radius, radius + 1, dtype=x.dtype, device=x.device)
    k = torch.exp(-0.5 * (t[None] / sigma[:, None].clamp(min=1e-3)) ** 2)
    k = k / k.sum(1, keepdim=True)                                       # (M, 2r+1)
    M, C, H, W = x.shape
    y = x.reshape(1, M * C, H, W)
    kh = k.repeat_interleave(C, 0)[:, None, None, :]                     # (M*C, 1, 1, 2r+1)
    y = F.conv2d(F.pad(y, (radius, radius, 0, 0), mode="replicate"), kh, groups=M * C)
    y = F.conv2d(F.pad(y, (0, 0, radius, radius), mode="replicate"), kh.transpose(2, 3), groups=M * C)
    return y.reshape(M, C, H, W)


def randomise(images: torch.Tensor, sky: torch.Tensor, cfg: AppearanceConfig,
              generator: torch.Generator, reference: np.ndarray | None = None) -> torch.Tensor:
    """images (B, N, 3, H, W) in [0, 1], sky (B, N, 1, H, W) bool -> the same shape, each
    sample's look changed with probability cfg.prob (module docstring).

    reference: (R, 6) colour statistics of real frames (colour_statistics), or None.
    Draws from `generator` only, so a resumed run changes the same samples the same way.
    """
    if cfg.prob <= 0:
        return images
    B, N, _, H, W = images.shape
    gen = generator
    pick = torch.rand(B, generator=gen) < cfg.prob
    out = images.clone()
    for b in range(B):
        draws = torch.rand(6, generator=gen)  # which changes this sample gets (always drawn)
        if not bool(pick[b]):
            continue
        x = out[b]                                                        # (N, 3, H, W)
        s = sky[b].expand(N, 3, H, W)
        if cfg.sky_prob > 0 and bool(draws[0] < cfg.sky_prob) and bool(s.any()):
            rows = torch.linspace(0, 1, H).view(1, 1, H, 1)                # 0 top .. 1 bottom
            if bool(torch.rand(1, generator=gen) < 0.35):                 # washed out: near white
                top = _u(gen, 0.85, 1.0, 1).expand(3) * _u(gen, 0.97, 1.0, 3)
                bottom = (top * _u(gen, 0.95, 1.0, 1)).clamp(max=1)
            else:
                top = _u(gen, 0.35, 0.9, 1) * torch.stack([_u(gen, 0.75, 1.0, 1)[0], _u(gen, 0.85, 1.0, 1)[0],
                                                            torch.ones(())])
                bottom = (top + _u(gen, 0.0, 0.35, 1)).clamp(max=1)
            gradient = top.view(1, 3, 1, 1) + (bottom - top).view(1, 3, 1, 1) * rows
            x = torch.where(s, gradient.expand(N, 3, H, W), x)
        if bool(draws[1] < 0.8):  # colour statistics
            stats = torch.cat([x.mean(dim=(0, 2, 3)), x.std(dim=(0, 2, 3))])
            if reference is not None and len(reference):
                target = torch.from_numpy(reference[int(torch.randint(len(reference), (1,), generator=gen))])
                target = target * _u(gen, 0.9, 1.1, 6)                      # around the real frame
            else:
                cast = _u(gen, 0.85, 1.15, 3)
                target = torch.cat([stats[:3] * cast, stats[3:] * _u(gen, 0.8, 1.2, 1)])
            amount = float(_u(gen, 0.3, 1.0, 1))
            mu = stats[:3] + amount * (target[:3] - stats[:3])
            sd = stats[3:] + amount * (target[3:] - stats[3:])
            x = (x - stats[:3].view(1, 3, 1, 1)) / stats[3:].clamp(min=1e-3).view(1, 3, 1, 1)
            x = x * sd.view(1, 3, 1, 1) + mu.view(1, 3, 1, 1)
            # Saturation: towards or away from the luma.
            luma = (x * torch.tensor([0.299, 0.587, 0.114]).view(1, 3, 1, 1)).sum(1, keepdim=True)
            x = luma + (x - luma) * _u(gen, 0.6, 1.3, 1)
        if cfg.exposure_ev > 0:
            gain = 2.0 ** _u(gen, -cfg.exposure_ev, cfg.exposure_ev, 1)
            x = x.clamp(0, 1) ** _u(gen, 0.8, 1.25, 1) * gain
        if cfg.vignetting > 0 and bool(draws[2] < 0.5):
            yy, xx = torch.meshgrid(torch.linspace(-1, 1, H), torch.linspace(-1, 1, W), indexing="ij")
            r2 = (xx ** 2 + (yy * H / W) ** 2) / (1 + (H / W) ** 2)
            x = x * (1 - _u(gen, 0, cfg.vignetting, 1) * r2)
        if cfg.blur_sigma > 0 and bool(draws[3] < 0.5):
            x = _gaussian_blur(x, _u(gen, 0.3, cfg.blur_sigma, 1).expand(N))
        if cfg.noise_std > 0 and bool(draws[4] < 0.7):
            x = x.clamp(0, 1)
            read = _u(gen, 0, cfg.noise_std, 1)
            shot = _u(gen, 0, cfg.noise_std, 1)
            sd = (read ** 2 + shot ** 2 * x).sqrt()
            x = x + sd * torch.randn(x.shape, generator=gen)
        out[b] = x.clamp(0, 1)
    return out
