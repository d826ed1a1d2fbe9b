"""ORB features and the matching that the visual odometry sources share.

Matching is guided, never brute force: a query feature only meets the train
features inside a window around where it is expected (a stereo row band, or the
projection of a landmark under a predicted pose). Candidates come from a sort
by image row, so the cost grows with the number of candidate pairs, not N x M.
Hamming distances use numpy's popcount on the 256-bit descriptors.

Positions are (N, 2) float32 pixels (x right, y down); descriptors (N, 32) uint8.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from configs.poses import OrbFeatureConfig


@dataclass
class Features:
    """ORB keypoints of one image: xy (N, 2) float32 pixels, desc (N, 32) uint8,
    octave (N,) int pyramid level."""

    xy: np.ndarray
    desc: np.ndarray
    octave: np.ndarray

    def __len__(self) -> int:
        return len(self.xy)


class OrbExtractor:
    """ORB on a grid: FAST corners kept per cell (strongest first), then ORB descriptors.

    The grid spreads features over the image, which a pose solve needs far more
    than it needs the strongest corners of one textured patch.
    """

    def __init__(self, cfg: OrbFeatureConfig):
        self.cfg = cfg
        self.orb = cv2.ORB_create(nfeatures=cfg.n_features * 2, scaleFactor=cfg.scale_factor,
                                  nlevels=cfg.n_levels, edgeThreshold=cfg.edge_threshold,
                                  patchSize=cfg.edge_threshold, fastThreshold=cfg.fast_threshold)

    def detect(self, image: np.ndarray) -> Features:
        """ORB features of an (H, W) uint8 grey image."""
        kps = self.orb.detect(image, None)
        kps = self._spread(kps, image.shape)
        kps, desc = self.orb.compute(image, kps)
        if desc is None or not kps:
            return Features(np.zeros((0, 2), np.float32), np.zeros((0, 32), np.uint8),
                            np.zeros(0, np.int32))
        xy = np.array([k.pt for k in kps], dtype=np.float32)
        octave = np.array([k.octave for k in kps], dtype=np.int32)
        return Features(xy, desc, octave)

    def _spread(self, kps, shape) -> list:
        n = self.cfg.n_features
        if len(kps) <= n:
            return list(kps)
        w = shape[1]
        cell = self.cfg.grid_cell_px
        gx = max(1, int(np.ceil(w / cell)))
        xy = np.array([k.pt for k in kps], dtype=np.float32)
        resp = np.array([k.response for k in kps], dtype=np.float32)
        cid = (xy[:, 1] // cell).astype(np.int64) * gx + (xy[:, 0] // cell).astype(np.int64)
        # Rank every corner inside its cell by response, then take ranks 0, 1, 2, ... across
        # all cells until n are chosen: the grid is filled evenly, strongest first.
        order = np.lexsort((-resp, cid))
        cs = cid[order]
        start = np.r_[0, np.nonzero(np.diff(cs))[0] + 1]
        rank = np.arange(len(cs)) - np.repeat(start, np.diff(np.r_[start, len(cs)]))
        pick = order[np.lexsort((-resp[order], rank))[:n]]
        return [kps[i] for i in pick]


def hamming(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(P,) Hamming distances between rows of (P, 32) uint8 descriptor arrays."""
    x = np.bitwise_xor(a.view(np.uint64), b.view(np.uint64))
    return np.bitwise_count(x).sum(axis=1, dtype=np.int32)


def _pairs_in_rows(q_y: np.ndarray, t_y: np.ndarray, lo: np.ndarray, hi: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray]:
    """All (qi, ti) with q_y[qi] + lo[qi] <= t_y[ti] <= q_y[qi] + hi[qi]."""
    order = np.argsort(t_y, kind="stable")
    ys = t_y[order]
    a = np.searchsorted(ys, q_y + lo, side="left")
    b = np.searchsorted(ys, q_y + hi, side="right")
    counts = np.maximum(b - a, 0)
    total = int(counts.sum())
    if total == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    qi = np.repeat(np.arange(len(q_y)), counts)
    offsets = np.arange(total) - np.repeat(np.cumsum(counts) - counts, counts)
    ti = order[np.repeat(a, counts) + offsets]
    return qi, ti


def _best(qi: np.ndarray, ti: np.ndarray, dist: np.ndarray, max_distance: int, ratio: float
          ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One-to-one matches: each query's best candidate if it passes the distance and ratio
    tests, and each train feature kept only for its best query."""
    if qi.size == 0:
        return qi, ti, dist
    order = np.lexsort((dist, qi))
    qi, ti, dist = qi[order], ti[order], dist[order]
    first = np.r_[True, qi[1:] != qi[:-1]]
    idx = np.nonzero(first)[0]
    has_second = np.r_[idx[1:], len(qi)] - idx > 1
    second = np.where(has_second, dist[np.minimum(idx + 1, len(qi) - 1)], 256)
    best_d = dist[idx]
    ok = (best_d <= max_distance) & (best_d < ratio * second)
    qi, ti, dist = qi[idx[ok]], ti[idx[ok]], best_d[ok]
    # Keep each train feature for its closest query only.
    order = np.lexsort((dist, ti))
    qi, ti, dist = qi[order], ti[order], dist[order]
    first = np.r_[True, ti[1:] != ti[:-1]]
    return qi[first], ti[first], dist[first]


def match_stereo(left: Features, right: Features, max_disparity: float, row_tolerance: float,
                 max_distance: int, ratio: float) -> tuple[np.ndarray, np.ndarray]:
    """(left index, right index) of matches in a rectified pair: the right feature lies on
    the same row (+- row_tolerance px) and 0 < x_left - x_right <= max_disparity."""
    if len(left) == 0 or len(right) == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    tol = np.full(len(left), row_tolerance, np.float32)
    qi, ti = _pairs_in_rows(left.xy[:, 1], right.xy[:, 1], -tol, tol)
    d = left.xy[qi, 0] - right.xy[ti, 0]
    keep = (d > 0) & (d <= max_disparity) & (np.abs(left.octave[qi] - right.octave[ti]) <= 1)
    qi, ti = qi[keep], ti[keep]
    qi, ti, _ = _best(qi, ti, hamming(left.desc[qi], right.desc[ti]), max_distance, ratio)
    return qi, ti


def match_projected(pred_xy: np.ndarray, desc: np.ndarray, cur: Features,
                    radius: float | np.ndarray, max_distance: int, ratio: float
                    ) -> tuple[np.ndarray, np.ndarray]:
    """(query index, current index) of matches of descriptors `desc` expected at `pred_xy`
    (M, 2) within `radius` px (scalar or (M,)) of their prediction."""
    if len(pred_xy) == 0 or len(cur) == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    r = np.broadcast_to(np.asarray(radius, np.float32), (len(pred_xy),))
    qi, ti = _pairs_in_rows(pred_xy[:, 1].astype(np.float32), cur.xy[:, 1], -r, r)
    keep = np.abs(cur.xy[ti, 0] - pred_xy[qi, 0]) <= r[qi]
    qi, ti = qi[keep], ti[keep]
    qi, ti, _ = _best(qi, ti, hamming(desc[qi], cur.desc[ti]), max_distance, ratio)
    return qi, ti


def refine_disparity(left: np.ndarray, right: np.ndarray, xy: np.ndarray, disparity: np.ndarray,
                     half: int = 5, search: int = 2) -> np.ndarray:
    """Sub-pixel disparities (M,) of left points xy (M, 2) in a rectified pair, NaN where none.

    Zero-mean SAD of a (2 half + 1)^2 patch along the same row, at integer steps within
    `search` px of the guess, then a parabola through the best cost and its neighbours
    (as ORB-SLAM2 does). A minimum at the end of the search range is no match.
    """
    out = np.full(len(xy), np.nan)
    if len(xy) == 0:
        return out
    H, W = left.shape
    xi = np.round(xy[:, 0]).astype(np.int64)
    yi = np.round(xy[:, 1]).astype(np.int64)
    d0 = np.round(disparity).astype(np.int64)
    steps = np.arange(-search, search + 1)
    ok = ((yi - half >= 0) & (yi + half < H) & (xi - half >= 0) & (xi + half < W)
          & (xi - d0 - search - half >= 0) & (xi - d0 + search + half < W))
    idx = np.nonzero(ok)[0]
    if idx.size == 0:
        return out
    xi, yi, d0 = xi[idx], yi[idx], d0[idx]
    g = np.arange(-half, half + 1)
    rows = yi[:, None, None] + g[None, :, None]
    lp = left[rows, xi[:, None, None] + g[None, None, :]].astype(np.float32)
    lp -= lp.mean(axis=(1, 2), keepdims=True)
    xr = xi[:, None] - d0[:, None] - steps[None, :]
    rp = right[rows[:, None], xr[:, :, None, None] + g[None, None, None, :]].astype(np.float32)
    rp -= rp.mean(axis=(2, 3), keepdims=True)
    cost = np.abs(rp - lp[:, None]).sum(axis=(2, 3))
    j = np.argmin(cost, axis=1)
    inner = (j > 0) & (j < len(steps) - 1)
    jj = np.clip(j, 1, len(steps) - 2)
    r = np.arange(len(j))
    c0, c1, c2 = cost[r, jj - 1], cost[r, jj], cost[r, jj + 1]
    den = c0 - 2 * c1 + c2
    off = np.where(den > 0, 0.5 * (c0 - c2) / np.where(den > 0, den, 1.0), 0.0)
    good = inner & (den > 0) & (np.abs(off) < 1.0)
    d = d0 + steps[jj] + off + (xy[idx, 0] - xi)
    out[idx[good]] = d[good]
    return out


def unoccupied(candidates: np.ndarray, occupied: list[np.ndarray], shape: tuple[int, ...],
               cell: int = 4) -> np.ndarray:
    """(N,) bool: candidate pixels (N, 2) whose `cell`-pixel cell holds none of the
    `occupied` pixel arrays' points (a new feature there would duplicate a followed one)."""
    taken = np.zeros((shape[0] // cell + 1, shape[1] // cell + 1), bool)
    lim = [taken.shape[1] - 1, taken.shape[0] - 1]
    for used in occupied:
        c = np.clip(np.round(used / cell).astype(np.int64), 0, lim)
        taken[c[:, 1], c[:, 0]] = True
    c = np.clip(np.round(candidates / cell).astype(np.int64), 0, lim)
    return ~taken[c[:, 1], c[:, 0]]


def corner_ratio(image: np.ndarray, xy: np.ndarray, block: int = 7) -> np.ndarray:
    """(N,) smaller over larger eigenvalue of the structure tensor of the (H, W) grey or
    (H, W, 3) RGB uint8 `image` over a block x block window at the pixels xy (N, 2): near 0
    on a straight edge, where the motion along the edge cannot be tracked; near 1 at a corner
    or a blob."""
    grey = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
    H, W = grey.shape
    ev = cv2.cornerEigenValsAndVecs(grey, block, 3)
    px = np.clip(np.round(np.asarray(xy)).astype(int), 0, [W - 1, H - 1])
    l1, l2 = ev[px[:, 1], px[:, 0], 0], ev[px[:, 1], px[:, 0], 1]
    big = np.maximum(np.abs(l1), np.abs(l2))
    return np.where(big > 0, np.minimum(np.abs(l1), np.abs(l2)) / np.maximum(big, 1e-12), 0.0)
