"""Small building blocks shared by the AFNet modules.

Attribute names follow the released code's state-dict leaves (``conv``, ``bn``,
Sequential indices) so that the checkpoint maps onto them by prefix.
"""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn


class ConvBnReLU(nn.Module):
    """Conv (no bias) -> BatchNorm -> ReLU."""

    def __init__(self, cin: int, cout: int, kernel_size: int = 3, stride: int = 1, padding: int = 1):
        super().__init__()
        self.conv = nn.Conv2d(cin, cout, kernel_size, stride=stride, padding=padding, bias=False)
        self.bn = nn.BatchNorm2d(cout)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.relu(self.bn(self.conv(x)), inplace=True)


def up_conv_bn_relu(cin: int, cout: int) -> nn.Sequential:
    """2x transposed conv (3x3, no bias) -> BatchNorm -> ReLU: (B, cin, h, w) -> (B, cout, 2h, 2w)."""
    return nn.Sequential(
        nn.ConvTranspose2d(cin, cout, kernel_size=3, stride=2, padding=1, output_padding=1, bias=False),
        nn.BatchNorm2d(cout),
        nn.ReLU(inplace=True),
    )


def _conv(cin: int, cout: int, kernel_size: int) -> nn.Conv2d:
    # The release pads its 3x3 decoder convs by reflection.
    if kernel_size == 3:
        return nn.Conv2d(cin, cout, 3, padding=1, padding_mode="reflect")
    if kernel_size == 1:
        return nn.Conv2d(cin, cout, 1)
    raise ValueError(f"decoder kernel_size must be 1 or 3, got {kernel_size}")


class ConvElu(nn.Module):
    """Conv (1x1, or 3x3 reflection-padded) -> ELU."""

    def __init__(self, cin: int, cout: int, kernel_size: int):
        super().__init__()
        self.conv = _conv(cin, cout, kernel_size)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.elu(self.conv(x), inplace=True)


class ConvProjectElu(nn.Module):
    """Conv (1x1, or 3x3 reflection-padded) -> 1x1 projection -> ELU."""

    def __init__(self, cin: int, cout: int, kernel_size: int):
        super().__init__()
        self.conv = _conv(cin, cout, kernel_size)
        self.project = nn.Conv2d(cout, cout, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.elu(self.project(self.conv(x)), inplace=True)


class UNet(nn.Module):
    """The release's 2D hourglass head (channel mode v0, three 2x downsamplings).

    forward(x (B, cin, h, w)) -> (B, cout, h, w); h, w must be multiples of 8.
    Widths: width, width/2, width/4, width/8, with skip additions at each scale.
    """

    def __init__(self, cin: int, cout: int, width: int = 128, levels: int = 3):
        super().__init__()
        widths = [width, width // 2, width // 4, width // 8, width // 8][: levels + 1]
        self.conv0 = ConvBnReLU(cin, width)
        self.down = nn.ModuleList(
            nn.Sequential(ConvBnReLU(widths[i], widths[i + 1], stride=2), ConvBnReLU(widths[i + 1], widths[i + 1]))
            for i in range(levels)
        )
        self.up = nn.ModuleList(up_conv_bn_relu(widths[i + 1], widths[i]) for i in range(levels))
        self.prob = nn.Conv2d(width, cout, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        skips = [self.conv0(x)]
        for down in self.down:
            skips.append(down(skips[-1]))
        x = skips.pop()
        for i in range(len(self.up) - 1, -1, -1):
            x = skips[i] + self.up[i](x)
        return self.prob(x)
