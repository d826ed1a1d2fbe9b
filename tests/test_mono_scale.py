"""orb-mono's scale policies on their own (slam_adapters.mono_scale): frames in map units and
the odometry's evidence in, frames in metres and the run's scale out, without the odometry.
(tests/test_scale_smoothing.py runs the same policies through MonoOrbSource.)"""
from __future__ import annotations

import numpy as np
import pytest

from configs.poses import MonoOrbConfig
from slam_adapters.mono_scale import (chain_scaled, scale_by_ground_height,
                                      scale_by_sim3_to_gt)
from slam_adapters.trajectory import PoseStatus


def _forward(n: int, map_id: int = 1):
    """n frames one map unit apart along z, all of map `map_id`."""
    for i in range(n):
        T = np.eye(4)
        T[2, 3] = float(i)
        yield i, T, PoseStatus.TRACKED, map_id


def _drain(gen):
    """(frames a generator yields, the value it returns)."""
    out = []
    while True:
        try:
            out.append(next(gen))
        except StopIteration as stop:
            return out, stop.value


def test_chain_scaled_scales_each_motion_and_returns_the_last_scale():
    out, scale = _drain(chain_scaled(_forward(5), lambda *_: (2.0, True)))
    assert [i for i, *_ in out] == list(range(5))
    np.testing.assert_allclose([T[2, 3] for _, T, _ in out], [0, 2, 4, 6, 8])
    assert scale == 2.0 and all(s == PoseStatus.TRACKED for *_, s in out)
    # No scale ever: the frames wait for the end of the run, then keep the map's unit.
    out, scale = _drain(chain_scaled(_forward(3), lambda *_: (None, False)))
    assert [T[2, 3] for _, T, _ in out] == [0.0, 1.0, 2.0] and scale is None


def test_ground_height_scales_by_the_camera_height_over_the_measured_one():
    cfg = MonoOrbConfig(scale_policy="ground-height", camera_height_m=1.65)
    heights = []

    def frames():  # the odometry measures the road at every third frame as it goes
        for f in _forward(9):
            if f[0] % 3 == 0:
                heights.append((1, f[0], 0.5))  # 0.5 map units: 3.3 m a unit
            yield f

    out, info = _drain(scale_by_ground_height(frames(), cfg, lambda: heights))
    np.testing.assert_allclose(np.diff([T[2, 3] for _, T, _ in out]), 3.3)
    assert info == {"scale": pytest.approx(3.3), "height_estimates": 3}


def test_sim3_to_gt_finds_the_scale_and_leaves_lost_frames_out_of_the_fit():
    frames = [(i, T, PoseStatus.LOST if i == 4 else PoseStatus.TRACKED)
              for i, T, _, _ in _forward(6)]
    gt = np.array([T.copy() for _, T, _ in frames])
    gt[:, :3, 3] *= 3.0
    gt[4, :3, 3] += 50.0  # a LOST frame far off: not fitted
    out, scale = scale_by_sim3_to_gt(frames, 6, gt)
    assert scale == pytest.approx(3.0)
    assert [s for *_, s in out] == [s for *_, s in frames]
    np.testing.assert_allclose(out[2][1][:3, 3], [0, 0, 6.0], atol=1e-9)
