"""The local map of a visual odometry run: world landmarks seen from a window of keyframes.

Landmarks live in the world frame with an id; each keyframe record keeps its pose
`T_w_c` and which landmarks it saw where. `adjust` runs the windowed bundle
adjustment over the records in the window (the oldest `n_fixed` held still, which
fixes the gauge, and for a monocular map the scale) and drops observations that
stay far off afterwards. Memory stays bounded: records leave the window and
landmarks no record sees are forgotten.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from slam_adapters.bundle_adjustment import bundle_adjust
from slam_adapters.rotations import invert


@dataclass
class KeyframeRecord:
    """index: frame number; T_w_c (4, 4); ids (M,) landmark ids; xy (M, 2) their pixels."""

    index: int
    T_w_c: np.ndarray
    ids: np.ndarray
    xy: np.ndarray


class LocalMap:
    def __init__(self, window: int):
        self.window = window
        self.X: dict[int, np.ndarray] = {}
        self.desc: dict[int, np.ndarray] = {}
        self.next_id = 0
        self.records: list[KeyframeRecord] = []

    def add_landmarks(self, X_w: np.ndarray, desc: np.ndarray) -> np.ndarray:
        """Store (M, 3) world points with (M, 32) descriptors; returns their ids (M,)."""
        ids = np.arange(self.next_id, self.next_id + len(X_w))
        self.next_id += len(X_w)
        for i, x, d in zip(ids, X_w, desc):
            self.X[int(i)] = np.asarray(x, dtype=np.float64)
            self.desc[int(i)] = d
        return ids

    def descriptors(self, ids: np.ndarray) -> np.ndarray:
        return np.array([self.desc[int(i)] for i in ids], dtype=np.uint8).reshape(-1, 32)

    def positions(self, ids: np.ndarray) -> np.ndarray:
        return np.array([self.X[int(i)] for i in ids]).reshape(-1, 3)

    def set_positions(self, ids: np.ndarray, X_w: np.ndarray) -> None:
        for i, x in zip(ids, X_w):
            self.X[int(i)] = x

    def record(self, index: int) -> KeyframeRecord | None:
        for r in self.records:
            if r.index == index:
                return r
        return None

    def add_keyframe(self, index: int, T_w_c: np.ndarray, ids: np.ndarray, xy: np.ndarray) -> None:
        self.records.append(KeyframeRecord(index, T_w_c.copy(), np.asarray(ids),
                                           np.asarray(xy, dtype=np.float64)))
        if len(self.records) > self.window:
            self.records.pop(0)
            seen = set()
            for r in self.records:
                seen.update(int(i) for i in r.ids)
            self.X = {i: x for i, x in self.X.items() if i in seen}
            self.desc = {i: d for i, d in self.desc.items() if i in seen}

    def add_observations(self, index: int, ids: np.ndarray, xy: np.ndarray) -> bool:
        """Add what keyframe `index` saw of landmarks `ids`; False if it left the window."""
        r = self.record(index)
        if r is None:
            return False
        r.ids = np.concatenate([r.ids, ids])
        r.xy = np.concatenate([r.xy, np.asarray(xy, dtype=np.float64)])
        return True

    def adjust(self, K: np.ndarray, n_fixed: int, iterations: int, huber_px: float,
               outlier_px: float, max_points: int) -> dict:
        """Bundle-adjust the window; returns {'cost_before', 'cost_after', 'dropped'}.

        At most `max_points` landmarks take part, those seen most often first (the
        cost is linear in them, the benefit saturates long before the map's size).
        """
        recs = self.records
        if len(recs) <= n_fixed:
            return {}
        fo, ids, xy = [], [], []
        for f, r in enumerate(recs):
            fo.append(np.full(len(r.ids), f))
            ids.append(r.ids)
            xy.append(r.xy)
        fo, ids, xy = np.concatenate(fo), np.concatenate(ids), np.concatenate(xy)
        uniq, po, counts = np.unique(ids, return_inverse=True, return_counts=True)
        # A point seen once constrains nothing. The poses come from an even subsample of the
        # rest (by id: spread over the image and over time), at most max_points; then every
        # point is refined on its own under those poses and checked for outliers.
        multi = np.nonzero(counts >= 2)[0]
        if len(multi) < 20:
            return {}
        step = max(1, int(np.ceil(len(multi) / max_points)))
        fixed = np.zeros(len(recs), bool)
        fixed[:n_fixed] = True
        poses_cw = invert(np.stack([r.T_w_c for r in recs]))
        chosen = np.zeros(len(uniq), bool)
        chosen[multi[::step]] = True
        keep = chosen[po]
        sub, po_sub = np.unique(po[keep], return_inverse=True)
        res = bundle_adjust(K, poses_cw, self.positions(uniq[sub]), fo[keep], po_sub, xy[keep],
                            fixed, iterations, huber_px)
        poses_cw = res.poses_cw
        self.set_positions(uniq[sub], res.points_w)
        keep = counts[po] >= 2
        sub, po_sub = np.unique(po[keep], return_inverse=True)
        pts = bundle_adjust(K, poses_cw, self.positions(uniq[sub]), fo[keep], po_sub, xy[keep],
                            np.ones(len(recs), bool), 2, huber_px)
        self.set_positions(uniq[sub], pts.points_w)
        T_w = invert(poses_cw)
        for f, r in enumerate(recs):
            r.T_w_c = T_w[f]
        # Observations still far off after the solve are wrong matches: drop them.
        dropped = 0
        off = pts.residual_px > outlier_px
        if np.any(off):
            bad_obs = np.zeros(len(fo), bool)
            bad_obs[np.nonzero(keep)[0][off]] = True
            start = 0
            for r in recs:
                m = bad_obs[start:start + len(r.ids)]
                start += len(r.ids)
                dropped += int(m.sum())
                r.ids, r.xy = r.ids[~m], r.xy[~m]
        return {"cost_before": res.cost_before, "cost_after": res.cost_after, "dropped": dropped}
