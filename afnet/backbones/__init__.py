"""Backbones by name. Each gives four feature maps at 1/4, 1/8, 1/16, 1/32
resolution and exposes their widths as ``.channels``."""
from __future__ import annotations

from torch import nn

from .convnext import ConvNeXt, convnext_tiny
from .mobilenet_v2 import MobileNetV2, mobilenet_v2

_BACKBONES = {"convnext_tiny": convnext_tiny, "mobilenet_v2": mobilenet_v2}


def build_backbone(name: str) -> nn.Module:
    """Build a backbone by its config name ("convnext_tiny" | "mobilenet_v2")."""
    try:
        return _BACKBONES[name]()
    except KeyError:
        raise ValueError(f"unknown backbone {name!r}; known: {sorted(_BACKBONES)}") from None


__all__ = ["ConvNeXt", "MobileNetV2", "build_backbone", "convnext_tiny", "mobilenet_v2"]
