"""Which keyframe scales a frame's motion is scaled by (orb-mono's `scale_policy: depth`).

A monocular map's unit drifts along a drive (on the KITTI raw excerpt by 11 % over 56
frames, benchmarks/RESULTS_poses.md), and each keyframe's estimate of it is noisy. The
running median of the last keyframes (`smoothing: running`) follows the drift late; an
offline run can look ahead, so `smoothing: centred` (the default) scales each frame by the
median of the keyframe scales of its map nearest to it in frame index, before and after.

Estimates are `(map id, keyframe index, metres per map unit, points used)`, as
`MonoOrbOdometry.depth_scales` keeps them; the map id counts initialisations (a new map
after a loss has a unit of its own).
"""
from __future__ import annotations

from typing import Sequence

import numpy as np

Estimate = tuple[int, int, float, int]


def running_scale(estimates: Sequence[Estimate], window: int) -> float | None:
    """Median of the newest map's last `window` keyframe scales; None before any."""
    if not estimates:
        return None
    current = [s for m, _, s, _ in estimates if m == estimates[-1][0]]
    return float(np.median(current[-window:]))


def centred_scale(frame: int, map_id: int, estimates: Sequence[Estimate], window: int,
                  newest_frame: int | None = None,
                  newest_map: int | None = None) -> tuple[float | None, bool]:
    """(metres per map unit of `frame`, whether later keyframes can still change it).

    The median of the `window` scales of map `map_id` whose keyframes are nearest to
    `frame` (ties: the earlier keyframe). newest_frame / newest_map: the last frame
    processed and the map it is in; None when the run is over. A keyframe still to come
    lies after newest_frame, so the choice is final once `window` keyframes lie nearer
    than that, or once the map is over. A map with no estimate of its own takes the
    nearest of every map's once it is over; with none at all the scale is None.
    """
    over = newest_frame is None or (newest_map is not None and newest_map > map_id)
    own = sorted((abs(k - frame), k, s) for m, k, s, _ in estimates if m == map_id)
    if not own:
        if not over:
            return None, False
        own = sorted((abs(k - frame), k, s) for _, k, s, _ in estimates)
        if not own:
            return None, True
    chosen = own[:window]
    if not over and (len(chosen) < window or chosen[-1][0] > newest_frame - frame):
        return None, False
    return float(np.median([s for *_, s in chosen])), True
