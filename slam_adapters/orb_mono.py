"""`orb-mono` (the paper's ORB1): monocular visual odometry with OpenCV ORB on one camera.

The camera is `MonoOrbConfig.camera`: any camera the sequence has (cam 0 by
default, else the sequence's first camera, e.g. cam 2 of a KITTI raw drive).
The odometry runs in that camera's frame; poses come out as `T_w_cam0` through
the rig's calibration (`to_cam0`).

1. Initialisation: ORB features of a reference frame are followed with
   Lucas-Kanade until their median image motion exceeds `init_min_parallax_px`;
   then the essential matrix (RANSAC), `recoverPose` and triangulation give the
   first landmarks, in a unit where the first baseline is 1. Frames waiting for
   the initialisation are located afterwards by PnP against those landmarks
   (INTERPOLATED where that fails). A car standing still never initialises a
   map from noise: it waits, holding the pose.
2. Tracking: frame-to-keyframe PnP (`orb_tracking`), the scale carried by the
   landmarks.
3. Keyframes: when the tracked landmarks run low or the median image motion
   since the keyframe exceeds `keyframe_parallax_px`, ORB features of the
   previous keyframe that were followed up to now (candidates) are triangulated
   with the two poses and join the landmarks that were followed.
4. Loss: constant-velocity prediction (LOST), then a fresh two-view
   initialisation whose baseline is given the length the motion model predicts,
   so the map continues at about the same scale; its first pose is RECOVERED.
5. Scale evidence, in map units, for the scale policies (`mono_scale`, which turns the
   map's unit into metres; see `configs.poses.MonoOrbConfig`): with 'depth', each
   keyframe (the initialisation's second frame included) gets AFNet's single-view scale
   from `depth_scale.DepthScaler` (options `configs.poses.DepthScaleConfig`): the robust
   median ratio of the network's depth to the map's depth of dense points (optical flow to
   the previous frame, triangulated with the tracked motion: `dense_flow`) or of the
   landmarks the keyframe observes (`depth_scales`); with 'ground-height', the camera's
   height above the road at each keyframe (`ground_plane.road_height`: the road patch ahead
   aligned between the previous keyframe and this one by the plane homography; between the
   previous frame and this one when the keyframes lie more than `ground_max_baseline`
   camera heights apart: `heights`). Both are tagged with their map (the initialisation
   count): a new map after a loss has a unit of its own.

`MonoOrbSource` runs the odometry and hands its frames and evidence to the configured
policy (`mono_scale`); the scale is fixed in the camera's own frame, then the (metric)
lever arm to cam0 is applied.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Iterator

import cv2
import numpy as np

from afmap_core.errors import DataError
from afmap_core.kitti import KittiSequence
from afmap_core.kitti_raw import ground_truth_hint
from configs.poses import MonoOrbConfig
from slam_adapters.base import PoseEstimate, PoseSource, grey_image, to_cam0
from slam_adapters.depth_scale import DepthScaler
from slam_adapters.features import Features, OrbExtractor, unoccupied
from slam_adapters.ground_plane import road_height
from slam_adapters.local_map import LocalMap
from slam_adapters.mono_scale import (MappedFrame, scale_by_depth, scale_by_ground_height,
                                      scale_by_sim3_to_gt)
from slam_adapters.orb_tracking import (Keyframe, KeyframeTracker, MotionState, follow, project,
                                        track_frame)
from slam_adapters.rotations import interpolate_pose, invert, make_pose
from slam_adapters.trajectory import PoseStatus


def triangulate(K: np.ndarray, T_b_a: np.ndarray, xa: np.ndarray, xb: np.ndarray,
                max_reproj_px: float, min_angle_deg: float) -> tuple[np.ndarray, np.ndarray]:
    """Points (M, 3) in frame a from pixels xa, xb (M, 2) of cameras a (at the origin) and b
    (T_b_a), and (M,) bool: in front of both, reprojecting within max_reproj_px and seen
    under a ray angle of at least min_angle_deg."""
    if len(xa) == 0:
        return np.zeros((0, 3)), np.zeros(0, bool)
    Pa = K @ np.hstack([np.eye(3), np.zeros((3, 1))])
    Pb = K @ T_b_a[:3]
    Xh = cv2.triangulatePoints(Pa, Pb, xa.T.astype(np.float64), xb.T.astype(np.float64))
    w = Xh[3]
    ok = np.abs(w) > 1e-12
    X = (Xh[:3] / np.where(ok, w, 1.0)).T
    Xb = X @ T_b_a[:3, :3].T + T_b_a[:3, 3]
    ok &= (X[:, 2] > 0) & (Xb[:, 2] > 0)
    ua, fa = project(K, np.eye(4), X, 1e-6)
    ub, fb = project(K, T_b_a, X, 1e-6)
    ok &= fa & fb & (np.linalg.norm(ua - xa, axis=1) < max_reproj_px) \
        & (np.linalg.norm(ub - xb, axis=1) < max_reproj_px)
    ca = -T_b_a[:3, :3].T @ T_b_a[:3, 3]  # centre of b in frame a
    ra = X / np.linalg.norm(X, axis=1, keepdims=True)
    rb = X - ca
    rb /= np.maximum(np.linalg.norm(rb, axis=1, keepdims=True), 1e-12)
    cos = np.clip((ra * rb).sum(axis=1), -1.0, 1.0)
    ok &= np.degrees(np.arccos(cos)) >= min_angle_deg
    return X, ok


@dataclass
class _InitState:
    """A two-view initialisation in progress: ORB features of the reference frame
    followed frame by frame; `history` keeps their positions in each waiting frame."""

    index: int
    T_w_ref: np.ndarray
    feats: Features
    last: np.ndarray
    first: bool
    history: list = field(default_factory=list)  # (index, (N, 2) positions, held)


class MonoOrbOdometry:
    """The monocular tracker of one run. Poses come out in the map's own unit.

    `process` returns the frames it could resolve, in order: during the first
    initialisation it returns none, then all the waiting frames at once.
    """

    def __init__(self, cfg: MonoOrbConfig, K: np.ndarray, image_size: tuple[int, int],
                 depth_scaler: DepthScaler | None = None):
        self.cfg = cfg
        self.depth_scaler = depth_scaler
        # (map id, keyframe index, metres per map unit, landmarks used) per keyframe with a
        # depth-scale estimate; the map id is the initialisation count (a new map after a loss).
        self.depth_scales: list[tuple[int, int, float, int]] = []
        self.K = np.asarray(K, dtype=np.float64)
        self.size = image_size
        cv2.setRNGSeed(cfg.seed)  # OpenCV's RANSAC draws from its global generator
        self.extractor = OrbExtractor(cfg.features)
        w, h = image_size
        l, t, rw, rh = cfg.ground_roi
        self.ground_roi = (int(l * w), int(t * h), int(rw * w), int(rh * h))
        self.tracker = KeyframeTracker(cfg.tracking, K, image_size)
        self.state = MotionState()
        self.keyframe: Keyframe | None = None
        self.map = LocalMap(cfg.ba_window)
        # Candidates: features followed since the keyframe where they were first seen (their
        # anchor: the longest baseline to triangulate from) that are not landmarks yet.
        self.cand_anchor = np.zeros(0, np.int64)
        self.cand_anchor_T = np.zeros((0, 4, 4))
        self.cand_anchor_xy = np.zeros((0, 2), np.float32)
        self.cand_last = np.zeros((0, 2), np.float32)
        self.cand_desc = np.zeros((0, 32), np.uint8)
        self.init: _InitState | None = None
        self.prev_image: np.ndarray | None = None
        self.prev_pose: np.ndarray | None = None
        # (map id, keyframe index, camera height in map units) per keyframe with a road height.
        self.heights: list[tuple[int, int, float]] = []
        self.n_keyframes = 0
        self.n_inits = 0
        self.steps: list[float] = []

    # ------------------------------------------------------------------ frames
    def process(self, index: int, image: np.ndarray) -> list[tuple[int, np.ndarray, PoseStatus]]:
        out = []
        if self.init is None and self.keyframe is None:
            self._start_init(index, image, np.eye(4), first=True)
        elif self.init is not None:
            out = self._continue_init(index, image)
        else:
            out = [self._track(index, image)]
        self.prev_image = image
        return out

    def finish(self) -> list[tuple[int, np.ndarray, PoseStatus]]:
        """Frames still waiting at the end (the map never initialised): held, LOST."""
        if self.init is None or not self.init.first:
            return []
        ref = self.init
        out = [(ref.index, ref.T_w_ref.copy(), PoseStatus.LOST)]
        out += [(i, ref.T_w_ref.copy(), PoseStatus.LOST) for i, _, _ in ref.history]
        self.init = None
        return out

    # ------------------------------------------------------------------ initialisation
    def _start_init(self, index: int, image: np.ndarray, T_w_ref: np.ndarray, first: bool):
        feats = self.extractor.detect(image)
        self.init = _InitState(index, T_w_ref.copy(), feats, feats.xy.copy(), first)

    def _continue_init(self, index: int, image: np.ndarray):
        cfg = self.cfg
        ref = self.init
        alive = np.isfinite(ref.last[:, 0])
        nxt = np.full_like(ref.last, np.nan)
        xy, ok = follow(self.prev_image, image, ref.last[alive], cfg.tracking.klt_window_px)
        nxt[np.nonzero(alive)[0][ok]] = xy[ok]
        both = alive & np.isfinite(nxt[:, 0])
        step = np.linalg.norm(nxt[both] - ref.last[both], axis=1)
        held = bool(both.sum() and np.median(step) < cfg.tracking.stationary_px)
        ref.last = nxt
        alive = np.isfinite(nxt[:, 0])
        if alive.sum() < cfg.init_min_points:
            return self._restart_init(index, image)
        parallax = float(np.median(np.linalg.norm(nxt[alive] - ref.feats.xy[alive], axis=1)))
        if parallax >= cfg.init_min_parallax_px and not held:
            done = self._try_initialise(index, image, alive)
            if done is not None:
                return done
        ref.history.append((index, nxt.copy(), held))
        if ref.first:
            return []
        # Re-initialising after a loss: keep streaming, predicting with constant velocity.
        return [(index, self._lost_pose(), PoseStatus.LOST)]

    def _lost_pose(self) -> np.ndarray:
        T = self.state.predict(self.cfg.tracking.max_lost_predict)
        self.state.lose(T)
        return T

    def _restart_init(self, index: int, image: np.ndarray):
        """The reference's features died out before enough parallax: start from this frame."""
        ref = self.init
        out = []
        if ref.first:
            out = [(ref.index, ref.T_w_ref.copy(), PoseStatus.LOST)]
            out += [(i, ref.T_w_ref.copy(), PoseStatus.LOST) for i, _, _ in ref.history]
            self._start_init(index, image, ref.T_w_ref, first=True)
            # This frame becomes the new reference; it is emitted when the map starts.
            return out
        T = self._lost_pose()
        self._start_init(index, image, T, first=False)
        return [(index, T, PoseStatus.LOST)]

    def _try_initialise(self, index: int, image: np.ndarray, alive: np.ndarray):
        cfg = self.cfg
        ref = self.init
        idx = np.nonzero(alive)[0]
        p0 = ref.feats.xy[idx].astype(np.float64)
        p1 = ref.last[idx].astype(np.float64)
        E, mask = cv2.findEssentialMat(p0, p1, self.K, cv2.RANSAC, 0.999,
                                       cfg.essential_threshold_px)
        if E is None or E.shape != (3, 3):
            return None
        _, R, t, mask2 = cv2.recoverPose(E, p0, p1, self.K, mask=mask.copy())
        inl = mask2.ravel() > 0
        T_cur_ref = make_pose(R, t)
        X, ok = triangulate(self.K, T_cur_ref, p0, p1, 2.0, cfg.min_triangulation_deg)
        ok &= inl
        if ok.sum() < cfg.init_min_points:
            return None
        scale = 1.0
        if not ref.first:
            # Give the new map the scale the motion model predicts for this baseline.
            n = index - ref.index
            v = float(np.linalg.norm(self.state.velocity[:3, 3]))
            scale = max(v * n, 1e-6) if v > 0 else 1.0
        X *= scale
        T_cur_ref[:3, 3] *= scale
        lm = idx[ok]
        X_ref = X[ok]
        T_w_cur = ref.T_w_ref @ invert(T_cur_ref)
        out = self._resolve_waiting(ref, lm, X_ref, T_w_cur, index) if ref.first else []
        xy_cur = ref.last[lm].astype(np.float32)
        self.map = LocalMap(cfg.ba_window)
        X_w = X_ref @ ref.T_w_ref[:3, :3].T + ref.T_w_ref[:3, 3]
        ids = self.map.add_landmarks(X_w, ref.feats.desc[lm])
        self.map.add_keyframe(ref.index, ref.T_w_ref, ids, ref.feats.xy[lm])
        self.map.add_keyframe(index, T_w_cur, ids, xy_cur)
        self.init = None
        self.n_inits += 1
        status = PoseStatus.TRACKED if ref.first else PoseStatus.RECOVERED
        if ref.first:
            self.state = MotionState(T_w_last=T_w_cur.copy(),
                                     velocity=invert(out[-1][1]) @ T_w_cur if out else np.eye(4))
        else:
            self.state.velocity = invert(self.state.T_w_last) @ T_w_cur
            self.state.T_w_last = T_w_cur.copy()
            self.state.lost_run = 0
            self.state.recovered_total += 1
        earlier = None
        if out and out[-1][0] == index - 1 and self.prev_image is not None:
            earlier = (self.prev_image, invert(out[-1][1]) @ T_w_cur)  # the frame before
        self._new_keyframe(index, image, earlier=earlier)
        return out + [(index, T_w_cur, status)]

    def _resolve_waiting(self, ref: _InitState, lm: np.ndarray, X_ref: np.ndarray,
                         T_w_cur: np.ndarray, index: int):
        """Poses of the reference frame and the frames that waited for the initialisation."""
        out = [(ref.index, ref.T_w_ref.copy(), PoseStatus.TRACKED)]
        todo = []
        T_prev = ref.T_w_ref
        for i, xy, held in ref.history:
            if held:
                out.append((i, T_prev.copy(), PoseStatus.TRACKED))
                continue
            pts = xy[lm]
            ok = np.isfinite(pts[:, 0])
            T = None
            if ok.sum() >= self.cfg.tracking.min_inliers:
                u = (i - ref.index) / (index - ref.index)
                guess = invert(interpolate_pose(ref.T_w_ref, T_w_cur, u)) @ ref.T_w_ref
                rvec, _ = cv2.Rodrigues(guess[:3, :3])
                tvec = guess[:3, 3].reshape(3, 1).copy()
                good, rvec, tvec = cv2.solvePnP(X_ref[ok], pts[ok].astype(np.float64), self.K,
                                                None, rvec, tvec, useExtrinsicGuess=True,
                                                flags=cv2.SOLVEPNP_ITERATIVE)
                if good:
                    T_i_ref = make_pose(cv2.Rodrigues(rvec)[0], tvec)
                    T = ref.T_w_ref @ invert(T_i_ref)
            if T is None:
                todo.append(len(out))
                out.append((i, None, PoseStatus.INTERPOLATED))
            else:
                out.append((i, T, PoseStatus.TRACKED))
                T_prev = T
        for k in todo:
            i = out[k][0]
            u = (i - ref.index) / (index - ref.index)
            out[k] = (i, interpolate_pose(ref.T_w_ref, T_w_cur, u), PoseStatus.INTERPOLATED)
        return out

    # ------------------------------------------------------------------ tracking
    def _track(self, index: int, image: np.ndarray) -> tuple[int, np.ndarray, PoseStatus]:
        tc = self.cfg.tracking
        st = self.state
        kf = self.keyframe
        T_pred = st.predict(tc.max_lost_predict)
        res, T_w_c, feats = track_frame(self.tracker, self.extractor, kf, self.prev_image, image,
                                        T_pred, tc.relocalise_radius_px)
        if T_w_c is not None and not self._plausible(T_w_c):
            T_w_c = None
        if T_w_c is None:
            T = self._lost_pose()
            self._start_init(index, image, T, first=False)
            return index, T, PoseStatus.LOST
        kf.last_xy[:] = np.nan
        kf.last_xy[res.landmark_idx] = res.xy
        self.prev_pose = st.T_w_last.copy()  # the previous frame's, for the road height
        self._follow_candidates(image)
        if np.isfinite(res.motion_px) and res.motion_px < tc.stationary_px:
            return index, st.T_w_last.copy(), st.hold()
        self.steps.append(float(np.linalg.norm((invert(st.T_w_last) @ T_w_c)[:3, 3])))
        status = st.accept(T_w_c)
        parallax = float(np.median(np.linalg.norm(res.xy - kf.xy[res.landmark_idx], axis=1)))
        n = len(res.landmark_idx)
        if (parallax > self.cfg.keyframe_parallax_px or n < tc.keyframe_min_inliers
                or n < tc.keyframe_inlier_ratio * len(kf.points)):
            T_w_c = self._keyframe_from_tracks(index, image, T_w_c, res, feats)
        return index, T_w_c, status

    def _plausible(self, T_w_c: np.ndarray) -> bool:
        step = float(np.linalg.norm((invert(self.state.T_w_last) @ T_w_c)[:3, 3]))
        recent = [s for s in self.steps[-10:] if s > 0]
        return not recent or step <= 5.0 * float(np.median(recent))

    def _follow_candidates(self, image: np.ndarray) -> None:
        alive = np.nonzero(np.isfinite(self.cand_last[:, 0]))[0]
        xy, ok = follow(self.prev_image, image, self.cand_last[alive],
                        self.cfg.tracking.klt_window_px)
        self.cand_last[:] = np.nan
        self.cand_last[alive[ok]] = xy[ok]

    def _anchor_pose(self, i: int) -> np.ndarray:
        rec = self.map.record(int(self.cand_anchor[i]))
        return self.cand_anchor_T[i] if rec is None else rec.T_w_c

    def _keyframe_from_tracks(self, index: int, image: np.ndarray, T_w_c: np.ndarray, res,
                              feats: Features | None) -> np.ndarray:
        """Make the current frame a keyframe; returns its pose (bundle-adjusted)."""
        cfg = self.cfg
        kf = self.keyframe
        T_tracked = T_w_c.copy()
        ids = [kf.ids[res.landmark_idx]]
        xy = [res.xy]
        alive = np.nonzero(np.isfinite(self.cand_last[:, 0]))[0]
        made = np.zeros(len(self.cand_last), bool)
        # Triangulate each anchor's candidates from the anchor keyframe to this frame.
        for a in np.unique(self.cand_anchor[alive]):
            m = alive[self.cand_anchor[alive] == a]
            T_a = self._anchor_pose(m[0])
            T_c_a = invert(T_w_c) @ T_a
            X, ok = triangulate(self.K, T_c_a, self.cand_anchor_xy[m], self.cand_last[m], 2.0,
                                cfg.min_triangulation_deg)
            if not ok.any():
                continue
            m, X = m[ok], X[ok]
            new_ids = self.map.add_landmarks(X @ T_a[:3, :3].T + T_a[:3, 3], self.cand_desc[m])
            self.map.add_observations(int(a), new_ids, self.cand_anchor_xy[m])
            ids.append(new_ids)
            xy.append(self.cand_last[m])
            made[m] = True
        self.map.add_keyframe(index, T_w_c, np.concatenate(ids), np.concatenate(xy))
        if cfg.bundle_adjustment:
            self.map.adjust(self.K, 2, cfg.ba_iterations, 2.0, cfg.ba_outlier_px, cfg.ba_max_points)
            # The frame moved with the adjustment; the motion model keeps its last step.
            T_w_c = self.map.records[-1].T_w_c.copy()
            self.state.T_w_last = T_w_c.copy()
        if cfg.scale_policy == "ground-height":
            rec = self.map.record(kf.index)
            T_old = kf.T_w_c if rec is None else rec.T_w_c
            earlier, T_e_c = kf.image, invert(T_old) @ T_w_c
            mine = [h for m, _, h in self.heights if m == self.n_inits]
            h_now = float(np.median(mine[-cfg.ground_window:])) if mine else None
            if (h_now is not None and self.prev_pose is not None and index - kf.index > 1
                    and np.linalg.norm(T_e_c[:3, 3]) > cfg.ground_max_baseline * h_now):
                # A long baseline (fast driving): the previous frame's view of the road instead.
                earlier, T_e_c = self.prev_image, invert(self.prev_pose) @ T_tracked
            h = road_height(earlier, image, self.K, T_e_c, self.ground_roi, cfg.ground_min_score)
            if h is not None:
                self.heights.append((self.n_inits, index, h))
        # Candidates short of parallax wait for the next keyframe, anchors kept.
        wait = alive[~made[alive]]
        earlier = None
        if self.prev_pose is not None and self.prev_image is not None:
            earlier = (self.prev_image, invert(self.prev_pose) @ T_tracked)
        self._new_keyframe(index, image, feats, wait, earlier)
        return T_w_c

    def _new_keyframe(self, index: int, image: np.ndarray, feats: Features | None = None,
                      wait: np.ndarray | None = None,
                      earlier: tuple[np.ndarray, np.ndarray] | None = None) -> None:
        """The tracking keyframe of the map's newest record, and fresh candidates.

        earlier: (the previous frame's image, T_previous_this (4, 4) in map units), for
        the depth scale's dense points."""
        rec = self.map.records[-1]
        feats = self.extractor.detect(image) if feats is None else feats
        T_c_w = invert(rec.T_w_c)
        X_w = self.map.positions(rec.ids)
        points = X_w @ T_c_w[:3, :3].T + T_c_w[:3, 3]
        xy = rec.xy.astype(np.float32)
        self.keyframe = Keyframe(index, rec.T_w_c.copy(), image, points,
                                 self.map.descriptors(rec.ids), xy, ids=rec.ids.copy())
        self.n_keyframes += 1
        if self.depth_scaler is not None:
            s, n = self.depth_scaler.keyframe_scale(index, points, xy, earlier)
            if s is not None:
                self.depth_scales.append((self.n_inits, index, s, n))
        # New candidates: this image's features that are not followed yet.
        cxy, cdesc = feats.xy, feats.desc
        wait = np.zeros(0, np.int64) if wait is None else wait
        free = unoccupied(cxy, [xy, self.cand_last[wait]], image.shape)
        n = int(free.sum())
        self.cand_anchor = np.concatenate([self.cand_anchor[wait], np.full(n, index)])
        self.cand_anchor_T = np.concatenate([self.cand_anchor_T[wait],
                                             np.repeat(rec.T_w_c[None], n, axis=0)])
        self.cand_anchor_xy = np.concatenate([self.cand_anchor_xy[wait], cxy[free]]).astype(
            np.float32)
        self.cand_last = np.concatenate([self.cand_last[wait], cxy[free]]).astype(np.float32)
        self.cand_desc = np.concatenate([self.cand_desc[wait], cdesc[free]])


class MonoOrbSource(PoseSource):
    name = "orb-mono"
    metric = False

    def __init__(self, cfg: MonoOrbConfig):
        self.cfg = cfg
        self._last: MonoOrbOdometry | None = None
        self._camera: int | None = None
        self._scale_info: dict = {}

    def camera(self, seq: KittiSequence) -> int:
        """The camera this source tracks on `seq` (the configured one, else cam 0 where
        the sequence has it, else its first camera)."""
        if self.cfg.camera is not None:
            return self.cfg.camera
        cams = seq.cameras
        if not cams:
            raise DataError(f"pose source 'orb-mono' needs a camera but sequence {seq.name} has "
                            "no image folder with a calibration", seq.path)
        return 0 if 0 in cams else cams[0]

    def check(self, seq: KittiSequence) -> None:
        seq.require_camera(self.camera(seq))
        if self.cfg.scale_policy == "sim3-to-gt" and seq.gt_poses is None:
            hint, path = ground_truth_hint(seq)
            raise DataError(f"scale policy 'sim3-to-gt' needs ground truth but sequence "
                            f"{seq.name} has none ({hint}); "
                            "use --scale-policy ground-height", path)
        if self.cfg.scale_policy == "depth":
            self._depth_model()  # a missing or unreadable checkpoint fails before any work

    def _internal(self, seq: KittiSequence) -> Iterator[tuple[int, np.ndarray, PoseStatus]]:
        """(frame, pose of the camera relative to its first frame in map units, status)."""
        cam = self.camera(seq)
        self._camera = cam
        scaler = None
        if self.cfg.scale_policy == "depth":
            scaler = DepthScaler(self.cfg.depth_scale, self._depth_model(),
                                 lambda i: seq.image(i, cam), seq.calib.K(cam))
        vo = MonoOrbOdometry(self.cfg, seq.calib.K(cam), seq.image_size(cam), scaler)
        self._last = vo
        for i in range(len(seq)):
            yield from vo.process(i, grey_image(seq, i, cam))
        yield from vo.finish()

    def _stream(self, seq: KittiSequence) -> Iterator[PoseEstimate]:
        policy = self.cfg.scale_policy
        if policy == "sim3-to-gt":
            scaled = self._sim3_to_gt(seq)
        elif policy == "none":
            scaled = self._internal(seq)
        elif policy == "depth":
            scaled = self._depth(seq)
        else:
            scaled = self._ground_height(seq)
        # The scale is fixed in the camera's own frame; only then is the (metric) lever arm
        # to cam0 applied.
        for i, T, s in scaled:
            yield PoseEstimate(i, float(seq.times[i]), to_cam0(seq, self.camera(seq), T), s)

    def _mapped(self, seq: KittiSequence) -> Iterator[MappedFrame]:
        """`_internal`'s frames, each with the map it came out of (the initialisation count)."""
        for i, T, s in self._internal(seq):
            yield i, T, s, self._last.n_inits

    def _sim3_to_gt(self, seq: KittiSequence):
        """The run aligned to ground truth (`mono_scale.scale_by_sim3_to_gt`)."""
        cam = self.camera(seq)
        frames, scale = scale_by_sim3_to_gt(self._internal(seq), len(seq), seq.gt_poses,
                                            seq.calib.T_cam_cam0(cam) if cam else None)
        self._scale_info = {"scale": scale}
        yield from frames

    def _depth_model(self):
        """AFNet of `depth_scale.checkpoint` in eval mode on the CPU (the depth stage's
        loader; loaded once per source)."""
        if getattr(self, "_model", None) is None:
            import torch

            from configs.run import DepthStageConfig
            from afnet.checkpoint import load_depth_model

            self._model = load_depth_model(
                DepthStageConfig(checkpoint=self.cfg.depth_scale.checkpoint), torch.device("cpu"))
        return self._model

    def _ground_height(self, seq: KittiSequence):
        """The map's motions in metres by the camera's height above the road at the
        keyframes (`mono_scale.scale_by_ground_height`)."""
        self._scale_info = yield from scale_by_ground_height(self._mapped(seq), self.cfg,
                                                             lambda: self._last.heights)

    def _depth(self, seq: KittiSequence):
        """The map's motions in metres by the single-view depth's keyframe scales
        (`mono_scale.scale_by_depth`)."""
        info = yield from scale_by_depth(self._mapped(seq), self.cfg.depth_scale,
                                         lambda: self._last.depth_scales)
        self._scale_info = {**info, "depth_seconds": round(self._last.depth_scaler.seconds, 2)}

    def info(self) -> dict:
        if self._last is None:
            return {}
        vo, s = self._last, self._last.state
        return {"camera": self._camera, "keyframes": vo.n_keyframes,
                "initialisations": vo.n_inits,
                "lost": s.lost_total, "recovered": s.recovered_total, "held": s.held_total,
                "scale_policy": self.cfg.scale_policy, **self._scale_info}
