"""Fusion of the single-view and multi-view depths into d_fuse.

The paper's adaptive fusion (AF) module is not in the released code; it is
rebuilt here from the paper's description (Sec. 3.3):

- the source images are warped into the reference view with the multi-view
  depth d_m and the poses (`afnet.geometry.warp_images`);
- a warping-confidence map M_w = Conv(Concat(I_0, I'_1, ..., I'_{n-1}))
  judges where d_m and the poses agree with the images;
- d_fuse comes from d_s, d_m, M_s, M_m, M_w through two 2D convolutions.

Choices the paper leaves open, made here: both conv stacks are two 3x3 layers
with a ReLU between them; M_w ends in a sigmoid (a [0, 1] map); the fusion
convs predict a per-pixel weight w = sigmoid(.) and d_fuse = w d_m + (1 - w) d_s,
so d_fuse stays between the two depths (the paper's "select the most accurate
depth"); depths enter as log-depth normalised to [0, 1] over the depth range.
The paper states H/4 resolution for M_w and d_fuse; the released heads already
upsample both depths to input resolution, so fusion runs there and needs no
upsampler of its own. The warp uses d_m detached: M_w judges d_m, it does not
train it.

`RuleFusion` is a parameter-free alternative usable with the released weights
(which have no AF module): M_w = exp(-photometric error / scale), and the
multi-view depth is kept where M_m * M_w >= M_s, else the single-view depth.
`NoFusion` sets d_fuse = d_m (the released model's output) and reports the
same photometric M_w.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from .geometry import backproject_warp_grid


@dataclass
class FusionInputs:
    """What every fusion sees. Shapes at input resolution H x W, S = N - 1 sources.

    ref_image (B, 3, H, W) normalised; warped (B, S, 3, H, W) normalised sources
    warped with d_multi (zeros where invalid); valid (B, S, 1, H, W) bool;
    d_single, d_multi (B, 1, H, W) metres; M_single, M_multi (B, 1, H, W) in [0, 1].
    Optional context (None where a caller has none): K (B, 3, 3) float64 intrinsics
    at H x W; T_src_ref (B, S, 4, 4) float64; feat_single, feat_multi
    (B, C, H/4, W/4) the branches' depth features (the heads' 256-channel output in
    the paper, depth_feature_channels here).
    """

    ref_image: torch.Tensor
    warped: torch.Tensor
    valid: torch.Tensor
    d_single: torch.Tensor
    d_multi: torch.Tensor
    M_single: torch.Tensor
    M_multi: torch.Tensor
    K: torch.Tensor | None = None
    T_src_ref: torch.Tensor | None = None
    feat_single: torch.Tensor | None = None
    feat_multi: torch.Tensor | None = None


class PhotometricConsistency(nn.Module):
    """Parameter-free warping confidence: exp(-err / scale), 0 where no source is valid.

    err is, per pixel, the smallest over sources of the 3x3-averaged mean absolute
    difference of [0, 1] intensities (the minimum tolerates occlusion in one source).
    Returns (B, 1, H, W) in [0, 1].
    """

    def __init__(self, mean, std, scale: float):
        super().__init__()
        self.register_buffer("mean", torch.tensor(mean, dtype=torch.float32).view(1, 1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(std, dtype=torch.float32).view(1, 1, 3, 1, 1), persistent=False)
        self.scale = scale

    def forward(self, ref_image: torch.Tensor, warped: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
        B, S, C, H, W = warped.shape
        diff = ((warped - ref_image.unsqueeze(1)) * self.std).abs().mean(2)  # (B, S, H, W)
        validf = valid.squeeze(2).float()
        # Average only over valid pixels of the 3x3 window.
        num = F.avg_pool2d(diff * validf, 3, stride=1, padding=1)
        den = F.avg_pool2d(validf, 3, stride=1, padding=1)
        err = torch.where(validf > 0, num / den.clamp(min=1e-6), torch.full_like(num, math.inf))
        err = err.amin(1, keepdim=True)
        return torch.exp(-err / self.scale)


class AdaptiveFusion(nn.Module):
    """The paper's AF module (learned). forward(FusionInputs) -> (d_fuse, M_warp), each (B, 1, H, W)."""

    def __init__(self, num_views: int, hidden: int, min_depth: float, max_depth: float):
        super().__init__()
        self.warp_confidence = nn.Sequential(
            nn.Conv2d(3 * num_views, hidden, 3, padding=1), nn.ReLU(inplace=True), nn.Conv2d(hidden, 1, 3, padding=1),
        )
        self.blend = nn.Sequential(
            nn.Conv2d(5, hidden, 3, padding=1), nn.ReLU(inplace=True), nn.Conv2d(hidden, 1, 3, padding=1),
        )
        self.log_min = math.log(min_depth)
        self.log_span = math.log(max_depth) - math.log(min_depth)

    def _log_depth(self, d: torch.Tensor) -> torch.Tensor:
        return (torch.log(d.clamp(min=1e-3)) - self.log_min) / self.log_span

    def forward(self, x: FusionInputs) -> tuple[torch.Tensor, torch.Tensor]:
        views = torch.cat((x.ref_image, x.warped.flatten(1, 2)), 1)
        M_warp = torch.sigmoid(self.warp_confidence(views))
        guide = torch.cat((self._log_depth(x.d_single), self._log_depth(x.d_multi), x.M_single, x.M_multi, M_warp), 1)
        w = torch.sigmoid(self.blend(guide))
        return w * x.d_multi + (1 - w) * x.d_single, M_warp


def parallax(depth: torch.Tensor, K: torch.Tensor, T_src_ref: torch.Tensor, step: float = 0.1) -> torch.Tensor:
    """How far a pixel's match moves, in pixels, when its depth grows by ``step`` (relative).

    depth (B, 1, H, W) metres, K (B, 3, 3) at H x W, T_src_ref (B, S, 4, 4). Returns
    (B, 1, H, W): log(1 + the largest such shift over the sources), 0 where no source
    sees the pixel. Small values mark where a cost volume cannot tell depths apart
    (near the epipole, far away, short baselines).
    """
    B, _, H, W = depth.shape
    scale = torch.tensor([(W - 1) / 2.0, (H - 1) / 2.0], device=depth.device, dtype=depth.dtype)
    best = torch.zeros_like(depth)
    for s in range(T_src_ref.shape[1]):
        g0, v0 = backproject_warp_grid(depth, K, T_src_ref[:, s])
        g1, v1 = backproject_warp_grid(depth * (1 + step), K, T_src_ref[:, s])
        shift = ((g1 - g0) * scale).norm(dim=-1).unsqueeze(1) * (v0 & v1)
        best = torch.maximum(best, shift)
    return torch.log1p(best)


class GuidedFusion(nn.Module):
    """The AF module given more to judge by. forward(FusionInputs) -> (d_fuse, M_warp).

    As `AdaptiveFusion` (learned M_w from the warped sources; per-pixel weight
    w = sigmoid(.), d_fuse = w d_m + (1 - w) d_s), but the weight net also sees
    the reference image, the parameter-free photometric error of the warp, the
    branches' disagreement |log d_s - log d_m|, the parallax of d_m (`parallax`:
    how well the poses can resolve depth at each pixel) and, with
    ``use_features``, the branches' depth features (detached, reduced by a 1x1
    conv, upsampled from H/4). Its three 3x3 layers are dilated 1, 2, 4 (a 15 px
    receptive field). Needs FusionInputs.K and T_src_ref (and the features).

    A window with no baseline (every source's camera centre within
    ``NO_BASELINE_M`` of the reference's: identity poses, a car standing still)
    resolves no depth by matching whatever the images show, so there the fused
    depth is the single-view depth (w = 0), by rule rather than learned.
    """

    #: Source-to-reference camera distance (m) below which a source adds no parallax.
    NO_BASELINE_M = 1e-3

    def __init__(self, config, use_features: bool = True):
        super().__init__()
        hidden = config.fusion_channels
        self.warp_confidence = nn.Sequential(
            nn.Conv2d(3 * config.num_views, hidden, 3, padding=1), nn.ReLU(inplace=True),
            nn.Conv2d(hidden, 1, 3, padding=1),
        )
        self.photometric = PhotometricConsistency(config.image_mean, config.image_std, config.photometric_scale)
        self.use_features = use_features
        cues = 11
        if use_features:
            self.reduce = nn.Conv2d(2 * config.depth_feature_channels, hidden, 1)
            cues += hidden
        self.blend = nn.Sequential(
            nn.Conv2d(cues, hidden, 3, padding=1), nn.ReLU(inplace=True),
            nn.Conv2d(hidden, hidden, 3, padding=2, dilation=2), nn.ReLU(inplace=True),
            nn.Conv2d(hidden, hidden, 3, padding=4, dilation=4), nn.ReLU(inplace=True),
            nn.Conv2d(hidden, 1, 1),
        )
        self.log_min = math.log(config.min_depth)
        self.log_span = math.log(config.max_depth) - math.log(config.min_depth)

    def _log_depth(self, d: torch.Tensor) -> torch.Tensor:
        return (torch.log(d.clamp(min=1e-3)) - self.log_min) / self.log_span

    def forward(self, x: FusionInputs) -> tuple[torch.Tensor, torch.Tensor]:
        if x.K is None or x.T_src_ref is None or (self.use_features and x.feat_single is None):
            raise ValueError("GuidedFusion needs FusionInputs.K, T_src_ref and the branch features")
        views = torch.cat((x.ref_image, x.warped.flatten(1, 2)), 1)
        M_warp = torch.sigmoid(self.warp_confidence(views))
        ls, lm = self._log_depth(x.d_single), self._log_depth(x.d_multi)
        M_photo = self.photometric(x.ref_image, x.warped, x.valid)
        par = parallax(x.d_multi.detach(), x.K, x.T_src_ref)
        cues = [ls, lm, x.M_single, x.M_multi, M_warp, M_photo, (ls - lm).abs() * 10, par, x.ref_image]
        if self.use_features:
            feats = torch.cat((x.feat_single, x.feat_multi), 1).detach()
            cues.append(F.interpolate(self.reduce(feats), size=x.d_multi.shape[-2:], mode="bilinear",
                                      align_corners=False))
        w = torch.sigmoid(self.blend(torch.cat(cues, 1)))
        # A source's camera centre in the reference frame is -R^T t, whose length is |t|.
        baseline = x.T_src_ref[..., :3, 3].norm(dim=-1).amax(dim=1)  # (B,) metres
        w = w * (baseline >= self.NO_BASELINE_M).to(w.dtype).view(-1, 1, 1, 1)
        return w * x.d_multi + (1 - w) * x.d_single, M_warp


class RuleFusion(nn.Module):
    """Parameter-free fusion: keep d_multi where M_multi * M_warp >= M_single, else d_single."""

    def __init__(self, photometric: PhotometricConsistency):
        super().__init__()
        self.photometric = photometric

    def forward(self, x: FusionInputs) -> tuple[torch.Tensor, torch.Tensor]:
        M_warp = self.photometric(x.ref_image, x.warped, x.valid)
        use_multi = x.M_multi * M_warp >= x.M_single
        return torch.where(use_multi, x.d_multi, x.d_single), M_warp


class NoFusion(nn.Module):
    """d_fuse = d_multi (the released model's output); M_warp from the photometric check."""

    def __init__(self, photometric: PhotometricConsistency):
        super().__init__()
        self.photometric = photometric

    def forward(self, x: FusionInputs) -> tuple[torch.Tensor, torch.Tensor]:
        return x.d_multi, self.photometric(x.ref_image, x.warped, x.valid)


def build_fusion(config) -> nn.Module:
    """The fusion named by ``config.fusion`` ("af" | "guided" | "rule" | "none") for a ModelConfig."""
    if config.fusion == "af":
        return AdaptiveFusion(config.num_views, config.fusion_channels, config.min_depth, config.max_depth)
    if config.fusion == "guided":
        return GuidedFusion(config)
    photometric = PhotometricConsistency(config.image_mean, config.image_std, config.photometric_scale)
    if config.fusion == "rule":
        return RuleFusion(photometric)
    return NoFusion(photometric)
