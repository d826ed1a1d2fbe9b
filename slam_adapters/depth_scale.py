"""Monocular scale from AFNet's single-view depth (orb-mono's `scale_policy: depth`).

At a keyframe, the network's single-view branch gives depth in metres from the image
alone (the image is its own window, as `afnet.sequence.single_view_depth` feeds
it: no poses reach the network); the keyframe's landmarks have depths in the map's unit.
The ratio of the two at each landmark's pixel is the map's scale (metres per map unit) up
to the network's error and the triangulation's; `scale_from_ratios` takes a robust median
(configs.poses.DepthScaleConfig says how).
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Callable

import numpy as np

from configs.poses import DepthScaleConfig
from slam_adapters.dense_flow import dense_points
from slam_adapters.features import corner_ratio


def _robust_log_median(r: np.ndarray, k: float) -> tuple[float, int]:
    """(median of r after dropping values more than k scaled MADs (at least 0.05) off it,
    values kept)."""
    med = float(np.median(r))
    mad = 1.4826 * float(np.median(np.abs(r - med)))
    keep = np.abs(r - med) <= k * max(mad, 0.05)
    return float(np.median(r[keep])), int(keep.sum())


def scale_from_ratios(net_depth: np.ndarray, map_depth: np.ndarray, cfg: DepthScaleConfig,
                      net_conf: np.ndarray | None = None,
                      far_limit_m: float = np.inf) -> tuple[float | None, int]:
    """(metres per map unit or None, landmarks used) from the network's depth (m), the
    map's depth (map units) and optionally the network's confidence of the same landmarks,
    all (N,). far_limit_m: network depth from which a pixel is the sky or the horizon.
    Fewer than `cfg.min_points` usable landmarks at any step: None.
    """
    d = np.asarray(net_depth, dtype=np.float64)
    z = np.asarray(map_depth, dtype=np.float64)
    c = None if net_conf is None else np.asarray(net_conf, dtype=np.float64)
    usable = np.isfinite(d) & np.isfinite(z) & (z > 0) & (d > 0) & (d < far_limit_m)
    if c is not None:
        usable &= np.isfinite(c)
    n = int(usable.sum())
    if n < cfg.min_points:
        return None, n
    r = np.full(len(d), np.nan)
    r[usable] = np.log(d[usable] / z[usable])
    # A first estimate from every usable landmark within the range by the network's depth,
    # then the selection by the map's own depth at the current scale.
    sel = usable & (d >= cfg.min_depth_m) & (d <= cfg.max_depth_m)
    if sel.sum() < cfg.min_points:
        sel = usable
    s, kept = _robust_log_median(r[sel], cfg.outlier_mad)
    for _ in range(cfg.iterations):
        zm = z * np.exp(s)
        sel = usable & (zm >= cfg.min_depth_m) & (zm <= cfg.max_depth_m)
        if sel.sum() < cfg.min_points:
            return None, int(sel.sum())
        before = s
        s, kept = _robust_log_median(r[sel], cfg.outlier_mad)
        if abs(s - before) < 1e-3:  # the selection no longer moves
            break
    if c is not None and cfg.confidence_quantile > 0:
        sure = sel & (c >= np.quantile(c[sel], cfg.confidence_quantile))
        if sure.sum() >= cfg.min_points:
            s, kept = _robust_log_median(r[sure], cfg.outlier_mad)
    return float(np.exp(s)), kept


def sample_bilinear(image: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """(N,) values of the (h, w) map `image` at pixel positions uv (N, 2) (pixel centres at
    integers); NaN outside."""
    h, w = image.shape
    u, v = uv[:, 0].astype(np.float64), uv[:, 1].astype(np.float64)
    inside = (u >= 0) & (u <= w - 1) & (v >= 0) & (v <= h - 1)
    u, v = np.clip(u, 0, w - 1), np.clip(v, 0, h - 1)
    u0 = np.minimum(np.floor(u).astype(int), w - 2)
    v0 = np.minimum(np.floor(v).astype(int), h - 2)
    fu, fv = u - u0, v - v0
    out = (image[v0, u0] * (1 - fu) * (1 - fv) + image[v0, u0 + 1] * fu * (1 - fv)
           + image[v0 + 1, u0] * (1 - fu) * fv + image[v0 + 1, u0 + 1] * fu * fv)
    return np.where(inside, out, np.nan)


@dataclass(frozen=True)
class KeyframeSample:
    """What one keyframe's scale came from: the points' pixels (N, 2) in the tracked image,
    their depth in the map (N,, map units; NaN where not trusted) and the network's there
    (N,, metres), whether they were dense points, and the scale (metres per map unit or None)."""

    index: int
    dense: bool
    xy: np.ndarray
    map_depth: np.ndarray
    net_depth: np.ndarray
    scale: float | None


class DepthScaler:
    """The keyframe scales of one run.

    model: AFNet in eval mode (`afnet.checkpoint.load_depth_model`). image_of(i):
    the (H, W) grey or (H, W, 3) RGB uint8 image of frame i of the tracked camera.
    K: its (3, 3) intrinsics at that size. `samples`: per keyframe measured, a KeyframeSample
    (what the scale was taken from: its points, map and network depths;
    benchmarks/RESULTS_poses.md's keyframe-by-keyframe comparison with the LiDAR reads them).
    """

    def __init__(self, cfg: DepthScaleConfig, model, image_of: Callable[[int], np.ndarray],
                 K: np.ndarray):
        self.cfg = cfg
        self.model = model
        self.image_of = image_of
        self.K = np.asarray(K, dtype=np.float64)
        self.size = (model.config.width, model.config.height)
        self.far_limit_m = cfg.far_limit * float(model.config.max_depth)
        self.calls = 0
        self.seconds = 0.0
        self.samples: list[KeyframeSample] = []

    def _network(self, img: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        from afnet.sequence import single_view_depth  # torch: only when the policy runs
        if not self.cfg.threads:
            return single_view_depth(self.model, img, self.K, self.size)
        import torch

        before = torch.get_num_threads()  # the process's setting is restored for the run
        torch.set_num_threads(self.cfg.threads)
        try:
            return single_view_depth(self.model, img, self.K, self.size)
        finally:
            torch.set_num_threads(before)

    def keyframe_scale(self, index: int, points_cam: np.ndarray, xy: np.ndarray,
                       earlier: tuple[np.ndarray, np.ndarray] | None = None
                       ) -> tuple[float | None, int]:
        """(metres per map unit or None, points used) of keyframe `index` from its
        landmarks' positions in its camera frame (N, 3, map units) and pixels (N, 2).

        earlier: (image of an earlier frame, T_earlier_keyframe (4, 4) in map units) for
        `points: dense` (slam_adapters.dense_flow); without it, or with fewer than
        min_points dense points, the landmarks are used."""
        dense, img = None, None
        if self.cfg.points == "dense" and earlier is not None:
            img = self.image_of(index)
            dense = dense_points(img, earlier[0], self.K, earlier[1], self.cfg.dense)
            if len(dense[0]) < self.cfg.min_points:
                dense = None
        if dense is None and len(points_cam) < self.cfg.min_points:
            return None, len(points_cam)
        img = self.image_of(index) if img is None else img
        H, W = img.shape[:2]
        t = time.perf_counter()
        depth, conf = self._network(img)
        self.calls += 1
        self.seconds += time.perf_counter() - t
        h, w = depth.shape
        sx, sy = w / W, h / H
        if dense is not None:
            xy, z = dense
        else:
            z = points_cam[:, 2].astype(np.float64)
            if self.cfg.min_corner_ratio > 0:  # edges: the map's depth there is not to be trusted
                z = np.where(corner_ratio(img, xy) >= self.cfg.min_corner_ratio, z, np.nan)
        uv = np.stack([sx * (xy[:, 0] + 0.5) - 0.5, sy * (xy[:, 1] + 0.5) - 0.5], axis=1)
        net = sample_bilinear(depth, uv)
        scale, used = scale_from_ratios(net, z, self.cfg, sample_bilinear(conf, uv),
                                        self.far_limit_m)
        self.samples.append(KeyframeSample(index, dense is not None, np.asarray(xy, np.float32),
                                           np.asarray(z, np.float64), net, scale))
        return scale, used
