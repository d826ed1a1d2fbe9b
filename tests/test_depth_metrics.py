"""Depth metrics against values computed by hand on small arrays."""
from __future__ import annotations

import math

import numpy as np
import pytest

from pipeline.evaluation.depth_metrics import (AFNET_PROTOCOL, KITTI_PROTOCOL, DepthProtocol,
                                               depth_metrics, mean_metrics)

NOCROP = DepthProtocol("nocrop", 1.0, 60.0, None)


def test_hand_computed_values():
    gt = np.array([[2.0, 4.0], [10.0, 0.0]])    # the 0 is invalid
    pred = np.array([[2.5, 4.0], [8.0, 7.0]])
    m = depth_metrics(pred, gt, NOCROP)
    # |d - d*| / d*: 0.25, 0, 0.2 -> mean 0.15
    assert m["abs_rel"] == pytest.approx(0.15)
    # (d - d*)^2 / d*: 0.125, 0, 0.4 -> mean 0.175
    assert m["sq_rel"] == pytest.approx(0.175)
    assert m["rmse"] == pytest.approx(math.sqrt((0.25 + 0 + 4) / 3))
    assert m["rmse_log"] == pytest.approx(math.sqrt((math.log(1.25) ** 2 + math.log(0.8) ** 2) / 3))
    assert m["log10"] == pytest.approx((abs(math.log10(1.25)) + abs(math.log10(0.8))) / 3)
    # ratios 1.25 (not < 1.25), 1, 1.25 -> a1 = 1/3, a2 = a3 = 1
    assert m["a1"] == pytest.approx(1 / 3)
    assert m["a2"] == 1.0 and m["a3"] == 1.0
    assert m["valid_pixels"] == 3


def test_range_and_clipping():
    gt = np.array([0.5, 1.5, 30.0, 60.0, 70.0]).reshape(1, 5)  # 0.5, 60, 70 out of (1, 60)
    pred = np.array([1.0, 100.0, 0.1, 1.0, 1.0]).reshape(1, 5)
    m = depth_metrics(pred, gt, NOCROP)
    assert m["valid_pixels"] == 2
    # pred clipped to [1, 60]: 60 vs 1.5 and 1 vs 30
    assert m["abs_rel"] == pytest.approx(((60 - 1.5) / 1.5 + 29 / 30) / 2)


def test_empty_mask_and_all_invalid_frames_are_reported_not_nan_averaged():
    gt = np.zeros((4, 4))
    assert depth_metrics(np.ones((4, 4)), gt, NOCROP) is None
    good = depth_metrics(np.full((2, 2), 2.0), np.full((2, 2), 4.0), NOCROP)
    assert depth_metrics(np.full((2, 2), 2.0), np.full((2, 2), 4.0), NOCROP,
                         mask=np.zeros((2, 2), bool)) is None
    agg = mean_metrics([good, None, good])
    assert agg["abs_rel"] == pytest.approx(0.5)
    assert agg["frames"] == 2 and agg["frames_without_gt"] == 1
    empty = mean_metrics([None, None])
    assert empty["frames"] == 0 and math.isnan(empty["abs_rel"])


def test_per_image_averaging_not_per_pixel():
    a = depth_metrics(np.array([[2.0]]), np.array([[4.0]]), NOCROP)           # 0.5
    b = depth_metrics(np.full((1, 3), 4.0), np.full((1, 3), 4.0), NOCROP)     # 0.0
    assert mean_metrics([a, b])["abs_rel"] == pytest.approx(0.25)           # not 0.125


def test_afnet_crop_full_resolution_and_scaled():
    full = AFNET_PROTOCOL.crop_mask(376, 1241)
    assert full.sum() == 352 * 1216
    assert not full[23].any() and full[24, 12] and not full[24, 11] and full[375, 1227]
    small = AFNET_PROTOCOL.crop_mask(128, 416)
    rows = np.flatnonzero(small.any(axis=1))
    cols = np.flatnonzero(small.any(axis=0))
    assert rows[-1] == 127 and len(rows) == round(128 * 352 / 376)
    assert len(cols) == round(416 * 1216 / 1241)


def test_kitti_protocol_garg_crop_and_80m_cap():
    H, W = 375, 1242
    m = KITTI_PROTOCOL.crop_mask(H, W)
    assert m[int(0.40810811 * H), int(0.03594771 * W)]
    assert not m[int(0.40810811 * H) - 1].any()
    gt = np.full((H, W), 79.0)
    gt[200, 600] = 81.0
    r = depth_metrics(np.full((H, W), 79.0), gt, KITTI_PROTOCOL)
    assert r["valid_pixels"] == m.sum() - 1 and r["abs_rel"] == 0.0


def test_nan_predictions_do_not_poison():
    gt = np.full((1, 2), 10.0)
    pred = np.array([[np.nan, 10.0]])
    m = depth_metrics(pred, gt, NOCROP)
    assert np.isfinite(m["abs_rel"]) and m["abs_rel"] == pytest.approx(0.45)
