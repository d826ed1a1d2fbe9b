"""Resize/crop keep intrinsics right; LiDAR projection gives nearest-wins sparse depth."""
from __future__ import annotations

import numpy as np
import pytest

from afmap_core.geometry import (crop_image, lidar_depth, project_points_to_depth, resize_image,
                                 scale_intrinsics)

K = np.array([[700.0, 0, 600.5], [0, 700.0, 180.25], [0, 0, 1]])


def _project(K, X):
    x = K @ X
    return x[:2] / x[2]


def test_resize_maps_pixel_of_a_point_consistently():
    X = np.array([3.0, -1.0, 20.0])
    u, v = _project(K, X)
    img = np.zeros((376, 1241), np.uint8)
    small, K2 = resize_image(img, K, (620, 188))
    assert small.shape == (188, 620)
    u2, v2 = _project(K2, X)
    # Pixel centres at integers: u' + 0.5 = s (u + 0.5).
    assert u2 + 0.5 == pytest.approx((620 / 1241) * (u + 0.5))
    assert v2 + 0.5 == pytest.approx((188 / 376) * (v + 0.5))
    # Scaling by 1 changes nothing.
    np.testing.assert_array_equal(scale_intrinsics(K, 1, 1), K)


def test_crop_shifts_principal_point():
    img = np.arange(376 * 1241, dtype=np.int64).reshape(376, 1241)
    crop, K2 = crop_image(img, K, 12, 24, 1216, 352)
    assert crop.shape == (352, 1216)
    assert crop[0, 0] == img[24, 12]
    X = np.array([1.0, 2.0, 10.0])
    np.testing.assert_allclose(_project(K2, X), _project(K, X) - [12, 24])
    with pytest.raises(ValueError, match="outside"):
        crop_image(img, K, 30, 0, 1216, 352)


def test_projection_nearest_wins_and_drops_behind_and_outside():
    pts = np.array([
        [0.0, 0.0, 10.0],   # centre, far
        [0.0, 0.0, 5.0],    # same pixel, nearer: wins
        [0.0, 0.0, 20.0],   # same pixel, farther again
        [0.0, 0.0, -5.0],   # behind the camera
        [100.0, 0.0, 1.0],  # outside on the right
        [0.5, 0.25, 2.0],   # another pixel
    ])
    Ks = np.array([[10.0, 0, 8], [0, 10.0, 4], [0, 0, 1]])
    depth = project_points_to_depth(pts, Ks, (16, 8))
    assert depth.dtype == np.float32 and depth.shape == (8, 16)
    assert depth[4, 8] == 5.0
    assert depth[round(4 + 10 * 0.25 / 2), round(8 + 10 * 0.5 / 2)] == 2.0
    assert np.count_nonzero(depth) == 2


def test_lidar_depth_uses_T_cam_velo():
    # Velodyne x forward, y left, z up -> camera z forward, x right, y down.
    T = np.array([[0, -1, 0, 0], [0, 0, -1, 0], [1, 0, 0, 0], [0, 0, 0, 1.0]])
    scan = np.array([[10.0, 0.0, 0.0, 0.5], [7.0, -1.0, 0.5, 0.1]], np.float32)
    Ks = np.array([[100.0, 0, 50], [0, 100.0, 20], [0, 0, 1]])
    depth = lidar_depth(scan, T, Ks, (100, 40))
    assert depth[20, 50] == 10.0
    assert depth[round(20 - 100 * 0.5 / 7), round(50 + 100 / 7)] == 7.0
