"""A small windowed bundle adjustment: keyframe poses and landmarks, numpy only.

Levenberg-Marquardt on the reprojection error with a Huber kernel; the points
are eliminated with the Schur complement, so the solve is one dense system of
6 x (free keyframes) unknowns. Built for windows of a few keyframes and a few
thousand landmarks, where it costs milliseconds.

Poses are `T_c_w` (world to camera) and are updated on the left,
`T <- exp(d) T` with d = (translation, rotation). Observations are (keyframe,
landmark, pixel) triples.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from slam_adapters.rotations import so3_exp


def _skew(p: np.ndarray) -> np.ndarray:
    """(N, 3, 3) cross-product matrices of (N, 3) vectors."""
    S = np.zeros(p.shape[:-1] + (3, 3))
    S[..., 0, 1], S[..., 0, 2] = -p[..., 2], p[..., 1]
    S[..., 1, 0], S[..., 1, 2] = p[..., 2], -p[..., 0]
    S[..., 2, 0], S[..., 2, 1] = -p[..., 1], p[..., 0]
    return S


@dataclass
class BundleResult:
    poses_cw: np.ndarray   # (F, 4, 4)
    points_w: np.ndarray   # (L, 3)
    residual_px: np.ndarray  # (O,) reprojection error of each observation after the solve
    cost_before: float
    cost_after: float
    iterations: int
    solves: int  # linear solves, rejected LM steps included


def _sum_by(index: np.ndarray, values: np.ndarray, n: int) -> np.ndarray:
    """Sum rows of values (O, ...) into (n, ...) by index (O,) (np.add.at, but fast)."""
    flat = values.reshape(len(values), -1)
    out = np.empty((n, flat.shape[1]))
    for k in range(flat.shape[1]):
        out[:, k] = np.bincount(index, weights=flat[:, k], minlength=n)
    return out.reshape((n,) + values.shape[1:])


def bundle_adjust(K: np.ndarray, poses_cw: np.ndarray, points_w: np.ndarray,
                  obs_frame: np.ndarray, obs_point: np.ndarray, obs_xy: np.ndarray,
                  fixed: np.ndarray, iterations: int = 6, huber_px: float = 2.0
                  ) -> BundleResult:
    """Refine poses (F, 4, 4) `T_c_w` and points (L, 3) from observations (O,) (O,) (O, 2).

    fixed: (F,) bool, frames held still (at least one for a metric problem, two for a
    monocular one, whose scale is otherwise free).
    """
    K = np.asarray(K, dtype=np.float64)
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    poses = np.array(poses_cw, dtype=np.float64, copy=True)
    X = np.array(points_w, dtype=np.float64, copy=True)
    F, L = len(poses), len(X)
    free = np.nonzero(~np.asarray(fixed, bool))[0]
    fo, po = np.asarray(obs_frame), np.asarray(obs_point)
    z = np.asarray(obs_xy, dtype=np.float64)

    def residuals(poses, X):
        R, t = poses[fo, :3, :3], poses[fo, :3, 3]
        p = np.einsum("oij,oj->oi", R, X[po]) + t
        zc = np.where(np.abs(p[:, 2]) > 1e-9, p[:, 2], 1e-9)
        uv = np.stack([fx * p[:, 0] / zc + cx, fy * p[:, 1] / zc + cy], axis=1)
        return uv - z, p, R

    def robust_cost(r):
        e = np.linalg.norm(r, axis=1)
        return float(np.where(e <= huber_px, 0.5 * e ** 2, huber_px * (e - 0.5 * huber_px)).sum())

    r, p, R = residuals(poses, X)
    cost0 = cost = robust_cost(r)
    lam = 1e-3
    it = solves = 0
    for it in range(1, iterations + 1):
        e = np.linalg.norm(r, axis=1)
        w = np.where(e <= huber_px, 1.0, huber_px / np.maximum(e, 1e-12))
        iz = 1.0 / p[:, 2]
        Jproj = np.zeros((len(p), 2, 3))
        Jproj[:, 0, 0] = fx * iz
        Jproj[:, 0, 2] = -fx * p[:, 0] * iz ** 2
        Jproj[:, 1, 1] = fy * iz
        Jproj[:, 1, 2] = -fy * p[:, 1] * iz ** 2
        Jpt = Jproj @ R                                               # (O, 2, 3)
        wJpt = Jpt * w[:, None, None]
        Hll = _sum_by(po, np.matmul(wJpt.transpose(0, 2, 1), Jpt), L)
        bl = _sum_by(po, -np.einsum("oki,ok->oi", wJpt, r), L)
        n = len(free)
        if n:
            Jpose = np.concatenate([Jproj, -Jproj @ _skew(p)], axis=2)   # (O, 2, 6)
            wJpose = Jpose * w[:, None, None]
            Hpp = _sum_by(fo, np.matmul(wJpose.transpose(0, 2, 1), Jpose), F)
            bp = _sum_by(fo, -np.einsum("oki,ok->oi", wJpose, r), F)
            # W[l, f]: the pose-point coupling of landmark l seen in frame f (dense: F is small).
            W = np.zeros((L, F, 6, 3))
            W[po, fo] = np.matmul(wJpose.transpose(0, 2, 1), Jpt)
            Wm = W.transpose(1, 2, 0, 3).reshape(F * 6, L * 3)
            idx = (6 * free[:, None] + np.arange(6)).ravel()
        while True:
            solves += 1
            Hll_d = Hll + lam * np.einsum("lii->li", Hll)[:, :, None] * np.eye(3) + 1e-9 * np.eye(3)
            Hll_inv = np.linalg.inv(Hll_d)
            dp = np.zeros((F, 6))
            if n:
                Y = np.matmul(W, Hll_inv[:, None])                    # (L, F, 6, 3)
                Ym = Y.transpose(1, 2, 0, 3).reshape(F * 6, L * 3)
                S = -(Ym @ Wm.T)                                       # (6F, 6F)
                for f in range(F):
                    blk = slice(6 * f, 6 * f + 6)
                    S[blk, blk] += Hpp[f] + lam * np.diag(np.diag(Hpp[f]))
                rhs = bp - (Ym @ bl.ravel()).reshape(F, 6)
                try:
                    dp_free = np.linalg.solve(S[np.ix_(idx, idx)] + 1e-9 * np.eye(6 * n),
                                              rhs[free].ravel())
                except np.linalg.LinAlgError:
                    lam *= 10
                    if lam > 1e6:
                        break
                    continue
                dp[free] = dp_free.reshape(n, 6)
                dl = np.einsum("lij,lj->li", Hll_inv, bl - (Wm.T @ dp.ravel()).reshape(L, 3))
            else:  # structure only: every point on its own
                dl = np.einsum("lij,lj->li", Hll_inv, bl)
            new_poses = poses.copy()
            for f in free:
                T = np.eye(4)
                T[:3, :3] = so3_exp(dp[f, 3:])
                T[:3, 3] = dp[f, :3]
                new_poses[f] = T @ poses[f]
            new_X = X + dl
            r2, p2, R2 = residuals(new_poses, new_X)
            c2 = robust_cost(r2) if np.all(p2[:, 2] > 1e-6) else np.inf
            if c2 < cost:
                poses, X, r, p, R, cost = new_poses, new_X, r2, p2, R2, c2
                lam = max(lam / 10, 1e-7)
                break
            lam *= 10
            if lam > 1e6:
                break
        if lam > 1e6:
            break
    return BundleResult(poses, X, np.linalg.norm(r, axis=1), cost0, cost, it, solves)
