"""Dense points for orb-mono's depth scale (slam_adapters/dense_flow.py): optical flow to an
earlier frame, triangulated with the motion, on images whose geometry the test writes (a
textured plane seen from two poses, one patch moving on its own)."""
from __future__ import annotations

import cv2
import numpy as np
import pytest

from configs.poses import DenseFlowConfig, DepthScaleConfig
from slam_adapters.dense_flow import dense_points
from slam_adapters.depth_scale import DepthScaler

K = np.array([[300.0, 0, 319.5], [0, 300.0, 99.5], [0, 0, 1]])


def texture(seed: int = 0, shape=(200, 640)) -> np.ndarray:
    """Grain at several scales, like asphalt and walls: something for the flow to follow."""
    rng = np.random.default_rng(seed)
    img = np.zeros(shape, np.float32)
    for cell, amp in ((2, 40.0), (6, 60.0), (18, 60.0)):
        small = rng.uniform(-1, 1, (shape[0] // cell + 1, shape[1] // cell + 1)).astype(np.float32)
        img += amp * cv2.resize(small, (shape[1] // cell * cell + cell, shape[0] // cell * cell + cell),
                                interpolation=cv2.INTER_CUBIC)[:shape[0], :shape[1]]
    return np.clip(128 + img, 0, 255).astype(np.uint8)


def plane_view(image: np.ndarray, T_e_c: np.ndarray, depth: float) -> np.ndarray:
    """The earlier camera's image of the fronto-parallel plane z = depth that this camera sees
    as `image`: x_e ~ K (R + t n^T / depth) K^-1 x."""
    R, t = T_e_c[:3, :3], T_e_c[:3, 3]
    H = K @ (R + np.outer(t, [0.0, 0.0, 1.0 / depth])) @ np.linalg.inv(K)
    return cv2.warpPerspective(image, H, (image.shape[1], image.shape[0]), flags=cv2.INTER_LINEAR,
                               borderMode=cv2.BORDER_REFLECT)


def sideways(metres: float) -> np.ndarray:
    T = np.eye(4)
    T[0, 3] = metres  # the earlier camera 0.4 units to the right of this one
    return T


def test_a_plane_comes_out_at_its_depth_in_the_motions_unit():
    img = texture()
    T = sideways(0.4)
    earlier = plane_view(img, T, 10.0)  # 12 px of disparity
    xy, d = dense_points(img, earlier, K, T, DenseFlowConfig())
    assert len(d) > 2000  # most of the 320 x 100 grid at half size, every 2nd pixel
    assert np.median(d) == pytest.approx(10.0, rel=0.02)
    assert np.mean(np.abs(d / 10.0 - 1) < 0.1) > 0.8
    # The same motion in other units: depth in those units.
    T2 = T.copy()
    T2[:3, 3] /= 4.0
    _, d2 = dense_points(img, earlier, K, T2, DenseFlowConfig())
    assert np.median(d2) == pytest.approx(2.5, rel=0.02)
    assert xy[:, 0].min() >= 0 and xy[:, 0].max() <= 639 and xy[:, 1].max() <= 199


def test_a_patch_moving_off_the_epipolar_lines_is_dropped():
    img = texture(1)
    T = sideways(0.4)
    earlier = plane_view(img, T, 10.0)
    in_patch = lambda xy: ((xy[:, 0] > 220) & (xy[:, 0] < 320)  # noqa: E731
                           & (xy[:, 1] > 80) & (xy[:, 1] < 125))
    xy, _ = dense_points(img, earlier, K, T, DenseFlowConfig())
    assert in_patch(xy).sum() > 200  # the static plane: the patch's pixels are points
    # A car moving on its own: in the earlier frame that patch sits 6 px lower (the
    # motion is sideways, so its epipolar lines are rows).
    earlier[66:146, 200:360] = img[60:140, 188:348]
    xy, d = dense_points(img, earlier, K, T, DenseFlowConfig())
    assert in_patch(xy).sum() == 0
    assert len(d) > 5000 and np.median(d) == pytest.approx(10.0, rel=0.02)


def test_no_motion_or_no_parallax_gives_no_points():
    img = texture(2)
    assert len(dense_points(img, img, K, np.eye(4), DenseFlowConfig())[1]) == 0
    far = plane_view(img, sideways(0.4), 1000.0)  # 0.1 px: under any ray angle
    assert len(dense_points(img, far, K, sideways(0.4), DenseFlowConfig())[1]) == 0


class _Model:
    class config:
        width, height, max_depth = 320, 100, 80.0


def test_keyframe_scale_takes_the_dense_points_and_falls_back_to_the_landmarks(monkeypatch):
    """points: dense compares the network with the flow's depth; without an earlier view the
    landmarks give the scale as before."""
    img = texture(3)
    T = sideways(0.2)  # 0.2 map units = 0.4 m: 2 m a unit
    earlier = plane_view(img, sideways(0.2), 5.0)  # the plane at 5 units = 10 m
    cfg = DepthScaleConfig(points="dense", confidence_quantile=0.0, min_corner_ratio=0.0)
    scaler = DepthScaler(cfg, _Model(), lambda i: img, K)
    monkeypatch.setattr(scaler, "_network", lambda im: (np.full((100, 320), 10.0, np.float32),
                                                        np.ones((100, 320), np.float32)))
    # Landmarks that say 1 m a unit: the dense points overrule them.
    xy = np.array([[x, y] for x in range(40, 600, 40) for y in (40, 100, 160)], np.float64)
    points = np.stack([np.zeros(len(xy)), np.zeros(len(xy)), np.full(len(xy), 10.0)], axis=1)
    s, n = scaler.keyframe_scale(0, points, xy, (earlier, T))
    assert s == pytest.approx(2.0, rel=0.02) and n > 1000
    s_lm, n_lm = scaler.keyframe_scale(0, points, xy)
    assert s_lm == pytest.approx(1.0, rel=1e-6) and n_lm == len(xy)
    # An earlier view that gives no points (no motion): the landmarks again.
    assert scaler.keyframe_scale(0, points, xy, (img, np.eye(4)))[0] == pytest.approx(1.0)
    # Each measurement is kept with what it was taken from (read keyframe by keyframe in
    # benchmarks/RESULTS_poses.md).
    dense, landmarks, still = scaler.samples
    assert dense.dense and not landmarks.dense and not still.dense
    assert len(dense.xy) == len(dense.map_depth) == len(dense.net_depth) > 1000
    assert np.median(dense.net_depth / dense.map_depth) == pytest.approx(dense.scale, rel=0.02)
    assert np.array_equal(landmarks.xy, xy.astype(np.float32)) and landmarks.scale == pytest.approx(1.0)
