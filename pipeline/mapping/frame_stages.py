"""The per-frame stages of a mapping run: estimate, evaluate, fuse, record.

`MappingRun._run_frames` calls them in that order for every frame t of the run:

    view  = camera.view(t)               CameraView: image, K, T_w_cam at the depth size
    depth = estimate.stored(t)           DepthResult as the run folder holds it, or None:
         or estimate.store(t, estimate.depth(t))   computed, written, read back
    score = evaluate(t, view, depth)     FrameScore: ground truth, dynamic mask, metrics
    frame = FrameResult(t, i, T_w_cam0, status, view, depth, score)
    fuse(frame); record(frame)           the TSDF map; the rerun recording

Each stage reads what the one before it gave; none reaches back into the run. Frames
and shapes follow docs/conventions.md: `T_w_cam` takes points of the
depth camera to the world, images are (H, W, 3) (or (H, W) grey) uint8 and depth maps
(H, W) float32 metres with 0 for invalid, all at the depth size `size` = (W, H).
"""
from __future__ import annotations

import warnings
from dataclasses import dataclass
from typing import Callable

import numpy as np

from afmap_core import kitti_io
from afmap_core.errors import AfmapError
from afmap_core.geometry import resize_depth, resize_image, transform_points
from afmap_core.kitti import KittiSequence, frame_name
from afnet.model import DepthResult
from afnet.sequence import SequenceDepthEstimator
from configs.mapping import TsdfConfig
from configs.model import BRANCHES
from configs.run import RecordConfig
from pipeline.evaluation.depth_metrics import depth_metrics
from pipeline.evaluation.ground_truth import ground_truth_depth
from pipeline.mapping.dynamic_regions import dynamic_region_mask
from pipeline.mapping.run_outputs import RunFolder
from pipeline.mapping.tsdf import TsdfMap
from slam_adapters.trajectory import PoseStatus, Trajectory


class StoredDataWarning(UserWarning):
    """A file a previous process stored does not read back; it is computed again."""


# ---------------------------------------------------------------------- camera
@dataclass(frozen=True)
class CameraView:
    """The depth camera at one frame, at the depth size.

    image: (H, W, 3) or (H, W) uint8, resized from the sequence's image. K: (3, 3)
    float64 intrinsics of `image`. T_w_cam: (4, 4) float64, the camera in the world of
    the run's trajectory.
    """

    image: np.ndarray
    K: np.ndarray
    T_w_cam: np.ndarray


class DepthCamera:
    """Camera `cam` of `seq` posed by `traj`: its views at `size` = (W, H)."""

    #: Decoded images kept, the latest frames read: the view of frame t, the network's window
    #: around it (which reads t+1 one frame ahead) and the neighbours of the dynamic-region
    #: test all read a frame's image file once.
    KEEP_IMAGES = 4

    def __init__(self, seq: KittiSequence, cam: int, traj: Trajectory, size: tuple[int, int]):
        self.seq = seq
        self.cam = cam
        self.traj = traj
        self.size = size
        #: (3, 3) intrinsics of the sequence's own images of this camera.
        self.K_image = seq.calib.K(cam)
        self._images: dict[int, np.ndarray] = {}

    def image(self, t: int) -> np.ndarray:
        """Frame t's image at the sequence's own size, (H0, W0[, 3]) uint8, read-only (it is
        shared by the stages that ask for it)."""
        img = self._images.pop(t, None)
        if img is None:
            img = self.seq.image(t, self.cam).view()  # a read-only view; the source untouched
            img.flags.writeable = False
        self._images[t] = img  # the latest read last
        while len(self._images) > self.KEEP_IMAGES:
            del self._images[next(iter(self._images))]
        return img

    def T_w_cam(self, t: int) -> np.ndarray:
        """(4, 4) T_w_cam of this camera at frame t, from the trajectory's T_w_cam0."""
        return self.seq.calib.T_w_cam(self.traj.poses[t], self.cam)

    def resized(self, t: int) -> tuple[np.ndarray, np.ndarray]:
        """Frame t's image at the depth size and its (3, 3) intrinsics."""
        return resize_image(self.image(t), self.K_image, self.size)

    def view(self, t: int) -> CameraView:
        image, K = self.resized(t)
        return CameraView(image, K, self.T_w_cam(t))

    def dense_depth(self, t: int) -> np.ndarray:
        """The sequence's true depth of frame t at the depth size (synthetic sequences)."""
        return resize_depth(self.seq.dense_depth(t, self.cam), self.size)

    def dynamic_mask(self, t: int) -> np.ndarray | None:
        """(H, W) bool: the moving objects of frame t, where the sequence marks them."""
        if self.seq.has_dynamic_masks(self.cam):
            return resize_depth(self.seq.dynamic_mask(t, self.cam).astype(np.uint8), self.size) > 0
        return None


# ---------------------------------------------------------------------- results
@dataclass
class FrameScore:
    """Frame t's depth against its ground truth.

    gt: (H, W) float32 metres, 0 = none; None without ground truth. dynamic: (H, W)
    bool moving regions, or None. metrics: per branch `b` the depth metrics of d_b (None
    without ground truth) and, with a dynamic mask, `b_dynamic` over its regions.
    """

    gt: np.ndarray | None
    dynamic: np.ndarray | None
    metrics: dict


@dataclass
class FrameResult:
    """What the stages made of frame t, the i-th frame of the run.

    T_w_cam0: (4, 4) the trajectory's pose of frame t, `status` how it was obtained.
    view: the depth camera at t. depth: the depth as stored in the run folder.
    """

    t: int
    i: int
    T_w_cam0: np.ndarray
    status: PoseStatus
    view: CameraView
    depth: DepthResult
    score: FrameScore

    @property
    def row(self) -> dict:
        """The frame's entry in metrics.json's per_frame list (with AFNet-Pose, which pose
        each source took and both scores under "pose_correction")."""
        row = {"frame": self.t, "status": self.status.label, **self.score.metrics}
        if self.depth.pose is not None:
            row["pose_correction"] = self.depth.pose.summary()
        return row


# ---------------------------------------------------------------------- estimate
class EstimateStage:
    """Frame t's depth as the run folder stores it (depth quantised to 1/256 m,
    confidences float16), computed by `depth_stage` (AFNet through
    afnet.sequence.SequenceDepthEstimator) or, without one, taken from the sequence's true
    depth; every DepthResult is one frame's, (H, W) float32 at the depth size."""

    def __init__(self, folder: RunFolder, camera: DepthCamera, frames: list[int],
                 depth_stage: SequenceDepthEstimator | None, on_recompute: Callable[[], None]):
        """frames: the run's frames (depth_stage numbers them 0..n-1). on_recompute: called
        when a stored frame does not read back and is computed again."""
        self.folder = folder
        self.camera = camera
        self.local = {t: i for i, t in enumerate(frames)}
        self.depth_stage = depth_stage
        self.on_recompute = on_recompute

    def stored(self, t: int) -> DepthResult | None:
        """Frame t's stored depth, or None when it is not stored or does not read back
        (then it is computed again, with a warning)."""
        if not self.folder.frame_done(t):
            return None
        try:
            return self.folder.read_frame(t, self.camera.size)
        except AfmapError as exc:
            warnings.warn(f"{exc}; frame {t} is computed again", StoredDataWarning)
            self.on_recompute()
            return None

    def depth(self, t: int) -> DepthResult:
        """Frame t's depth as computed (not yet stored): the run times this alone."""
        if self.depth_stage is not None:
            return self.depth_stage.estimate(self.local[t])
        d = self.camera.dense_depth(t)
        ones = np.ones_like(d)
        return DepthResult(d, d, d, ones, ones, ones)

    def store(self, t: int, depth: DepthResult) -> DepthResult:
        """Write frame t's depth and read it back: what is stored is what is used."""
        self.folder.write_frame(t, depth)
        return self.folder.read_frame(t, self.camera.size)


# ---------------------------------------------------------------------- evaluate
class EvaluateStage:
    """A frame's depth against the ground truth of kind `gt_kind` (see
    pipeline.evaluation.ground_truth), under `protocol`, on the whole image and on its
    moving regions: the sequence's own dynamic masks, else (real data) the
    supplementary's SSIM < 0.7 recipe on the instance masks in `instance_masks`."""

    def __init__(self, camera: DepthCamera, gt_kind: str, protocol, instance_masks: str | None):
        self.camera = camera
        self.gt_kind = gt_kind
        self.protocol = protocol
        self.instance_masks = instance_masks

    def __call__(self, t: int, view: CameraView, depth: DepthResult) -> FrameScore:
        cam = self.camera
        gt = ground_truth_depth(cam.seq, self.gt_kind, t, cam.cam, view.K, cam.size)
        dyn = cam.dynamic_mask(t)
        if dyn is None:
            dyn = self._instance_dynamic_mask(t, view, gt, depth)
        metrics = {}
        for b in BRANCHES:
            d = depth.depth(b)
            metrics[b] = depth_metrics(d, gt, self.protocol) if gt is not None else None
            if dyn is not None and gt is not None:
                metrics[f"{b}_dynamic"] = depth_metrics(d, gt, self.protocol, dyn)
        return FrameScore(gt, dyn, metrics)

    def _instance_dynamic_mask(self, t: int, view: CameraView, gt: np.ndarray | None,
                               depth: DepthResult) -> np.ndarray | None:
        """(H, W) bool: the instances of frame t that the neighbours t-1, t+1 do not
        explain (SSIM < 0.7 after warping with depth and poses); None without masks."""
        if self.instance_masks is None:
            return None
        cam = self.camera
        inst = kitti_io.read_mask_png(cam.seq.path / self.instance_masks / f"{frame_name(t)}.png")
        inst = resize_depth(inst.astype(np.uint8), cam.size) > 0
        neighbours = [s for s in (t - 1, t + 1) if 0 <= s < len(cam.seq)]
        imgs = [cam.resized(s)[0] for s in neighbours]
        T = [np.linalg.inv(cam.T_w_cam(s)) @ view.T_w_cam for s in neighbours]
        warp_depth = np.where(gt > 0, gt, depth.d_fuse) if gt is not None else depth.d_fuse
        return dynamic_region_mask(view.image, imgs, T, view.K, warp_depth, inst)


# ---------------------------------------------------------------------- fuse
class FuseStage:
    """A frame's d_fuse into the TSDF map at its view's T_w_cam, keeping the pixels
    whose confidence max(M_single, M_multi) reaches cfg.min_confidence and, with
    cfg.exclude_dynamic, outside the moving regions. A LOST frame's pose is a
    prediction, not a measurement: it is not fused."""

    def __init__(self, tsdf: TsdfMap, cfg: TsdfConfig):
        self.tsdf = tsdf
        self.cfg = cfg

    def __call__(self, frame: FrameResult) -> None:
        if frame.status == PoseStatus.LOST:
            return
        depth, dyn = frame.depth, frame.score.dynamic
        mask = None
        if self.cfg.min_confidence > 0:
            mask = np.maximum(depth.M_single, depth.M_multi) >= self.cfg.min_confidence
        if dyn is not None and self.cfg.exclude_dynamic:
            mask = ~dyn if mask is None else mask & ~dyn
        self.tsdf.integrate(depth.d_fuse, frame.view.image, frame.view.K, frame.view.T_w_cam, mask)


# ---------------------------------------------------------------------- record
class RecordStage:
    """A frame into the run's rerun recording (pipeline.mapping.recording.RunRecording):
    its image, depth, confidences and depth error in the camera at T_w_cam, the LiDAR
    scan in the world (T_w_velo = T_w_cam0 @ T_cam0_velo), the trajectory so far against
    the ground truth, and every cfg.map_every frames the TSDF map's points."""

    def __init__(self, rec, seq: KittiSequence, traj: Trajectory, frames: list[int],
                 cfg: RecordConfig, pose_name: str, tsdf: TsdfMap):
        self.rec = rec
        self.seq = seq
        self.traj = traj
        self.frames = frames
        self.cfg = cfg
        self.pose_name = pose_name
        self.tsdf = tsdf

    def __call__(self, frame: FrameResult) -> None:
        rec, seq, t, i = self.rec, self.seq, frame.t, frame.i
        depth, gt, view = frame.depth, frame.score.gt, frame.view
        err = None
        if gt is not None:
            err = np.where(gt > 0, np.abs(depth.d_fuse - gt), 0.0).astype(np.float32)
        lidar = None
        if seq.has_lidar:
            scan = seq.scan(t)[:: self.cfg.lidar_stride, :3]
            lidar = transform_points(frame.T_w_cam0 @ seq.calib.require_lidar(), scan)
        fuse = frame.score.metrics.get("fuse")
        abs_rel = fuse["abs_rel"] if fuse else None
        time = float(seq.times[t])
        rec.log_frame(t, time, image=view.image, K=view.K, T_w_cam=view.T_w_cam,
                      d_fuse=depth.d_fuse, d_single=depth.d_single, d_multi=depth.d_multi,
                      m_single=depth.M_single, m_multi=depth.M_multi, m_warp=depth.M_warp,
                      depth_error=err, lidar_points=lidar, abs_rel=abs_rel,
                      status=frame.status,
                      pose_choice=None if depth.pose is None else depth.pose.summary())
        upto = self.frames[: i + 1]
        # The whole ground truth each time: the recording logs it once, as it never changes.
        gt_poses = seq.gt_poses[self.frames] if seq.gt_poses is not None else None
        rec.log_trajectories(self.traj.poses[upto], gt_poses, name=self.pose_name, index=t,
                             time=time)
        if i % self.cfg.map_every == 0 or t == self.frames[-1]:
            pcd = self.tsdf.point_cloud()
            if "positions" in pcd.point and pcd.point.positions.shape[0]:
                step = -(-pcd.point.positions.shape[0] // self.cfg.map_max_points)
                pts = pcd.point.positions.numpy()[::step]
                col = (np.clip(pcd.point.colors.numpy()[::step], 0, 1) * 255).astype(np.uint8) \
                    if "colors" in pcd.point else None
                del pcd
                rec.log_map(t, pts, col, time=time)
