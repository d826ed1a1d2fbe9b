"""The depth stage of a mapping run: AFNet on every frame with the run's poses.

`DepthStage.estimate(t)` gives the DepthResult of reference frame t with its
sources (afnet.sequence.select_sources: adjacent frames, or the nearest ones
at least the model's source_min_baseline away). Each frame's backbone and matching
features are computed once and kept while a later window can still use them, so
frames are encoded once even when the run starts in the middle (a resumed run).
Any order of calls is correct; increasing t is what keeps the cache small.

Images are resized to the network's size with the intrinsics scaled to match
(grey cameras replicated to three channels, as the released code feeds them).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np
import torch

from afmap_core.errors import DataError
from afmap_core.geometry import resize_image
from afnet.model import normalize_image
from afnet.pose_noise import perturb_extrinsics, setting_delta
from afnet.sequence import FeatureCache, camera_centre, reach_back, select_sources


@dataclass
class DepthFrame:
    """Depth of one reference frame as numpy (H, W) float32 arrays."""

    d_fuse: np.ndarray
    d_single: np.ndarray
    d_multi: np.ndarray
    M_single: np.ndarray
    M_multi: np.ndarray
    M_warp: np.ndarray


class DepthStage:
    """AFNet depth per frame with per-frame feature reuse.

    model: AFNet in eval mode. n_frames: the sequence length.
    image_of(t): (H0, W0) or (H0, W0, 3) uint8 image of frame t at its own size.
    K_image: (3, 3) intrinsics of those images. E_of(t): (4, 4) world-to-camera.
    """

    def __init__(self, model, n_frames: int, image_of: Callable[[int], np.ndarray],
                 K_image: np.ndarray, E_of: Callable[[int], np.ndarray]):
        self.model = model
        self.cfg = model.config
        self.n = n_frames
        self.num_sources = self.cfg.num_views - 1
        self.image_of = image_of
        self.E_of = E_of
        self.K_image = np.asarray(K_image, dtype=np.float64)
        self.size = (self.cfg.width, self.cfg.height)
        self.device = next(model.parameters()).device
        self._normalize = normalize_image
        self._cache = FeatureCache(model)
        self.K = None  # (3, 3) at the network's size, set by the first frame
        self._centres = None

    def network_image(self, t: int) -> tuple[np.ndarray, np.ndarray]:
        """(uint8 image at the network size, its (3, 3) K)."""
        img = self.image_of(t)
        return resize_image(img, self.K_image, self.size)

    def centres(self) -> np.ndarray:
        """(n, 3) camera centres in the world of every frame (from E_of)."""
        if self._centres is None:
            self._centres = np.stack([camera_centre(self.E_of(t)) for t in range(self.n)])
        return self._centres

    @property
    def encode_calls(self) -> int:
        """Frames encoded so far (each once while the calls go forward)."""
        return self._cache.encode_calls

    def _ensure(self, t: int) -> None:
        if t not in self._cache:
            img, K = self.network_image(t)
            self.K = K
            x = self._normalize(img, self.cfg.image_mean, self.cfg.image_std)
            self._cache.add(t, x, np.asarray(self.E_of(t), dtype=np.float64))

    @torch.inference_mode()
    def estimate(self, t: int, setting: str = "0", sign: int = 1) -> DepthFrame:
        """Depth of frame t. setting/sign: a pose-noise setting of the paper's
        benchmark (afnet.pose_noise: "0", "0.01", "0.025", "0.05", "ID") and the
        sample's half (+1: 1 + delta, -1: 1 - delta). Features are reused across
        settings: noise changes poses only, and ID reuses the reference's."""

        if not 0 <= t < self.n:
            raise DataError(f"frame {t} is outside the sequence 0..{self.n - 1}")
        centres = self.centres()
        b = self.cfg.source_min_baseline
        order = [t] + select_sources(t, centres, self.num_sources, b)[0]
        for j in order:
            self._ensure(j)
        # Frames before this serve no later window while the camera moves on (a frame
        # dropped too early is encoded again).
        self._cache.drop_before(min(order[1:] + [reach_back(t, centres, self.num_sources, b)]))
        delta = setting_delta(setting)
        if delta is None:  # ID: every source is the reference, with its pose
            order = [t] * len(order)
        images, E, features = self._cache.window(order)
        if delta:
            E = perturb_extrinsics(E, 1.0 + sign * delta)
        K4 = torch.eye(4, device=self.device)
        K4[:3, :3] = torch.as_tensor(self.K, dtype=torch.float32)
        r = self.model.forward_with_features(images, K4[None], E, features)
        a = lambda x: x[0, 0].float().cpu().numpy()
        return DepthFrame(a(r.d_fuse), a(r.d_single), a(r.d_multi), a(r.M_single),
                          a(r.M_multi), a(r.M_warp))
