"""The standard KITTI depth protocol: crops, 80 m cap, median scaling, full-resolution scoring."""
from __future__ import annotations

import math

import numpy as np
import pytest

from pipeline.evaluation.depth_metrics import (KITTI_EIGEN_PROTOCOL, KITTI_PROTOCOL, DepthProtocol,
                                               depth_metrics, scale_ratio_summary, to_image_size)


def test_eigen_crop_bounds_at_full_kitti_resolution():
    H, W = 375, 1242
    m = KITTI_EIGEN_PROTOCOL.crop_mask(H, W)
    rows, cols = np.flatnonzero(m.any(axis=1)), np.flatnonzero(m.any(axis=0))
    # Eigen et al.'s crop as Monodepth writes it: rows 0.3324324..0.91351351 H,
    # columns 0.0359477..0.96405229 W, truncated to integers.
    assert (rows[0], rows[-1] + 1) == (int(0.3324324 * H), int(0.91351351 * H)) == (124, 342)
    assert (cols[0], cols[-1] + 1) == (int(0.0359477 * W), int(0.96405229 * W)) == (44, 1197)
    garg = KITTI_PROTOCOL.crop_mask(H, W)
    assert np.flatnonzero(garg.any(axis=1))[0] == 153  # Garg starts lower: 0.40810811 H
    assert KITTI_EIGEN_PROTOCOL.min_depth == 1e-3 and KITTI_EIGEN_PROTOCOL.max_depth == 80.0


def test_median_scaling_by_hand():
    nocrop = DepthProtocol("nocrop", 1e-3, 80.0, None)
    gt = np.array([[2.0, 4.0, 10.0, 0.0]])        # the 0 is invalid
    pred = np.array([[1.0, 2.0, 4.0, 9.0]])
    raw = depth_metrics(pred, gt, nocrop)
    assert "scale_ratio" not in raw
    assert raw["abs_rel"] == pytest.approx((0.5 + 0.5 + 0.6) / 3)
    m = depth_metrics(pred, gt, nocrop, median_scaling=True)
    # median(gt) / median(pred) over the valid pixels = 4 / 2: pred becomes 2, 4, 8.
    assert m["scale_ratio"] == pytest.approx(2.0)
    assert m["abs_rel"] == pytest.approx((0 + 0 + 0.2) / 3)
    assert m["rmse"] == pytest.approx(math.sqrt(4 / 3))


def test_median_scaled_prediction_is_clipped_after_scaling():
    nocrop = DepthProtocol("nocrop", 1e-3, 80.0, None)
    gt = np.array([[60.0, 70.0, 79.0]])
    pred = np.array([[30.0, 35.0, 50.0]])          # ratio 70 / 35 = 2: 60, 70, 100 -> 80
    m = depth_metrics(pred, gt, nocrop, median_scaling=True)
    assert m["scale_ratio"] == pytest.approx(2.0)
    assert m["abs_rel"] == pytest.approx((0 + 0 + 1 / 79) / 3)


def test_scale_ratio_summary():
    rows = [{"scale_ratio": 2.0}, None, {"scale_ratio": 1.0}, {"scale_ratio": 4.0}]
    s = scale_ratio_summary(rows)
    assert s["median"] == 2.0 and s["frames"] == 3
    assert s["std_over_median"] == pytest.approx(np.std([1.0, 0.5, 2.0]))
    assert scale_ratio_summary([None])["frames"] == 0


def test_network_depth_is_upsampled_bilinearly_to_the_lidar_resolution():
    # A depth ramp at 320x96 stays a ramp at 1242x375 (bilinear, not nearest steps), and a
    # constant prediction scores the same at either size.
    small = np.tile(np.linspace(5, 45, 320, dtype=np.float32), (96, 1))
    full = to_image_size(small, (1242, 375))
    assert full.shape == (375, 1242) and full.dtype == np.float32
    steps = np.diff(full[200, 10:-10])
    assert np.all(steps > 0) and steps.max() < 3 * steps.mean()
    assert full.min() >= 5 - 1e-4 and full.max() <= 45 + 1e-4
    gt = np.zeros((375, 1242))
    gt[300, 100:1100] = 20.0
    const = to_image_size(np.full((96, 320), 25.0, np.float32), (1242, 375))
    assert depth_metrics(const, gt, KITTI_PROTOCOL)["abs_rel"] == pytest.approx(0.25)
    assert to_image_size(full, (1242, 375)) is not full
