"""Depth for every frame of a sequence, each frame's features computed once.

Frame t is the reference of its window and a source of its neighbours'
windows. The per-frame part of the network (backbone + matching feature,
`AFNet.encode`) depends on one image only, so `SequenceDepthEstimator` runs
it once per frame and keeps the last few frames' features in a small cache:
one backbone pass per frame instead of one per frame and window (three with
n = 3 views). Outputs equal those of `run_per_window`, which encodes every
window from scratch.

Windows (DESIGN.md): reference t with sources t-1 and t+1; at the ends of a
sequence the nearest frames on one side (t = 0: 1, 2; t = last: last-2, last-1).
With more sources, the nearest frames, nearer first, ties to the earlier frame.

With a minimum baseline (ModelConfig.source_min_baseline, `select_sources`),
frames whose camera centre is closer than that to the reference's are skipped:
the sources are the nearest frames on each side that far away, so a car that
slows down or stands still keeps the parallax its cost volume needs. Where too
few frames are that far away, the farthest remaining frames fill the window.
"""
from __future__ import annotations

import math
from collections import OrderedDict
from typing import Iterable, Iterator

import numpy as np
import torch

from afmap_core.errors import AfmapError
from afmap_core.geometry import resize_image

from .features import FrameFeatures
from .model import AFNet, DepthResult, normalize_image


def window_indices(t: int, num_frames: float, num_sources: int = 2) -> list[int]:
    """Source frame indices (ascending) of reference ``t`` in a sequence of ``num_frames``.

    num_frames may be math.inf (a stream whose end is not known yet).
    """
    if num_frames < num_sources + 1:
        raise AfmapError(f"a sequence of {num_frames} frames is too short for windows of "
                         f"{num_sources + 1} frames (reference + {num_sources} sources)")
    if not 0 <= t < num_frames:
        raise AfmapError(f"reference frame {t} outside the sequence 0..{num_frames - 1}")
    chosen: list[int] = []
    d = 1
    while len(chosen) < num_sources:
        for j in (t - d, t + d):
            if 0 <= j < num_frames and len(chosen) < num_sources:
                chosen.append(j)
        d += 1
    return sorted(chosen)


def select_sources(t: int, centres, num_sources: int = 2, min_baseline: float = 0.0,
                   complete: bool = True, first: int = 0) -> tuple[list[int], bool]:
    """Source frames of reference ``t`` given the camera centres of known frames.

    centres: (F, 3) world positions (metres) of frames 0..F-1. With min_baseline 0
    this is `window_indices(t, F)`. Otherwise frames nearer than min_baseline to
    frame t are skipped, and sides alternate (previous first) as in
    window_indices; where fewer than num_sources frames qualify, the farthest
    other frames fill in. complete=False says that frames after F-1 may still
    come (a stream); frames before `first` are not candidates (a stream that
    has let them go).

    Returns (sorted sources, final): final is False when frames yet to come
    could change the choice (only possible with complete=False).
    """
    c = np.asarray(centres, dtype=np.float64).reshape(-1, 3)
    n = len(c)
    if min_baseline <= 0 and first == 0:
        if not complete:
            chosen = window_indices(t, math.inf, num_sources)
            return chosen, chosen[-1] < n
        return window_indices(t, n, num_sources), True
    if complete and n < num_sources + 1:
        raise AfmapError(f"a sequence of {n} frames is too short for windows of "
                         f"{num_sources + 1} frames (reference + {num_sources} sources)")
    if not 0 <= t < n:
        raise AfmapError(f"reference frame {t} outside the known frames 0..{n - 1}")
    dist = np.linalg.norm(c - c[t], axis=1)
    far = dist >= min_baseline
    before = (first + np.flatnonzero(far[first:t])[::-1]).tolist()
    after = (t + 1 + np.flatnonzero(far[t + 1:])).tolist()
    chosen: list[int] = []
    final = True
    i = 0
    while len(chosen) < num_sources and (i < len(before) or i < len(after) or not complete):
        if i < len(before):
            chosen.append(before[i])
        if len(chosen) < num_sources:
            if i < len(after):
                chosen.append(after[i])
            elif not complete:
                final = False  # a later frame may still qualify on this side
                break
        i += 1
    if len(chosen) < num_sources:
        if not complete:
            final = False
        known = np.nan_to_num(dist, nan=-1.0)  # a frame without a pose comes last
        rest = sorted((j for j in range(first, n) if j != t and j not in chosen),
                      key=lambda j: (-known[j], abs(j - t), j))
        chosen += rest[:num_sources - len(chosen)]
    return sorted(chosen), final


def camera_centre(extrinsic) -> np.ndarray:
    """(3,) world position of a camera from its (4, 4) world-to-camera extrinsics."""
    if isinstance(extrinsic, torch.Tensor):
        extrinsic = extrinsic.detach().cpu().double().numpy()
    E = np.asarray(extrinsic, dtype=np.float64)
    R, tr = E[:3, :3], E[:3, 3]
    return -R.T @ tr


def reach_back(t: int, centres, num_sources: int, min_baseline: float, first: int = 0) -> int:
    """The earliest frame that the window of `t` or of a later reference can use when the
    camera keeps moving away from where it was: the num_sources-th nearest earlier frame
    at least min_baseline from frame t (or `first` while there are fewer)."""
    if min_baseline <= 0:
        return max(first, t - num_sources)
    c = np.asarray(centres, dtype=np.float64).reshape(-1, 3)
    dist = np.linalg.norm(c[first:t] - c[t], axis=1)
    far = first + np.flatnonzero(dist >= min_baseline)[::-1]
    return int(far[num_sources - 1]) if len(far) >= num_sources else first


class FeatureCache:
    """Per-frame network inputs and encoder features, kept while a window may use them.

    entries: t -> (image (3, H, W) normalised, extrinsics (4, 4) float64
    world-to-camera, FrameFeatures of `AFNet.encode`). Both the streaming
    `SequenceDepthEstimator` and the mapping run's random-access depth stage
    (pipeline.mapping.depth_stage) keep their frames here.
    """

    def __init__(self, model: AFNet):
        self.model = model
        self.device = next(model.parameters()).device
        self.entries: OrderedDict[int, tuple] = OrderedDict()
        #: Frames encoded so far, and the most frames held at once.
        self.encode_calls = 0
        self.peak = 0

    def __contains__(self, t: int) -> bool:
        return t in self.entries

    def __len__(self) -> int:
        return len(self.entries)

    def add(self, t: int, image, extrinsic) -> None:
        """Encode frame t: image (3, H, W) normalised, extrinsic (4, 4) world-to-camera."""
        image = torch.as_tensor(image, dtype=torch.float32, device=self.device)
        extrinsic = torch.as_tensor(extrinsic, dtype=torch.float64, device=self.device)
        self.encode_calls += 1
        self.entries[t] = (image, extrinsic, self.model.encode(image[None]))
        self.peak = max(self.peak, len(self.entries))

    def drop_before(self, t: int) -> None:
        """Forget frames before t (a later window reaches back no further)."""
        for j in [j for j in self.entries if j < t]:
            del self.entries[j]

    def window(self, order: list[int]) -> tuple[torch.Tensor, torch.Tensor, list[FrameFeatures]]:
        """(images (1, N, 3, H, W), extrinsics (1, N, 4, 4), features) of frames `order`,
        reference first; a frame may repeat (the ID setting)."""
        views = [self.entries[j] for j in order]
        return (torch.stack([v[0] for v in views])[None], torch.stack([v[1] for v in views])[None],
                [v[2] for v in views])


class SequenceDepthEstimator:
    """Streams depth over a sequence with per-frame feature reuse.

    model: an AFNet (put in eval mode here); K (4, 4) intrinsics at input
    resolution, the same for every frame. `run(frames)` takes an iterable of
    (image (3, H, W) normalised, extrinsics (4, 4) world-to-camera) and yields
    (t, DepthResult with batch 1) in frame order. Memory stays bounded: only the
    frames a pending window can still use are cached.
    """

    def __init__(self, model: AFNet, K: torch.Tensor, num_sources: int | None = None):
        self.model = model.eval()
        self.num_sources = num_sources if num_sources is not None else model.config.num_views - 1
        self.min_baseline = model.config.source_min_baseline
        self.device = next(model.parameters()).device
        self.K = torch.as_tensor(K, dtype=torch.float32, device=self.device).reshape(1, 4, 4)
        #: Frames encoded by the last run, and the most frames it held in its cache at once.
        self.encode_calls = 0
        self.peak_cached = 0

    def _infer(self, t: int, sources: list[int], cache: FeatureCache) -> DepthResult:
        images, extrinsics, views = cache.window([t] + sources)
        return self.model.forward_with_features(images, self.K, extrinsics, views)

    @torch.inference_mode()
    def run(self, frames: Iterable) -> Iterator[tuple[int, DepthResult]]:
        cache = FeatureCache(self.model)
        self.encode_calls = self.peak_cached = 0
        S, b = self.num_sources, self.min_baseline
        buffer = np.empty((64, 3))  # camera centres of the frames read, grown by doubling
        next_ref = first = 0
        n = 0
        for image, extrinsic in frames:
            cache.add(n, image, extrinsic)
            if n == len(buffer):
                buffer = np.concatenate((buffer, np.empty_like(buffer)))
            buffer[n] = camera_centre(extrinsic)
            self.encode_calls, self.peak_cached = cache.encode_calls, cache.peak
            n += 1
            centres = buffer[:n]
            while n >= S + 1 and next_ref < n:
                sources, final = select_sources(next_ref, centres, S, b, complete=False, first=first)
                if not final:
                    break
                yield next_ref, self._infer(next_ref, sources, cache)
                next_ref += 1
                if next_ref < n:
                    first = reach_back(next_ref, centres, S, b, first)
                    cache.drop_before(first)
        if n == 0:
            return
        if n < S + 1:
            raise AfmapError(f"a sequence of {n} frames is too short for windows of {S + 1} frames")
        centres = buffer[:n]
        for t in range(next_ref, n):
            sources, _ = select_sources(t, centres, S, b, first=first)
            yield t, self._infer(t, sources, cache)


@torch.inference_mode()
def run_per_window(model: AFNet, frames: list, K: torch.Tensor, num_sources: int | None = None
                   ) -> Iterator[tuple[int, DepthResult]]:
    """Reference path without reuse: each window encoded from scratch by ``model.forward``.

    frames: list of (image (3, H, W) normalised, extrinsics (4, 4)); yields (t, DepthResult).
    """
    model.eval()
    num_sources = num_sources if num_sources is not None else model.config.num_views - 1
    device = next(model.parameters()).device
    K = torch.as_tensor(K, dtype=torch.float32, device=device).reshape(1, 4, 4)
    centres = [camera_centre(f[1]) for f in frames]
    for t in range(len(frames)):
        order = [t] + select_sources(t, centres, num_sources, model.config.source_min_baseline)[0]
        images = torch.stack([torch.as_tensor(frames[j][0], dtype=torch.float32) for j in order])[None].to(device)
        extrinsics = torch.stack([torch.as_tensor(frames[j][1], dtype=torch.float64) for j in order])[None].to(device)
        yield t, model(images, K, extrinsics)


def single_view_depth(model: AFNet, image: np.ndarray, K_image: np.ndarray,
                      size: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """((h, w) float32 single-view depth in metres, (h, w) its confidence M_single in
    [0, 1]) of one uint8 image (H, W) grey or (H, W, 3) RGB with intrinsics K_image
    (3, 3) at its size, resized to the network size `size` = (w, h).

    The window is the image alone, repeated as its own sources with its own pose (the
    ID setting), so nothing but this image reaches the network; its one encoding is
    shared by the window's views (`FeatureCache`).
    """
    img, K = resize_image(image, K_image, size)
    cfg = model.config
    with torch.inference_mode():
        cache = FeatureCache(model)
        cache.add(0, normalize_image(img, cfg.image_mean, cfg.image_std), np.eye(4))
        images, E, features = cache.window([0] * cfg.num_views)
        K4 = torch.eye(4, device=cache.device)
        K4[:3, :3] = torch.as_tensor(K, dtype=torch.float32)
        r = model.forward_with_features(images, K4[None], E, features)
        return (r.d_single[0, 0].float().cpu().numpy(), r.M_single[0, 0].float().cpu().numpy())
