"""Decoders and heads of the two depth branches.

Both branches share the same shape: a top-down `DepthDecoder` over four scales
(backbone maps for the single-view branch, multi-scale cost features for the
multi-view branch), a residual feature exchange with the other branch, a
`UNet` head giving depth features plus a confidence channel, and a soft-argmax
`AnchorRegressor` over log-spaced anchors. `DepthUpsampler` (shared by both
branches in the release) lifts the 1/4-resolution depth to input resolution.
"""
from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from .layers import ConvBnReLU, ConvElu, ConvProjectElu, UNet


class CostPyramid(nn.Module):
    """Multi-scale cost features from [matching feature, reduced cost] at 1/4 res.

    forward((B, Cm + D, h, w)) -> [(B, c0, h, w), (B, c1, h/2, w/2), (B, c2, h/4, w/4), (B, c3, h/8, w/8)]
    with (c0, c1, c2, c3) the backbone widths, so both decoders see alike inputs.
    """

    def __init__(self, cin: int, channels: tuple[int, int, int, int]):
        super().__init__()
        c0, c1, c2, c3 = channels
        self.conv_fusion_1 = nn.Sequential(ConvBnReLU(cin, c0), ConvBnReLU(c0, c0))
        self.down_sample_2 = ConvBnReLU(c0, c1, stride=2)
        self.down_sample_3 = ConvBnReLU(c1, c2, stride=2)
        self.down_sample_4 = ConvBnReLU(c2, c3, stride=2)

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        x0 = self.conv_fusion_1(x)
        x1 = self.down_sample_2(x0)
        x2 = self.down_sample_3(x1)
        return [x0, x1, x2, self.down_sample_4(x2)]


class DecoderStage(nn.Module):
    """Reduce channels, upsample 2x (nearest), concatenate the skip, fuse."""

    def __init__(self, cin: int, skip: int, cout: int, kernel_size: int):
        super().__init__()
        self.reduce = ConvElu(cin, cout, kernel_size)
        self.fuse = ConvProjectElu(cout + skip, cout, kernel_size)

    def forward(self, x: torch.Tensor, skip: torch.Tensor) -> torch.Tensor:
        x = F.interpolate(self.reduce(x), scale_factor=2, mode="nearest")
        return self.fuse(torch.cat((x, skip), 1))


class DepthDecoder(nn.Module):
    """Top-down decoder: [(B, c0, h, w) .. (B, c3, h/8, w/8)] -> (B, d0, h, w).

    ``out_channels`` (d0, d1, d2) are the stage outputs at 1/4, 1/8, 1/16 input
    resolution (released: 64, 128, 256). The coarsest stage uses 1x1 convs, the
    others reflection-padded 3x3 convs, as in the release.
    """

    def __init__(self, in_channels: tuple[int, int, int, int], out_channels: tuple[int, int, int]):
        super().__init__()
        c0, c1, c2, c3 = in_channels
        d0, d1, d2 = out_channels
        self.stages = nn.ModuleList([
            DecoderStage(c3, c2, d2, kernel_size=1),
            DecoderStage(d2, c1, d1, kernel_size=3),
            DecoderStage(d1, c0, d0, kernel_size=3),
        ])

    def forward(self, feats: list[torch.Tensor]) -> torch.Tensor:
        x = feats[3]
        for stage, skip in zip(self.stages, (feats[2], feats[1], feats[0])):
            x = stage(x, skip)
        return x


class AnchorRegressor(nn.Module):
    """Soft-argmax depth over A anchors: (B, F, h, w) -> logits (B, A, h, w) -> depth (B, 1, h, w)."""

    def __init__(self, cin: int, num_anchors: int):
        super().__init__()
        self.layers = nn.Sequential(
            nn.Conv2d(cin, num_anchors, 3, padding=1),
            nn.BatchNorm2d(num_anchors),
            nn.ReLU(inplace=True),
            nn.Conv2d(num_anchors, num_anchors, 1),
        )

    def forward(self, x: torch.Tensor, anchors: torch.Tensor) -> torch.Tensor:
        prob = self.layers(x).softmax(dim=1)
        # Expectation over anchors as one matrix-vector product per image.
        return torch.einsum("bahw,a->bhw", prob, anchors).unsqueeze(1)


class DepthBranch(nn.Module):
    """One branch after its decoder input: decode, exchange, head, regress.

    decode(feats) -> (B, d0, h, w); `exchange` maps [multi, single, c0 backbone]
    features (B, 2 d0 + c0, h, w) to a residual (B, d0, h, w);
    predict(x, anchors) -> depth (B, 1, h, w) metres, raw confidence (B, 1, h, w),
    depth features (B, F, h, w).
    """

    def __init__(self, in_channels: tuple[int, int, int, int], decoder_channels: tuple[int, int, int],
                 exchange_channels: int, head_channels: int, depth_feature_channels: int, num_anchors: int):
        super().__init__()
        d0 = decoder_channels[0]
        self.decoder = DepthDecoder(in_channels, decoder_channels)
        self.exchange = nn.Sequential(
            nn.Conv2d(in_channels[0] + 2 * d0, exchange_channels, 3, padding=1),
            nn.Conv2d(exchange_channels, d0, 1),
        )
        self.head = UNet(d0, depth_feature_channels + 1, width=head_channels)
        self.regressor = AnchorRegressor(depth_feature_channels, num_anchors)

    def predict(self, x: torch.Tensor, anchors: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        out = self.head(x)
        depth_feat, conf = out[:, :-1], out[:, -1:]
        return self.regressor(depth_feat, anchors), conf, depth_feat


def _unit_meshgrid(h: int, w: int, like: torch.Tensor) -> torch.Tensor:
    """(2, h, w): u then v, each linspace(0, 1) over the map (the release's meshgrid)."""
    v, u = np.meshgrid(np.linspace(0, 1, h), np.linspace(0, 1, w), indexing="ij")
    return torch.from_numpy(np.stack((u, v))).to(like)


class DepthUpsampler(nn.Module):
    """Learned 4x upsampling: depth (B, 1, h, w) + depth features (B, F, h, w) -> (B, 1, 4h, 4w).

    Nearest-upsampled depth plus 0.1 x a small conv net's correction, the net
    seeing the depth, a unit (u, v) meshgrid and the depth features.
    """

    def __init__(self, depth_feature_channels: int, hidden: int = 16):
        super().__init__()
        self.layers = nn.Sequential(
            nn.Conv2d(1 + 2 + depth_feature_channels, hidden, 3, padding=1),
            nn.BatchNorm2d(hidden),
            nn.ReLU(),
            nn.Conv2d(hidden, hidden, 3, padding=1),
            nn.Upsample(scale_factor=4, mode="nearest"),
            nn.Conv2d(hidden, hidden, 3, padding=1),
            nn.ReLU(),
            nn.Conv2d(hidden, 1, 1),
        )

    def forward(self, depth: torch.Tensor, depth_feat: torch.Tensor) -> torch.Tensor:
        B, _, h, w = depth.shape
        mesh = _unit_meshgrid(h, w, depth).unsqueeze(0).expand(B, -1, -1, -1)
        correction = self.layers(torch.cat((depth, mesh, depth_feat), 1))
        return F.interpolate(depth, scale_factor=4, mode="nearest") + 0.1 * correction
