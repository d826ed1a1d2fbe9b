"""A metric camera trajectory from camera + LiDAR, for drives without ground-truth poses.

The KITTI raw excerpt in ../shared has no oxts/ (no ground truth); kiss-icp and the
monocular sources are checked against this reference there (benchmarks/bench_mono_scale.py,
bench_lidar_odometry.py, tests/test_lidar_odometry_raw.py). It needs no scale assumption:
the LiDAR gives the corners' depth, the camera their motion.
"""
from __future__ import annotations

import cv2
import numpy as np

from afmap_core.geometry import lidar_depth
from slam_adapters.rotations import interpolate_pose


def lidar_pnp_reference(seq, cam: int = 2, step: int = 2) -> np.ndarray:
    """(N, 4, 4) T_w_cam0 from camera + LiDAR: Shi-Tomasi corners of frame k with the
    LiDAR depth at their pixel (the nearest return within 1 px, 1-60 m), followed into
    frame k + step with Lucas-Kanade, PnP-RANSAC (1 px) for the motion, chained; frames
    between steps interpolated. Metric without any scale assumption; moving objects are
    RANSAC's outliers."""
    K = seq.calib.K(cam)
    W, H = seq.image_size(cam)
    T_velo = seq.calib.T_cam_velo(cam)
    grey = lambda i: cv2.cvtColor(seq.image(i, cam), cv2.COLOR_RGB2GRAY)  # noqa: E731
    keys = list(range(0, len(seq), step))
    if keys[-1] != len(seq) - 1:
        keys.append(len(seq) - 1)
    T = [np.eye(4)]
    for a, b in zip(keys[:-1], keys[1:]):
        ia, ib = grey(a), grey(b)
        L = lidar_depth(seq.scan(a), T_velo, K, (W, H))
        L = cv2.erode(np.where(L > 0, L, 1e9).astype(np.float32), np.ones((3, 3), np.uint8))
        p = cv2.goodFeaturesToTrack(ia, 3000, 0.005, 5)[:, 0]
        u = np.round(p[:, 0]).astype(int).clip(0, W - 1)
        z = L[np.round(p[:, 1]).astype(int).clip(0, H - 1), u]
        ok = (z > 1) & (z < 60)
        p, z = p[ok], z[ok]
        q, st, _ = cv2.calcOpticalFlowPyrLK(ia, ib, p.reshape(-1, 1, 2), None, winSize=(21, 21),
                                            maxLevel=3)
        st = st.ravel() > 0
        X = (np.linalg.inv(K) @ np.vstack([p[st].T, np.ones(st.sum())]) * z[st]).T
        cv2.setRNGSeed(0)
        _, rvec, tvec, _ = cv2.solvePnPRansac(X, q[st, 0], K, None, reprojectionError=1.0,
                                              iterationsCount=500)
        T_b_a = np.eye(4)
        T_b_a[:3, :3], T_b_a[:3, 3] = cv2.Rodrigues(rvec)[0], tvec.ravel()
        T.append(T[-1] @ np.linalg.inv(T_b_a))
    out = np.empty((len(seq), 4, 4))
    for (a, b), Ta, Tb in zip(zip(keys[:-1], keys[1:]), T[:-1], T[1:]):
        for i in range(a, b + 1):
            out[i] = interpolate_pose(Ta, Tb, (i - a) / (b - a))
    T_c_c0 = seq.calib.T_cam_cam0(cam)  # camera cam's motion as T_w_cam0
    return np.linalg.inv(T_c_c0) @ out @ T_c_c0
