"""Per-frame features: the backbone pyramid and the matching feature (1/4 or 1/2 resolution).

Everything in `FrameFeatures` depends on one image only, which is what lets a
sequence compute it once per frame and reuse it while the frame serves as a
source for its neighbours (see `afnet.sequence`).
"""
from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from .layers import ConvBnReLU, up_conv_bn_relu

#: Hidden width of the matching feature's last 3x3 conv (fixed in the release).
_MATCHING_HIDDEN = 64
#: Width of the image stem and of the 1/2-resolution step (matching_scale 2).
_STEM_CHANNELS = 16


@dataclass
class FrameFeatures:
    """Features of M images.

    matching: (M, Cm, H/s, W/s), the feature the cost volume is built from (s: the model's
        matching_scale, 4 or 2).
    pyramid: backbone maps (M, C0, H/4, W/4), (M, C1, H/8, W/8), (M, C2, H/16, W/16),
        (M, C3, H/32, W/32); the single-view decoder reads the reference's.
    """

    matching: torch.Tensor
    pyramid: tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]

    def __len__(self) -> int:
        return self.matching.shape[0]

    def select(self, index) -> "FrameFeatures":
        """Rows `index` (an int keeps the batch dim, a slice or index tensor selects)."""
        if isinstance(index, int):
            index = slice(index, index + 1)
        return FrameFeatures(self.matching[index], tuple(p[index] for p in self.pyramid))

    @staticmethod
    def cat(items: list["FrameFeatures"]) -> "FrameFeatures":
        """Concatenate along the batch dim."""
        if len(items) == 1:
            return items[0]
        return FrameFeatures(
            torch.cat([f.matching for f in items]),
            tuple(torch.cat([f.pyramid[i] for f in items]) for i in range(4)),
        )


class MatchingFeatures(nn.Module):
    """Top-down pyramid fusing the backbone scales into the matching feature.

    forward(pyramid [C0@1/4, C1@1/8, C2@1/16, C3@1/32], images (M, 3, H, W) normalised)
    -> (M, Cm, H/s, W/s), s = scale.
    Each step upsamples 2x by transposed conv, concatenates the finer backbone map,
    convolves and adds that map back (residual), as the release's FeatureNet. With
    scale 2 one more step goes to 1/2 onto a stem of two 3x3 convolutions on the image
    (the backbones have no map at 1/2 that both share); the images are read only then.
    """

    def __init__(self, channels: tuple[int, int, int, int], matching_channels: int = 32, scale: int = 4):
        super().__init__()
        if scale not in (2, 4):
            raise ValueError(f"matching scale must be 4 or 2, got {scale}")
        self.scale = scale
        c0, c1, c2, c3 = channels
        last_in = c0
        if scale == 2:
            self.stem = nn.Sequential(ConvBnReLU(3, _STEM_CHANNELS, stride=2), ConvBnReLU(_STEM_CHANNELS, _STEM_CHANNELS))
            self.up_0 = up_conv_bn_relu(c0, _STEM_CHANNELS)
            self.conv_half = ConvBnReLU(2 * _STEM_CHANNELS, _STEM_CHANNELS)
            last_in = _STEM_CHANNELS
        self.up_3 = up_conv_bn_relu(c3, c2)
        self.conv_2 = ConvBnReLU(2 * c2, c2)
        self.up_2 = up_conv_bn_relu(c2, c1)
        self.conv_1 = ConvBnReLU(2 * c1, c1)
        self.up_1 = up_conv_bn_relu(c1, c0)
        self.conv_0 = ConvBnReLU(2 * c0, c0)
        self.lastconv = nn.Sequential(
            nn.Sequential(nn.Conv2d(last_in, _MATCHING_HIDDEN, 3, padding=1, bias=False),
                          nn.BatchNorm2d(_MATCHING_HIDDEN)),
            nn.ReLU(inplace=True),
            nn.Conv2d(_MATCHING_HIDDEN, matching_channels, 1, bias=False),
        )

    def forward(self, pyramid: list[torch.Tensor], images: torch.Tensor | None = None) -> torch.Tensor:
        f0, f1, f2, f3 = pyramid
        x = self.conv_2(torch.cat((self.up_3(f3), f2), 1)) + f2
        x = self.conv_1(torch.cat((self.up_2(x), f1), 1)) + f1
        x = self.conv_0(torch.cat((self.up_1(x), f0), 1)) + f0
        if self.scale == 2:
            if images is None:
                raise ValueError("a matching feature at 1/2 needs the images")
            s = self.stem(images)
            x = self.conv_half(torch.cat((self.up_0(x), s), 1)) + s
        return self.lastconv(x)
