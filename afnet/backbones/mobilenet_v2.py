"""MobileNetV2 backbone (Sandler et al. 2018), the light AFNet variant of the paper.

Layer layout and key names as torchvision's ``mobilenet_v2().features`` (so
ImageNet weights import by name). Four scales are tapped at the ends of the
stride-4, 8, 16 and 32 stages: after ``features.3`` (24 ch), ``features.6``
(32 ch), ``features.13`` (96 ch) and ``features.18`` (the 1x1 conv to 1280 ch).
The classifier is left out.
"""
from __future__ import annotations

import torch
from torch import nn

# t (expansion), c (channels), n (repeats), s (stride of the first repeat)
_INVERTED_RESIDUAL_SETTING = (
    (1, 16, 1, 1),
    (6, 24, 2, 2),
    (6, 32, 3, 2),
    (6, 64, 4, 2),
    (6, 96, 3, 1),
    (6, 160, 3, 2),
    (6, 320, 1, 1),
)
#: Indices into ``features`` whose outputs are the 1/4, 1/8, 1/16, 1/32 scales.
_TAPS = (3, 6, 13, 18)


class ConvBNReLU6(nn.Sequential):
    """Conv (no bias) -> BatchNorm -> ReLU6; keys 0, 1 as torchvision."""

    def __init__(self, cin: int, cout: int, kernel_size: int = 3, stride: int = 1, groups: int = 1):
        super().__init__(
            nn.Conv2d(cin, cout, kernel_size, stride, (kernel_size - 1) // 2, groups=groups, bias=False),
            nn.BatchNorm2d(cout),
            nn.ReLU6(inplace=True),
        )


class InvertedResidual(nn.Module):
    """Expand 1x1 -> depthwise 3x3 -> linear 1x1 projection, residual when shapes allow."""

    def __init__(self, cin: int, cout: int, stride: int, expand_ratio: int):
        super().__init__()
        hidden = int(round(cin * expand_ratio))
        self.use_residual = stride == 1 and cin == cout
        layers: list[nn.Module] = []
        if expand_ratio != 1:
            layers.append(ConvBNReLU6(cin, hidden, kernel_size=1))
        layers += [
            ConvBNReLU6(hidden, hidden, stride=stride, groups=hidden),
            nn.Conv2d(hidden, cout, 1, 1, 0, bias=False),
            nn.BatchNorm2d(cout),
        ]
        self.conv = nn.Sequential(*layers)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x + self.conv(x) if self.use_residual else self.conv(x)


class MobileNetV2(nn.Module):
    """MobileNetV2 feature extractor giving four scales.

    forward(x (B, 3, H, W) normalised) -> [(B, 24, H/4, W/4), (B, 32, H/8, W/8),
    (B, 96, H/16, W/16), (B, 1280, H/32, W/32)].
    """

    def __init__(self, last_channel: int = 1280):
        super().__init__()
        layers: list[nn.Module] = [ConvBNReLU6(3, 32, stride=2)]
        cin = 32
        for t, c, n, s in _INVERTED_RESIDUAL_SETTING:
            for i in range(n):
                layers.append(InvertedResidual(cin, c, s if i == 0 else 1, t))
                cin = c
        layers.append(ConvBNReLU6(cin, last_channel, kernel_size=1))
        self.features = nn.Sequential(*layers)
        self.channels = (24, 32, 96, last_channel)
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out")
            elif isinstance(m, nn.BatchNorm2d):
                nn.init.ones_(m.weight)
                nn.init.zeros_(m.bias)

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        features = []
        for i, layer in enumerate(self.features):
            x = layer(x)
            if i in _TAPS:
                features.append(x)
        return features


def mobilenet_v2() -> MobileNetV2:
    return MobileNetV2()
