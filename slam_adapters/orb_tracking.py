"""Frame-to-keyframe tracking with ORB landmarks, shared by the stereo and monocular sources.

A keyframe holds 3D landmarks in its own camera frame (from stereo, or from
two-view triangulation), their ORB descriptors and where they were seen. Each
new frame is located against the current keyframe:

1. predict the pose with a constant-velocity model;
2. follow the landmarks seen in the previous frame into this one with pyramidal
   Lucas-Kanade, started at their projections under the prediction (sub-pixel,
   and no need for ORB to fire again on the same corner);
3. solve PnP with RANSAC from the prediction, then Levenberg-Marquardt on the
   inliers (re-selected under the refined pose);
4. if that fails (a jump, a dark or blurred frame), detect ORB in this frame and
   match the keyframe's descriptors within a wide window around each predicted
   projection, and solve again.

Tracking against a keyframe rather than the previous frame means that error
accumulates only when the keyframe changes, and a camera that stands still
accumulates none: when the median image motion of the tracked landmarks since
the previous frame is below `stationary_px`, the previous pose is held.

A failed solve (too few inliers, or a step longer than `max_step_m`) is a loss:
the frame gets the constant-velocity prediction and LOST, the caller
re-initialises, and the first frame tracked after that is RECOVERED.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from configs.poses import TrackingConfig
from slam_adapters.features import Features, match_projected
from slam_adapters.rotations import invert, rotation_angle
from slam_adapters.trajectory import PoseStatus


@dataclass
class Keyframe:
    """A keyframe: pose T_w_c (4, 4); grey image (H, W) uint8; landmarks in the keyframe's
    camera frame `points` (M, 3) with descriptors `desc` (M, 32) and image positions `xy`
    (M, 2)."""

    index: int
    T_w_c: np.ndarray
    image: np.ndarray
    points: np.ndarray
    desc: np.ndarray
    xy: np.ndarray
    last_xy: np.ndarray = field(default=None)  # (M, 2) last observed position, NaN if unseen
    ids: np.ndarray | None = None  # (M,) landmark ids in a LocalMap, where there is one

    def __post_init__(self):
        if self.last_xy is None:
            self.last_xy = self.xy.astype(np.float32).copy()


@dataclass
class TrackResult:
    """One frame's tracking: T_c_kf (4, 4) or None when lost; which landmarks were inliers
    (indices into the keyframe's arrays) and where (M', 2); median image motion since the
    previous frame (px, NaN if unknown)."""

    T_c_kf: np.ndarray | None
    landmark_idx: np.ndarray
    xy: np.ndarray
    motion_px: float
    reason: str = ""


def project(K: np.ndarray, T_c_kf: np.ndarray, points: np.ndarray, min_depth: float = 0.1
            ) -> tuple[np.ndarray, np.ndarray]:
    """((M, 2) pixels, (M,) bool in front) of keyframe points under T_c_kf."""
    X = points @ T_c_kf[:3, :3].T + T_c_kf[:3, 3]
    z = X[:, 2]
    front = z > min_depth
    uv = X[:, :2] / np.where(front, z, 1.0)[:, None]
    return (uv * [K[0, 0], K[1, 1]] + [K[0, 2], K[1, 2]]).astype(np.float32), front


KLT_LEVELS = 3


def follow(prev: np.ndarray, cur: np.ndarray, xy: np.ndarray, window: int,
           guess: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Pyramidal Lucas-Kanade of (M, 2) points from image `prev` into `cur`, started at
    `guess` (default: where they were). Returns ((M, 2) float32 positions, (M,) ok), ok
    False where tracking failed or the point left the image."""
    if len(xy) == 0:
        return np.zeros((0, 2), np.float32), np.zeros(0, bool)
    p0 = np.ascontiguousarray(xy, dtype=np.float32).reshape(-1, 1, 2)
    g = p0.copy() if guess is None else np.ascontiguousarray(guess, np.float32).reshape(-1, 1, 2)
    out, st, _ = cv2.calcOpticalFlowPyrLK(
        prev, cur, p0, g, winSize=(window, window), maxLevel=KLT_LEVELS,
        criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 20, 0.03),
        flags=cv2.OPTFLOW_USE_INITIAL_FLOW)
    out = out.reshape(-1, 2)
    h, w = cur.shape[:2]
    ok = (st.ravel() == 1) & (out[:, 0] >= 0) & (out[:, 0] < w) & (out[:, 1] >= 0) \
        & (out[:, 1] < h)
    return out, ok


def pose_to_rt(T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    rvec, _ = cv2.Rodrigues(T[:3, :3])
    return rvec, T[:3, 3].reshape(3, 1).copy()


def rt_to_pose(rvec: np.ndarray, tvec: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = cv2.Rodrigues(rvec)[0]
    T[:3, 3] = tvec.ravel()
    return T


class KeyframeTracker:
    """Locates frames against a keyframe (see the module doc). K: (3, 3) intrinsics of cam0;
    image_size: (width, height)."""

    def __init__(self, cfg: TrackingConfig, K: np.ndarray, image_size: tuple[int, int]):
        self.cfg = cfg
        self.K = np.asarray(K, dtype=np.float64)
        self.size = image_size

    def _inside(self, uv: np.ndarray, margin: float = 0.0) -> np.ndarray:
        w, h = self.size
        return ((uv[:, 0] >= -margin) & (uv[:, 0] < w + margin) & (uv[:, 1] >= -margin)
                & (uv[:, 1] < h + margin))

    def track(self, kf: Keyframe, prev: np.ndarray, cur: np.ndarray, T_c_kf_pred: np.ndarray
              ) -> TrackResult:
        """Follow the landmarks seen in the previous image into this one with Lucas-Kanade
        (started at their predicted projections), then solve the pose."""
        cfg = self.cfg
        lm = np.nonzero(np.isfinite(kf.last_xy[:, 0]))[0]
        if len(lm) < cfg.min_inliers:
            return TrackResult(None, lm, np.zeros((0, 2), np.float32), np.nan,
                               f"{len(lm)} landmarks left to follow")
        uv, front = project(self.K, T_c_kf_pred, kf.points[lm])
        guess = np.where(front[:, None], uv, kf.last_xy[lm])
        xy, ok = follow(prev, cur, kf.last_xy[lm], cfg.klt_window_px, guess)
        return self._solve(kf, lm[ok], xy[ok], T_c_kf_pred)

    def match(self, kf: Keyframe, feats: Features, T_c_kf_pred: np.ndarray, radius: float
              ) -> TrackResult:
        """Find the keyframe's landmarks among ORB features `feats` of the current image
        within `radius` px of their predicted projections, then solve the pose. The retry
        after Lucas-Kanade failed (a jump, a blurred or dark frame)."""
        cfg = self.cfg
        uv, front = project(self.K, T_c_kf_pred, kf.points)
        cand = np.nonzero(front & self._inside(uv, 10.0))[0]
        qi, ti = match_projected(uv[cand], kf.desc[cand], feats, radius, cfg.max_hamming,
                                 cfg.ratio)
        return self._solve(kf, cand[qi], feats.xy[ti].copy(), T_c_kf_pred)

    def _solve(self, kf: Keyframe, lm: np.ndarray, xy: np.ndarray, T_c_kf_pred: np.ndarray
               ) -> TrackResult:
        """PnP RANSAC from the prediction, LM refinement, inliers re-selected under it."""
        cfg = self.cfg
        if len(lm) < cfg.min_inliers:
            return TrackResult(None, lm, xy, np.nan, f"{len(lm)} correspondences")
        obj = kf.points[lm].astype(np.float64)
        img = xy.astype(np.float64)
        rvec, tvec = pose_to_rt(T_c_kf_pred)
        try:
            ok, rvec, tvec, inl = cv2.solvePnPRansac(
                obj, img, self.K, None, rvec, tvec, useExtrinsicGuess=True,
                iterationsCount=cfg.pnp_iterations, reprojectionError=cfg.pnp_reprojection_px,
                confidence=0.999, flags=cv2.SOLVEPNP_ITERATIVE)
        except cv2.error:
            ok, inl = False, None
        if not ok or inl is None or len(inl) < cfg.min_inliers:
            n = 0 if inl is None else len(inl)
            return TrackResult(None, lm, xy, np.nan, f"{n} PnP inliers of {len(lm)}")
        inl = inl.ravel()
        for _ in range(2):
            rvec, tvec = cv2.solvePnPRefineLM(obj[inl], img[inl], self.K, None, rvec, tvec)
            # Re-select inliers under the refined pose: RANSAC's set came from a minimal sample.
            uv, front = project(self.K, rt_to_pose(rvec, tvec), obj)
            inl = np.nonzero(front & (np.linalg.norm(uv - img, axis=1)
                                      < cfg.pnp_reprojection_px))[0]
            if len(inl) < cfg.min_inliers:
                return TrackResult(None, lm, xy, np.nan, f"{len(inl)} inliers after refinement")
        rvec, tvec = cv2.solvePnPRefineLM(obj[inl], img[inl], self.K, None, rvec, tvec)
        lm, xy = lm[inl], xy[inl]
        prev = kf.last_xy[lm]
        seen = np.isfinite(prev[:, 0])
        motion = float(np.median(np.linalg.norm(xy[seen] - prev[seen], axis=1))) \
            if seen.sum() >= cfg.min_inliers else np.nan
        return TrackResult(rt_to_pose(rvec, tvec), lm, xy, motion)


@dataclass
class MotionState:
    """Pose bookkeeping of a visual odometry run: the last pose, the constant-velocity model
    (the last relative motion, in the camera frame) and how long tracking has been lost."""

    T_w_last: np.ndarray = field(default_factory=lambda: np.eye(4))
    velocity: np.ndarray = field(default_factory=lambda: np.eye(4))
    lost_run: int = 0
    lost_total: int = 0
    recovered_total: int = 0
    held_total: int = 0

    def predict(self, max_lost_predict: int) -> np.ndarray:
        """Constant velocity; after `max_lost_predict` lost frames in a row, hold still."""
        if self.lost_run >= max_lost_predict:
            return self.T_w_last.copy()
        return self.T_w_last @ self.velocity

    def accept(self, T_w_c: np.ndarray) -> PoseStatus:
        """Take a tracked pose; RECOVERED if it ends a loss."""
        self.velocity = invert(self.T_w_last) @ T_w_c
        self.T_w_last = T_w_c
        if self.lost_run:
            self.lost_run = 0
            self.recovered_total += 1
            return PoseStatus.RECOVERED
        return PoseStatus.TRACKED

    def hold(self) -> PoseStatus:
        """The camera stands still: keep the pose, zero the velocity."""
        self.velocity = np.eye(4)
        self.held_total += 1
        if self.lost_run:
            self.lost_run = 0
            self.recovered_total += 1
            return PoseStatus.RECOVERED
        return PoseStatus.TRACKED

    def lose(self, T_w_pred: np.ndarray) -> PoseStatus:
        self.T_w_last = T_w_pred
        self.lost_run += 1
        self.lost_total += 1
        return PoseStatus.LOST


def step_is_plausible(T_prev: np.ndarray, T_new: np.ndarray, max_step_m: float) -> bool:
    d = invert(T_prev) @ T_new
    return bool(np.linalg.norm(d[:3, 3]) <= max_step_m and rotation_angle(d[:3, :3]) < 0.5)


def track_frame(tracker: KeyframeTracker, extractor, kf: Keyframe, prev_image: np.ndarray,
                image: np.ndarray, T_w_pred: np.ndarray, relocalise_radius_px: float
                ) -> tuple[TrackResult, np.ndarray | None, Features | None]:
    """Track `image` against keyframe `kf`: optical flow from the previous image first,
    ORB descriptor matching around the predicted pose if that fails.

    Returns (result, T_w_c or None when lost, the ORB features if they were detected).
    """
    T_c_kf_pred = invert(T_w_pred) @ kf.T_w_c
    res = tracker.track(kf, prev_image, image, T_c_kf_pred)
    feats = None
    if res.T_c_kf is None:
        feats = extractor.detect(image)
        res = tracker.match(kf, feats, T_c_kf_pred, relocalise_radius_px)
    T_w_c = None if res.T_c_kf is None else kf.T_w_c @ invert(res.T_c_kf)
    return res, T_w_c, feats
