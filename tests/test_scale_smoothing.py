"""Which keyframe scales a monocular frame takes (slam_adapters.scale_smoothing, orb-mono's
`depth_scale.smoothing`): the centred median follows a map unit that drifts, the running
median lags it, and frames still come out before the run ends."""
from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from configs.poses import MonoOrbConfig
from slam_adapters.orb_mono import MonoOrbSource
from slam_adapters.scale_smoothing import centred_scale, running_scale
from slam_adapters.trajectory import PoseStatus


def test_centred_scale_takes_the_nearest_keyframes_once_no_later_one_can_be_nearer():
    est = [(1, k, float(k), 50) for k in range(0, 30, 3)]  # keyframes 0, 3, ..., 27
    # Frame 13 with 4 keyframes: 12, 15 (distance 1, 2), 9 (4), 18 (5).
    s, final = centred_scale(13, 1, est, 4, newest_frame=29, newest_map=1)
    assert final and s == np.median([12.0, 15.0, 9.0, 18.0])
    # Processed only up to frame 16: a keyframe at 17 would be nearer than 18 -> not final.
    part = [e for e in est if e[1] <= 16]
    assert centred_scale(13, 1, part, 4, newest_frame=16, newest_map=1) == (None, False)
    # The map is over (a new one started, or the run ended): final with what it has.
    assert centred_scale(13, 1, part, 4, newest_frame=16, newest_map=2) == (
        float(np.median([12.0, 15.0, 9.0, 6.0])), True)
    assert centred_scale(13, 1, part, 4)[1]
    # A map with no estimate of its own takes every map's nearest once it is over.
    assert centred_scale(40, 2, est, 2, newest_frame=41, newest_map=2) == (None, False)
    assert centred_scale(40, 2, est, 2) == (float(np.median([27.0, 24.0])), True)
    assert centred_scale(5, 1, [], 4) == (None, True)
    # The running median: the newest map's last `window`.
    assert running_scale(est + [(2, 31, 100.0, 50)], 3) == 100.0
    assert running_scale(est, 3) == 24.0 and running_scale([], 3) is None


class _DriftingMap(MonoOrbSource):
    """orb-mono with a stand-in odometry: one map unit of forward motion a frame, the map's
    unit `unit(i)` metres at frame i, an exact keyframe scale every `every` frames."""

    def __init__(self, smoothing: str, n: int, unit, every: int = 3):
        super().__init__(MonoOrbConfig(scale_policy="depth",
                                       depth_scale={"smoothing": smoothing, "window": 10}))
        self.n, self.unit, self.every = n, unit, every
        self.produced = 0

    def _internal(self, seq):
        self._last = SimpleNamespace(depth_scales=[], n_inits=1,
                                     depth_scaler=SimpleNamespace(seconds=0.0))
        for i in range(self.n):
            if i % self.every == 0:
                self._last.depth_scales.append((1, i, self.unit(i), 100))
            T = np.eye(4)
            T[2, 3] = float(i)
            self.produced = i + 1
            yield i, T, PoseStatus.TRACKED


def _run(smoothing: str, n: int = 100):
    unit = lambda i: 1.0 + 0.01 * i  # the map's unit drifts from 1 to 2 m over the run
    src = _DriftingMap(smoothing, n, unit)
    frames, produced = [], []
    for i, T, st in src._depth(None):
        frames.append((i, T))
        produced.append(src.produced)
    P = np.array([T for _, T in frames])
    path = float(np.linalg.norm(np.diff(P[:, :3, 3], axis=0), axis=1).sum())
    true = sum(unit(i) for i in range(1, n))
    return [i for i, _ in frames], 100 * (path / true - 1), produced, src


def test_centred_smoothing_follows_a_drifting_unit_that_the_running_median_lags():
    order, err_c, produced, src = _run("centred")
    order_r, err_r, _, _ = _run("running")
    print(f"path error: centred {err_c:+.2f} %, running {err_r:+.2f} %")
    assert order == order_r == list(range(100))  # every frame once, in order
    # The running median of the last 10 keyframes (30 frames) is ~14 frames late: -8 %.
    assert err_r < -5.0, err_r
    assert abs(err_c) < 1.0, err_c
    # Offline but not whole-run: frame 0 comes out once its 10 nearest keyframes (0..27)
    # are known, long before the run ends; the last frames at the end.
    assert produced[0] <= 30 and produced[-1] == 100
    assert src._scale_info["scale"] > 1.8  # the last frame's scale, near the end's 2 m a unit


class _DriftingRoad(MonoOrbSource):
    """orb-mono's ground-height with a stand-in odometry: one map unit of forward motion a
    frame, a road height every 3 frames exact for the map's unit `unit(i)` (metres at frame
    i); at frame `restart` a new map begins whose unit is 3x the old one's."""

    def __init__(self, smoothing: str, n: int, unit, restart: int):
        super().__init__(MonoOrbConfig(scale_policy="ground-height", ground_smoothing=smoothing,
                                       ground_window=7))
        self.n, self.unit, self.restart = n, unit, restart

    def metres_per_unit(self, i: int) -> float:
        return self.unit(i) * (3.0 if i >= self.restart else 1.0)

    def _internal(self, seq):
        self._last = SimpleNamespace(heights=[], n_inits=1)
        for i in range(self.n):
            if i == self.restart:
                self._last.n_inits = 2
            if i % 3 == 0:  # the camera's 1.65 m in this frame's map units
                self._last.heights.append((self._last.n_inits, i, 1.65 / self.metres_per_unit(i)))
            T = np.eye(4)
            T[2, 3] = float(i)
            yield i, T, PoseStatus.TRACKED


def test_ground_height_takes_its_own_maps_nearest_heights():
    """ground_smoothing: the centred median follows a drifting unit, the running one lags; and
    neither takes a height of the map before a restart (its unit is another)."""
    n, restart = 90, 60
    unit = lambda i: 1.0 + 0.01 * i
    errs = {}
    for smoothing in ("centred", "running"):
        src = _DriftingRoad(smoothing, n, unit, restart)
        out = list(src._ground_height(None))
        assert [i for i, *_ in out] == list(range(n))
        step = np.linalg.norm(np.diff(np.array([T[:3, 3] for _, T, _ in out]), axis=0), axis=1)
        true = np.array([src.metres_per_unit(i) for i in range(1, n)])
        errs[smoothing] = 100 * (step / true - 1)
        # The new map's frames: scaled by its own heights (3x units), never the old map's.
        assert np.all(np.abs(errs[smoothing][restart + 3:]) < 10), smoothing
    print({k: (float(v[:restart - 1].mean()), float(np.abs(v[restart:]).max())) for k, v in errs.items()})
    assert abs(errs["centred"][:restart - 1].mean()) < 0.5
    assert errs["running"][:restart - 1].mean() < -3.0  # the last 7 (21 frames): ~10 late
