"""Synthetic inputs for tests and benchmarks: a camera driving forward, random images.

Nothing here is a model of real data; it gives valid shapes, intrinsics and
poses so that the network and its checks can be exercised without a dataset.
"""
from __future__ import annotations

import torch

from configs.model import ModelConfig


def tiny_config(**overrides) -> ModelConfig:
    """A MobileNetV2 AFNet narrow enough for a forward pass well under a second at 64x128."""
    options = dict(backbone="mobilenet_v2", num_depth_bins=16, num_anchors=32, matching_channels=8,
                   decoder_channels=(16, 32, 64), exchange_channels=16, head_channels=32,
                   depth_feature_channels=32, fusion="af", height=64, width=128)
    options.update(overrides)
    return ModelConfig(**options)


def pinhole_intrinsics(height: int, width: int, batch: int = 1) -> torch.Tensor:
    """(batch, 4, 4) intrinsics with KITTI's field of view (f = 0.58 W) and a centred principal point."""
    f = 0.58 * width
    K = torch.tensor([[f, 0, width / 2, 0], [0, f, height / 2, 0], [0, 0, 1, 0], [0, 0, 0, 1]])
    return K.expand(batch, 4, 4).clone()


def forward_motion_extrinsics(num_frames: int, step: float = 0.8, drift: float = 0.05) -> torch.Tensor:
    """(num_frames, 4, 4) float64 world-to-camera of a camera moving ``step`` m per frame along +z."""
    E = torch.eye(4, dtype=torch.float64).repeat(num_frames, 1, 1)
    for i in range(num_frames):
        E[i, 2, 3] = -step * i
        E[i, 0, 3] = -drift * i
    return E


def synthetic_window(height: int, width: int, batch: int = 1, seed: int = 0):
    """(images (B, 3, 3, H, W) random normal, K (B, 4, 4), extrinsics (B, 3, 4, 4)): reference t, sources t-1, t+1."""
    g = torch.Generator().manual_seed(seed)
    images = torch.randn(batch, 3, 3, height, width, generator=g)
    E = forward_motion_extrinsics(3)[[1, 0, 2]]
    return images, pinhole_intrinsics(height, width, batch), E.expand(batch, 3, 4, 4).clone()
