"""orb-mono's scale policies: how the monocular map's unit becomes metres
(`configs.poses.MonoOrbConfig.scale_policy`).

Frames and units. Poses come in as `orb_mono.MonoOrbOdometry` emits them: `T_map_cam`
(4, 4), the tracked camera (`MonoOrbConfig.camera`) relative to its first frame, the
translation in the map's unit (the first initialisation's baseline is 1; a new map after a
loss has a unit of its own), each with its map id (the odometry's initialisation count when
the frame came out). They go out as the same camera's poses relative to its first frame with
the translation in metres ('sim3-to-gt' also moves and turns them onto the ground truth, taken
as that camera's relative to its first frame); `orb_mono` applies the (metric) lever arm to
cam0 (`base.to_cam0`) only after that, so the scale is fixed in the camera's own frame. A
scale is metres per map unit.

- 'none': the map's unit as it is (`orb_mono` passes the frames through).
- 'sim3-to-gt' (`scale_by_sim3_to_gt`): the whole run aligned to ground truth by the Sim(3)
  of its frames that are not LOST (all of them when fewer than 3 are), which also moves and
  turns it; ground truth needed.
- 'depth' (`scale_by_depth`): the keyframe scales `MonoOrbOdometry.depth_scales`, the robust
  median ratio of AFNet's single-view depth to the map's depth at each keyframe
  (`depth_scale.DepthScaler`, options `configs.poses.DepthScaleConfig`); each frame's motion
  is scaled by the median of `depth_scale.window` keyframe scales of its map, those nearest
  to it before and after (`smoothing: centred`) or the last ones (`running`; the previous
  map's while a new one has none yet): `scale_smoothing`.
- 'ground-height' (`scale_by_ground_height`): the camera's height above the road at each
  keyframe in map units, `MonoOrbOdometry.heights` (`ground_plane.road_height`), gives the
  keyframe scale `camera_height_m / height`, smoothed over the keyframes of its map as the
  depth scale is (`ground_smoothing`, `ground_window`).

The two keyframe policies chain the map's frame-to-frame motions with their translation
scaled (`chain_scaled`); frames come out in order, each once its scale is final, those before
the first estimate waiting for it. A run that never gets one keeps the map's unit and says
so in its info (`scale`: None).
"""
from __future__ import annotations

from collections import deque
from typing import Callable, Generator, Iterable, Sequence

import numpy as np

from configs.poses import DepthScaleConfig, MonoOrbConfig
from slam_adapters.metrics import align_poses
from slam_adapters.rotations import invert
from slam_adapters.scale_smoothing import Estimate, centred_scale, running_scale
from slam_adapters.trajectory import PoseStatus

#: (frame, T_map_cam (4, 4), status): a pose in the map's unit, or in metres once scaled.
Frame = tuple[int, np.ndarray, PoseStatus]
#: (frame, T_map_cam (4, 4) in map units, status, map id).
MappedFrame = tuple[int, np.ndarray, PoseStatus, int]
#: scale_of(frame, map id, newest frame, newest map) -> (metres per map unit or None, final).
ScaleOf = Callable[[int, int, int | None, int | None], tuple[float | None, bool]]
#: (map id, keyframe index, camera height above the road in map units).
Height = tuple[int, int, float]


def chain_scaled(frames: Iterable[MappedFrame],
                 scale_of: ScaleOf) -> Generator[Frame, None, float | None]:
    """Chain the map's frame-to-frame motions with their translation scaled to metres.

    scale_of(frame, map id, newest frame, newest map) -> (metres per map unit or None,
    final): the scale of a frame of that map while the odometry has reached the newest
    frame and map (both None at the end of the run). Frames come out in order, each once
    its scale is final; a frame without a scale keeps the map's unit. Returns the scale of
    the last frame that had one (None when none had).
    """
    waiting: deque[MappedFrame] = deque()
    chain = {"out": None, "int": None, "scale": None}

    def emit(s):
        i, T, st, _ = waiting.popleft()
        if s is not None:
            chain["scale"] = s
        s = 1.0 if s is None else s
        if chain["out"] is None:
            out = T.copy()
            out[:3, 3] *= s
        else:
            rel = invert(chain["int"]) @ T
            rel[:3, 3] *= s
            out = chain["out"] @ rel
        chain["out"], chain["int"] = out, T
        return i, out.copy(), st

    newest = -1
    for i, T, st, map_id in frames:
        waiting.append((i, T, st, map_id))
        newest = max(newest, i)
        while waiting:
            s, final = scale_of(waiting[0][0], waiting[0][3], newest, map_id)
            if not final:
                break
            yield emit(s)
    while waiting:
        yield emit(scale_of(waiting[0][0], waiting[0][3], None, None)[0])
    return chain["scale"]


def _smoothed(estimates: Callable[[], Sequence[Estimate]], window: int,
              centred: bool) -> ScaleOf:
    """scale_of for `chain_scaled` from keyframe estimates (read at each call: the odometry
    adds them as it runs), `scale_smoothing`'s centred or running median."""

    def scale(frame, map_id, newest_frame, newest_map):
        est = estimates()
        if centred:
            return centred_scale(frame, map_id, est, window, newest_frame, newest_map)
        s = running_scale(est, window)
        return s, s is not None or newest_frame is None

    return scale


def scale_by_depth(frames: Iterable[MappedFrame], cfg: DepthScaleConfig,
                   depth_scales: Callable[[], Sequence[Estimate]]
                   ) -> Generator[Frame, None, dict]:
    """'depth': the frames in metres by the single-view depth's keyframe scales; returns the
    run's scale info (`scale`, `scale_estimates`, `keyframe_scale_spread`: the keyframe
    scales' 75th over 25th percentile less 1, `depth_points_median`).

    depth_scales(): the odometry's `(map id, keyframe, metres per map unit, points used)` so
    far."""
    scale = yield from chain_scaled(frames, _smoothed(depth_scales, cfg.window,
                                                      cfg.smoothing == "centred"))
    est = depth_scales()
    ks = np.array([s for _, _, s, _ in est])
    return {
        "scale": scale, "scale_estimates": len(ks),
        "keyframe_scale_spread": (float(np.percentile(ks, 75) / np.percentile(ks, 25) - 1)
                                  if len(ks) else None),
        "depth_points_median": int(np.median([n for *_, n in est])) if len(ks) else 0}


def scale_by_ground_height(frames: Iterable[MappedFrame], cfg: MonoOrbConfig,
                           heights: Callable[[], Sequence[Height]]
                           ) -> Generator[Frame, None, dict]:
    """'ground-height': the frames in metres so that the camera stands `camera_height_m`
    above the road: per frame, the median of `ground_window` keyframe scales (camera height
    over the measured height) of its map, the nearest to it (`ground_smoothing: centred`) or
    the last ones (`running`). Returns the run's scale info (`scale`, `height_estimates`).

    heights(): the odometry's `(map id, keyframe, camera height in map units)` so far."""

    def estimates() -> list[Estimate]:
        return [(m, k, cfg.camera_height_m / h, 1) for m, k, h in heights()]

    scale = yield from chain_scaled(frames, _smoothed(estimates, cfg.ground_window,
                                                      cfg.ground_smoothing == "centred"))
    return {"scale": scale, "height_estimates": len(heights())}


def scale_by_sim3_to_gt(frames: Iterable[Frame], n: int, gt_w_cam0: np.ndarray,
                        T_cam_cam0: np.ndarray | None = None) -> tuple[list[Frame], float]:
    """'sim3-to-gt': all `n` frames of the run aligned to ground truth by one Sim(3).

    gt_w_cam0: (n, 4, 4) the sequence's ground truth `T_w_cam0`; T_cam_cam0: the tracked
    camera's extrinsics when it is not cam 0 (None for cam 0), to align to that camera's
    ground truth relative to its first frame (the map's frame). Frames LOST are left out of
    the fit unless fewer than 3 others remain. Returns the aligned frames (in order, in
    metres, in the frame of the ground truth they were aligned to) and the Sim(3)'s scale
    (metres per map unit)."""
    poses = np.empty((n, 4, 4))
    status = np.empty(n, np.int8)
    for i, T, s in frames:
        poses[i], status[i] = T, s
    usable = status != PoseStatus.LOST
    if usable.sum() < 3:
        usable[:] = True
    gt = gt_w_cam0
    if T_cam_cam0 is not None:
        # Ground truth of this camera relative to its first frame (the map's frame).
        T_c0_c = np.linalg.inv(T_cam_cam0)
        gt = np.linalg.inv(T_c0_c) @ gt @ T_c0_c
    aligned, S = align_poses(poses, gt, "sim3", usable)
    scale = float(np.cbrt(np.linalg.det(S[:3, :3])))
    return [(i, aligned[i], PoseStatus(int(status[i]))) for i in range(n)], scale
