"""Dynamic-object regions of real sequences: the paper's supplementary recipe.

Synthetic sequences carry true dynamic masks (dynamic_2/, dynamic_3/). For real
data the paper (supplementary, "Dynamic object region mask") starts from
instance masks of classes that may move (cars, pedestrians, bicycles, ...),
warps the previous and the next image into the current one, and keeps the
instance pixels whose SSIM similarity to the current image is below 0.7: what
moved does not warp onto itself.

Here the warping depth is the ground truth where it exists and the prediction
elsewhere (LiDAR ground truth is sparse), the poses are the run's, and the SSIM
of the two neighbours is averaged per pixel (a pixel only one neighbour sees
takes that one's). SSIM uses grey images in [0, 1] and a 7x7 box window.
"""
from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F

from afnet.geometry import warp_images

SSIM_THRESHOLD = 0.7


def ssim_map(a: torch.Tensor, b: torch.Tensor, window: int = 7) -> torch.Tensor:
    """Per-pixel SSIM of (B, 1, H, W) images in [0, 1] -> (B, 1, H, W)."""
    c1, c2 = 0.01 ** 2, 0.03 ** 2
    pad = window // 2
    pool = lambda x: F.avg_pool2d(F.pad(x, (pad,) * 4, mode="reflect"), window, 1)
    mu_a, mu_b = pool(a), pool(b)
    var_a = pool(a * a) - mu_a ** 2
    var_b = pool(b * b) - mu_b ** 2
    cov = pool(a * b) - mu_a * mu_b
    return ((2 * mu_a * mu_b + c1) * (2 * cov + c2)) / ((mu_a ** 2 + mu_b ** 2 + c1) * (var_a + var_b + c2))


def _grey(img: np.ndarray) -> torch.Tensor:
    g = img.astype(np.float32) / 255.0
    if g.ndim == 3:
        g = g @ np.array([0.299, 0.587, 0.114], np.float32)
    return torch.from_numpy(np.ascontiguousarray(g))[None, None]


def dynamic_region_mask(reference: np.ndarray, sources: list[np.ndarray],
                        T_src_ref: list[np.ndarray], K: np.ndarray, depth: np.ndarray,
                        instances: np.ndarray, threshold: float = SSIM_THRESHOLD) -> np.ndarray:
    """(H, W) bool: instance pixels whose warped neighbours disagree with the reference.

    reference, sources: (H, W) or (H, W, 3) uint8 images of one camera; T_src_ref:
    (4, 4) reference-to-source transforms; K (3, 3); depth (H, W) metres of the
    reference (0 where unknown: such pixels are never dynamic); instances (H, W)
    bool or integer ids (non-zero = may move).
    """

    ref = _grey(reference)
    d = torch.from_numpy(np.asarray(depth, np.float32))[None, None]
    Kt = torch.from_numpy(np.asarray(K, np.float32))[None]
    score = torch.zeros_like(ref)
    count = torch.zeros_like(ref)
    for src, T in zip(sources, T_src_ref):
        s = _grey(src)[:, None]
        warped, valid = warp_images(s, d, Kt, torch.from_numpy(np.asarray(T, np.float32))[None, None])
        v = (valid[:, 0] & (d > 0)).float()
        score += ssim_map(ref, warped[:, 0]) * v
        count += v
    seen = count > 0
    mean = torch.where(seen, score / count.clamp(min=1), torch.ones_like(score))
    mask = (mean < threshold) & seen
    return mask[0, 0].numpy() & (np.asarray(instances) != 0)
