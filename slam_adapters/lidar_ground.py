"""The road under a LiDAR scan: a plane fitted by RANSAC, for kiss-icp to treat apart.

A spinning LiDAR's returns from the road lie on rings at fixed ranges from the sensor, so
they move with the car: matched point to point, scan against map, they pull the estimate
towards no motion. Where the road is most of what the scanner sees (front-half scans, slow
traffic, highways) that wins: kiss-icp's path on the real KITTI raw excerpt came out 6.1 m
where the camera + LiDAR reference and the monocular map say 8.0-8.1 m, and on a synthetic
stop-and-go sequence 7.7 % short (benchmarks/RESULTS_poses.md). Left out (`without_ground`)
the road no longer pulls, but neither does it hold pitch and roll; kiss-icp's default
`ground: split` (slam_adapters/split_odometry.py) takes each from where it holds.

The plane: among the returns 3-40 m away horizontally and below the scan's median height
(the road is the lowest surface around), `iterations` random triples give planes; those
whose normal lies within `max_tilt_deg` of the sensor's z axis are scored by the number of
candidates within `margin_m`, the best is refined by least squares on its inliers, and
every point less than `margin_m` above it (or below it: multipath, noise) is ground.
Points are (N, 3) in the velodyne frame (x forward, y left, z up), metres.
"""
from __future__ import annotations

import numpy as np


def fit_ground_plane(points: np.ndarray, margin_m: float = 0.3, max_tilt_deg: float = 15.0,
                     iterations: int = 60, seed: int = 0) -> tuple[np.ndarray, float] | None:
    """(unit normal n (3,) with n_z > 0, offset c) of the plane n . p + c = 0 under a scan
    (N, 3), or None where no plane has enough support (fewer than 50 candidates, or no
    plane holding 20 % of them)."""
    p = np.asarray(points, dtype=np.float64)
    r = np.hypot(p[:, 0], p[:, 1])
    cand = p[(r > 3.0) & (r < 40.0)]
    if len(cand) < 50:
        return None
    cand = cand[cand[:, 2] < np.median(cand[:, 2])]
    rng = np.random.default_rng(seed)
    if len(cand) > 4000:
        cand = cand[rng.choice(len(cand), 4000, replace=False)]
    if len(cand) < 50:
        return None
    cos_tilt = np.cos(np.radians(max_tilt_deg))
    best, best_count = None, int(0.2 * len(cand)) - 1
    for _ in range(iterations):
        a, b, c = cand[rng.choice(len(cand), 3, replace=False)]
        n = np.cross(b - a, c - a)
        norm = np.linalg.norm(n)
        if norm < 1e-9:
            continue
        n = n / norm
        if n[2] < 0:
            n = -n
        if n[2] < cos_tilt:
            continue
        count = int((np.abs(cand @ n - n @ a) < margin_m).sum())
        if count > best_count:
            best, best_count = (n, -float(n @ a)), count
    if best is None:
        return None
    n, off = best
    inl = cand[np.abs(cand @ n + off) < margin_m]
    centre = inl.mean(axis=0)
    _, _, vt = np.linalg.svd(inl - centre, full_matrices=False)
    n = vt[2] if vt[2][2] > 0 else -vt[2]
    if n[2] < cos_tilt:
        return best
    return n, -float(n @ centre)


def without_ground(points: np.ndarray, margin_m: float = 0.3, seed: int = 0) -> np.ndarray:
    """The points (N, 3) of a scan that are not within margin_m of its ground plane (nor
    below it); the scan unchanged where no ground plane is found."""
    plane = fit_ground_plane(points, margin_m, seed=seed)
    if plane is None:
        return points
    n, off = plane
    return points[points @ n + off >= margin_m]
