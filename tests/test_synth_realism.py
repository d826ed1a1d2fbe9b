"""Synthetic sequences are realistic enough for the stages that consume them:
kiss-icp tracks the LiDAR, ORB finds plenty of features in the colour images.

Slow (about half a minute together on two cores), but part of `make test`.
"""
from __future__ import annotations

import shutil

import numpy as np
import pytest

from afmap_core.kitti import KittiSequence
from configs.synth import SynthConfig
from pipeline.data.synth import Renderer, build_world, generate_sequence


def umeyama_se3(src: np.ndarray, dst: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """R, t minimising |R src + t - dst| over (n, 3) point sets (no scale)."""
    ms, md = src.mean(0), dst.mean(0)
    U, _, Vt = np.linalg.svd((dst - md).T @ (src - ms) / len(src))
    D = np.eye(3)
    D[2, 2] = np.sign(np.linalg.det(U @ Vt))
    R = U @ D @ Vt
    return R, md - R @ ms


def test_umeyama_recovers_a_rigid_motion():
    rng = np.random.default_rng(0)
    src = rng.normal(size=(50, 3))
    a = 0.7
    R = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    R_est, t_est = umeyama_se3(src, src @ R.T + [1.0, 2.0, 3.0])
    np.testing.assert_allclose(R_est, R, atol=1e-12)
    np.testing.assert_allclose(t_est, [1.0, 2.0, 3.0], atol=1e-12)


@pytest.mark.slow
def test_kiss_icp_tracks_the_lidar(tmp_path):
    """ATE (SE(3)-aligned RMSE) below 1% of the path length over 100 frames (10 s)
    that include a curve, speed changes, moving cars and a full stop.

    kiss-icp runs with deskewing off: each synthetic scan is taken at one instant.
    """
    from kiss_icp.config import load_config
    from kiss_icp.kiss_icp import KissICP

    cfg = SynthConfig(seed=0, frames=100, cameras=(), dense_depth=False, dynamic_masks=False)
    seq = generate_sequence(cfg, tmp_path, progress=False)
    seq = KittiSequence(seq.path)
    kcfg = load_config(None)
    kcfg.data.deskew = False
    kcfg.data.max_range = cfg.scanner.max_range
    kcfg.mapping.voxel_size = cfg.scanner.max_range / 100.0
    icp = KissICP(kcfg)
    T_velo0_velo = []
    for k in range(len(seq)):
        scan = seq.scan(k)[:, :3].astype(np.float64)
        icp.register_frame(scan, np.zeros(len(scan)))
        T_velo0_velo.append(icp.last_pose.copy())
    Tr = seq.calib.T_cam0_velo
    est = Tr @ np.asarray(T_velo0_velo) @ np.linalg.inv(Tr)          # T_cam0_0 cam0_k
    gt = seq.gt_poses
    shutil.rmtree(tmp_path, ignore_errors=True)                     # 2 MB a scan
    R, t = umeyama_se3(est[:, :3, 3], gt[:, :3, 3])
    err = np.linalg.norm(est[:, :3, 3] @ R.T + t - gt[:, :3, 3], axis=1)
    ate = np.sqrt(np.mean(err ** 2))
    path = np.linalg.norm(np.diff(gt[:, :3, 3], axis=0), axis=1).sum()
    assert path > 30.0
    assert ate < 0.01 * path, f"ATE {ate:.3f} m over {path:.1f} m"


@pytest.mark.slow
def test_orb_finds_enough_features_at_full_resolution():
    """>= 500 ORB keypoints per 1241x376 colour frame on average (frames spread over 15 s)."""
    import cv2

    cfg = SynthConfig(seed=0, frames=150, cameras=(2, 3), lidar=False, dense_depth=False,
                      dynamic_masks=False)
    renderer = Renderer(build_world(cfg))
    orb = cv2.ORB_create(nfeatures=2000)
    counts = []
    for k in (0, 50, 100, 149):
        frame = renderer.render(k)
        for cam in (2, 3):
            img = frame.images[cam]
            assert img.shape == (376, 1241, 3)
            counts.append(len(orb.detect(cv2.cvtColor(img, cv2.COLOR_RGB2GRAY), None)))
    assert np.mean(counts) >= 500, counts
