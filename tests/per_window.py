"""The tests' reference for windowed depth: every window encoded from scratch.

`run_per_window` feeds each window whole to `AFNet.forward` (the network encodes its
views itself), with the same windows (`select_sources`) and the same input
preparation (resize, normalise) as `afnet.sequence.SequenceDepthEstimator`, so that a
test can check that the estimator's feature reuse changes nothing but the time.
"""
from __future__ import annotations

from typing import Iterator

import numpy as np
import torch

from afmap_core.geometry import resize_image
from afnet.model import AFNet, DepthResult, normalize_image
from afnet.sequence import camera_centre, select_sources


@torch.inference_mode()
def run_per_window(model: AFNet, frames: list, K_image, num_sources: int | None = None,
                   min_baseline: float | None = None) -> Iterator[tuple[int, DepthResult]]:
    """(t, batched DepthResult of `model.forward`) for every frame t.

    frames: list of (uint8 image (H0, W0[, 3]), extrinsics (4, 4) world-to-camera);
    K_image: (3, 3) intrinsics of those images (or (4, 4)); the images are resized to the
    model's size. min_baseline: default the model's own (`AFNet.sources`).
    """
    model.eval()
    cfg = model.config
    num_sources = cfg.num_views - 1 if num_sources is None else num_sources
    min_baseline = model.sources.min_baseline if min_baseline is None else min_baseline
    device = next(model.parameters()).device
    K_image = np.asarray(K_image, dtype=np.float64)[:3, :3]
    inputs = []
    for image, _ in frames:
        img, K = resize_image(np.asarray(image), K_image, (cfg.width, cfg.height))
        inputs.append(normalize_image(img, cfg.image_mean, cfg.image_std))
    K4 = torch.eye(4)
    K4[:3, :3] = torch.as_tensor(K, dtype=torch.float32)
    K4 = K4[None].to(device)
    centres = [camera_centre(E) for _, E in frames]
    for t in range(len(frames)):
        order = [t] + select_sources(t, centres, num_sources, min_baseline)[0]
        images = torch.stack([inputs[j] for j in order])[None].to(device)
        extrinsics = torch.stack([torch.as_tensor(np.asarray(frames[j][1]), dtype=torch.float64)
                                  for j in order])[None].to(device)
        yield t, model(images, K4, extrinsics)
