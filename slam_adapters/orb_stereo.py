"""`orb-stereo` (the paper's ORB2): metric stereo visual odometry with OpenCV ORB.

Per frame: the left image (cam0) is tracked against the current keyframe
(`orb_tracking`: landmarks followed with Lucas-Kanade, PnP RANSAC, ORB
re-matching as the fallback). A keyframe is made when the tracked landmarks run
low, the camera has travelled or turned far from the keyframe, or tracking was
lost; only then are ORB features detected in both images (cam0 and cam1),
matched along the same rectified row, refined to sub-pixel disparity (zero-mean
SAD and a parabola, as ORB-SLAM2 does) and triangulated (z = f b / d), which
gives the metric scale. Landmarks followed from the old keyframe into the new
one keep their 3D position (moved into the new frame), so that the map, not the
last frame's stereo, carries the scale from keyframe to keyframe.

A stereo pair needs no motion to start, so a loss is repaired at once: the lost
frame gets the constant-velocity prediction (LOST) and becomes a keyframe.
"""
from __future__ import annotations

from typing import Callable, Iterator

import cv2
import numpy as np

from afmap_core.errors import DataError
from afmap_core.kitti import KittiSequence
from configs.poses import StereoOrbConfig
from slam_adapters.base import PoseEstimate, PoseSource, grey_image, to_cam0
from slam_adapters.features import (Features, OrbExtractor, match_stereo, refine_disparity,
                                    unoccupied)
from slam_adapters.orb_tracking import (Keyframe, KeyframeTracker, MotionState, step_is_plausible,
                                        track_frame)
from slam_adapters.rotations import invert, rotation_angle
from slam_adapters.trajectory import PoseStatus


class StereoOrbOdometry:
    """The stereo tracker of one run. K: (3, 3) intrinsics of the left camera; baseline in
    metres. Poses are of the left camera relative to its first frame (cam0 for (0, 1))."""

    def __init__(self, cfg: StereoOrbConfig, K: np.ndarray, baseline: float,
                 image_size: tuple[int, int]):
        self.cfg = cfg
        self.K = K
        cv2.setRNGSeed(cfg.seed)  # OpenCV's RANSAC draws from its global generator
        self.fb = float(K[0, 0] * baseline)
        self.size = image_size
        self.extractor = OrbExtractor(cfg.features)
        self.tracker = KeyframeTracker(cfg.tracking, K, image_size)
        self.state = MotionState()
        self.keyframe: Keyframe | None = None
        self.prev_image: np.ndarray | None = None
        self.n_keyframes = 0

    def process(self, index: int, left: np.ndarray, right: Callable[[], np.ndarray]
                ) -> tuple[np.ndarray, PoseStatus]:
        """(4, 4) pose and status of the next frame; `right` reads the right image on demand."""
        tc = self.cfg.tracking
        st = self.state
        if self.keyframe is None:
            self._make_keyframe(index, left, self.extractor.detect(left), right(), np.eye(4), None)
            self.prev_image = left
            return np.eye(4), PoseStatus.TRACKED
        kf = self.keyframe
        T_pred = st.predict(tc.max_lost_predict)
        res, T_w_c, feats = track_frame(self.tracker, self.extractor, kf, self.prev_image, left,
                                        T_pred, tc.relocalise_radius_px)
        if T_w_c is not None and not step_is_plausible(st.T_w_last, T_w_c, tc.max_step_m):
            T_w_c = None
        self.prev_image = left
        if T_w_c is None:
            status = st.lose(T_pred)
            # Re-initialise at the predicted pose: stereo needs no motion to start again.
            feats = self.extractor.detect(left) if feats is None else feats
            self._make_keyframe(index, left, feats, right(), T_pred, None)
            return T_pred, status
        kf.last_xy[:] = np.nan
        kf.last_xy[res.landmark_idx] = res.xy
        if np.isfinite(res.motion_px) and res.motion_px < tc.stationary_px:
            return st.T_w_last.copy(), st.hold()
        status = st.accept(T_w_c)
        if self._needs_keyframe(kf, T_w_c, len(res.landmark_idx)):
            feats = self.extractor.detect(left) if feats is None else feats
            self._make_keyframe(index, left, feats, right(), T_w_c, res)
        return T_w_c, status

    def _needs_keyframe(self, kf: Keyframe, T_w_c: np.ndarray, n_tracked: int) -> bool:
        cfg, tc = self.cfg, self.cfg.tracking
        d = invert(kf.T_w_c) @ T_w_c
        return (n_tracked < tc.keyframe_min_inliers
                or n_tracked < tc.keyframe_inlier_ratio * len(kf.points)
                or np.linalg.norm(d[:3, 3]) > cfg.keyframe_max_translation_m
                or np.degrees(rotation_angle(d[:3, :3])) > cfg.keyframe_max_rotation_deg)

    def stereo_points(self, left: np.ndarray, feats: Features, right: np.ndarray
                      ) -> tuple[np.ndarray, np.ndarray]:
        """(left feature index (M,), (M, 3) points in cam0) from stereo matching."""
        cfg = self.cfg
        rf = self.extractor.detect(right)
        max_disp = self.fb / cfg.min_depth_m
        li, ri = match_stereo(feats, rf, max_disp, cfg.row_tolerance_px, cfg.stereo_max_hamming,
                              cfg.stereo_ratio)
        pl = feats.xy[li]
        matched = pl[:, 0] - rf.xy[ri, 0]
        disp = refine_disparity(left, right, pl, matched)
        z = self.fb / np.where(disp > 0, disp, np.nan)
        keep = select_landmarks(z, self.fb / np.maximum(matched, 1e-6), cfg)
        li, pl, z = li[keep], pl[keep], z[keep]
        K = self.K
        X = np.stack([(pl[:, 0] - K[0, 2]) * z / K[0, 0], (pl[:, 1] - K[1, 2]) * z / K[1, 1], z],
                     axis=1)
        return li, X.astype(np.float64)

    def _make_keyframe(self, index: int, left: np.ndarray, feats: Features, right: np.ndarray,
                       T_w_c: np.ndarray, res) -> None:
        li, X = self.stereo_points(left, feats, right)
        desc, xy = feats.desc[li], feats.xy[li]
        if res is not None and self.keyframe is not None and len(res.landmark_idx):
            # Landmarks followed into this frame keep the map's 3D position (moved into the
            # new keyframe's frame), so the map, not this frame's stereo, carries the scale.
            old = self.keyframe
            T_c_kf = invert(T_w_c) @ old.T_w_c
            P_old = old.points[res.landmark_idx] @ T_c_kf[:3, :3].T + T_c_kf[:3, 3]
            # New stereo points within a few pixels of a followed landmark are the same point.
            new = unoccupied(xy, [res.xy], left.shape)
            X = np.concatenate([P_old, X[new]])
            desc = np.concatenate([old.desc[res.landmark_idx], desc[new]])
            xy = np.concatenate([res.xy.astype(np.float32), xy[new]])
        self.keyframe = Keyframe(index, T_w_c.copy(), left, X, desc, xy.astype(np.float32))
        self.n_keyframes += 1


def select_landmarks(z: np.ndarray, z_match: np.ndarray, cfg: StereoOrbConfig) -> np.ndarray:
    """(M,) bool: which stereo points of a keyframe become landmarks.

    z: depths (M,) from the refined disparity (NaN where refinement failed); z_match: depths
    from the matched keypoints' disparity. Points within [min_depth_m, max_depth_m]; but a
    keyframe with fewer than min_keyframe_points within near_depth_m keeps every point up
    to far_depth_m. The range is applied to z_match, not z: a cut on the measurement
    itself keeps, near the cut, the points measured too near and drops those measured too
    far.

    Why (benchmarks/RESULTS_poses.md): on synthetic highways, whose features lie mostly
    beyond 45 m, the 60 m cut left a thin band of far points, every frame a keyframe and
    the map 3-13 % short (drift 3.1 and 15.7 % on seeds 901 and 903); every point up to
    1000 m gives 0.1-0.5 %. On KITTI 06 (256+ points within 30 m in every keyframe) far
    points add noise (1.22 % drift with all of them, 1.05 % with the cut), so the cut stays
    where near points are plenty.
    """
    ok = np.isfinite(z) & (z_match >= cfg.min_depth_m) & (z <= cfg.far_depth_m)
    near = np.count_nonzero(ok & (z_match <= cfg.near_depth_m))
    if near < cfg.min_keyframe_points:  # few near points (a highway): all of them
        return ok
    return ok & (z_match <= cfg.max_depth_m)


class StereoOrbSource(PoseSource):
    name = "orb-stereo"
    metric = True

    def __init__(self, cfg: StereoOrbConfig):
        self.cfg = cfg
        self._last: StereoOrbOdometry | None = None

    def check(self, seq: KittiSequence) -> None:
        left, right = self.cfg.cameras
        seq.require_camera(left)
        seq.require_camera(right)
        # Camera centres in cam0 coordinates are -t of T_cam_cam0 = [I | t].
        x_left = -seq.calib.T_cam_cam0(left)[0, 3]
        x_right = -seq.calib.T_cam_cam0(right)[0, 3]
        if not x_right > x_left:
            raise DataError(f"cameras {left} and {right} are not a left-right stereo pair in "
                            f"{seq.calib.path}: camera {right} sits {x_right - x_left:+.3f} m "
                            f"along x from camera {left}; expected a positive baseline",
                            seq.calib.path)

    def _stream(self, seq: KittiSequence) -> Iterator[PoseEstimate]:
        left, right = self.cfg.cameras
        vo = StereoOrbOdometry(self.cfg, seq.calib.K(left), seq.calib.baseline(right, left),
                               seq.image_size(left))
        self._last = vo
        for i in range(len(seq)):
            T, status = vo.process(i, grey_image(seq, i, left),
                                   lambda i=i: grey_image(seq, i, right))
            yield PoseEstimate(i, float(seq.times[i]), to_cam0(seq, left, T), status)

    def info(self) -> dict:
        if self._last is None:
            return {}
        s = self._last.state
        return {"keyframes": self._last.n_keyframes, "lost": s.lost_total,
                "recovered": s.recovered_total, "held": s.held_total}
