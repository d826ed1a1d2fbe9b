"""The road height of orb-mono's ground-height scale (slam_adapters/ground_plane.py), on a
rendered road: a textured plane 1.65 m below the camera seen from two poses 1 m apart."""
from __future__ import annotations

import cv2
import numpy as np
import pytest

from slam_adapters.ground_plane import road_height

W, H, HEIGHT = 1241, 376, 1.65
K = np.array([[718.0, 0, 620.0], [0, 718.0, 187.0], [0, 0, 1]])
ROI = (int(0.3 * W), int(0.72 * H), int(0.4 * W), int(0.23 * H))  # MonoOrbConfig.ground_roi


def _texture(seed: int, size: int = 2048) -> np.ndarray:
    rng = np.random.default_rng(seed)
    tex = cv2.GaussianBlur(rng.normal(0, 1, (size, size)).astype(np.float32), (0, 0), 1.5)
    return cv2.normalize(tex, None, 40, 215, cv2.NORM_MINMAX)


def _road_view(tex: np.ndarray, z_cam: float, cell_m: float = 0.05) -> np.ndarray:
    """(H, W) uint8: the road plane y = HEIGHT (camera frame, y down) from a camera at z_cam
    along the road; above the horizon a flat grey."""
    u, v = np.meshgrid(np.arange(W, dtype=np.float64), np.arange(H, dtype=np.float64))
    dy = (v - K[1, 2]) / K[1, 1]
    road = dy > 1e-3
    lam = HEIGHT / np.maximum(dy, 1e-3)  # depth of the road at the pixel, below the horizon
    X = lam * (u - K[0, 2]) / K[0, 0]
    Z = lam + z_cam
    mx = (X / cell_m + tex.shape[1] / 2).astype(np.float32)
    my = (Z / cell_m).astype(np.float32) % tex.shape[0]
    img = cv2.remap(tex, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)
    return np.where(road & (Z < 150), img, 128).astype(np.uint8)


@pytest.fixture(scope="module")
def views():
    tex = _texture(0)
    return _road_view(tex, 0.0), _road_view(tex, 1.0)


def _pose(dz: float) -> np.ndarray:
    T = np.eye(4)
    T[2, 3] = dz  # the current camera 1 m ahead of the earlier one
    return T


def test_road_height_on_a_clear_road(views):
    earlier, current = views
    h = road_height(earlier, current, K, _pose(1.0), ROI)
    assert h == pytest.approx(HEIGHT, rel=0.03)
    # In the map's unit: the same road with the motion known as 0.5 units gives 0.5 / ratio.
    assert road_height(earlier, current, K, _pose(0.5), ROI) == pytest.approx(HEIGHT / 2, rel=0.03)


def test_a_car_keeping_pace_in_the_patch_does_not_set_the_height(views):
    """A car ahead that keeps pace looks the same in both views: the whole patch aligns best
    with almost no parallax there. The cells that show the road's parallax set the height."""
    earlier, current = (v.copy() for v in views)
    car = _texture(1, 512)[:ROI[3], :ROI[2] // 2].astype(np.uint8)
    x0 = ROI[0] + ROI[2] // 4
    for img in (earlier, current):
        img[ROI[1]:ROI[1] + ROI[3], x0:x0 + car.shape[1]] = car  # half the patch, in the middle
    assert road_height(earlier, current, K, _pose(1.0), ROI) == pytest.approx(HEIGHT, rel=0.05)
    whole = road_height(earlier, current, K, _pose(1.0), ROI, cells=(1, 1))
    assert whole is None or abs(whole / HEIGHT - 1) > 0.2  # one patch: the car wins or nothing


def test_no_motion_gives_no_height(views):
    earlier, _ = views
    assert road_height(earlier, earlier, K, _pose(0.0), ROI) is None
