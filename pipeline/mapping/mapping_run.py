"""`MappingRun`: a sequence into a trajectory, per-frame depth, a TSDF map and a recording.

run() reads as the stages of ../shared/DESIGN.md:

    _claim_output()      the folder is this run's (resume) or new; never another run's
    _run_poses()         the pose source's trajectory -> poses.txt (+ status)
    _run_frames()        per frame: AFNet depth (or the saved depth of a resumed run),
                         evaluation against ground truth, TSDF integration, recording
    _export()            map.ply, mesh.ply, metrics.json, manifest.json

Streaming: one frame's images and depth are in memory at a time (plus the few
cached features of its neighbours); the TSDF map and the recording grow on disk
or in open3d's hash map, not in Python lists of frames.

Resume: every finished frame's depth and confidences are on disk; a restarted
run reads them back instead of running the network. Fusion, metrics and the
recording always use the values as stored (depth quantised to 1/256 m,
confidences float16), so a resumed run gives the same map, mesh, metrics and
depth files as an uninterrupted one.
"""
from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

import afnet.checkpoint
from afmap_core import kitti_io
from afmap_core.atomic import write_json
from afmap_core.device import resolve_device
from afmap_core.errors import AfmapError, DataError
from afmap_core.geometry import resize_depth, resize_image, transform_points
from afmap_core.kitti import KittiSequence, frame_name
from afmap_core.provenance import file_sha256, package_versions
from configs.run import RunConfig
from pipeline.evaluation.depth_metrics import BRANCHES, PROTOCOLS, depth_metrics, mean_metrics
from pipeline.evaluation.ground_truth import ground_truth_depth, ground_truth_kind
from pipeline.mapping.depth_stage import DepthFrame, DepthStage
from afnet.checkpoint import resolve_checkpoint
from pipeline.mapping.dynamic_regions import dynamic_region_mask
from pipeline.mapping.run_outputs import RunFolder, run_key
from pipeline.mapping.tsdf import TsdfMap
from slam_adapters.metrics import evaluate
from slam_adapters.registry import get_pose_source
from slam_adapters.trajectory import read_kitti, read_status, status_path
from slam_adapters.trajectory_file import TrajectoryFileSource

STATUS_NAMES = {0: "tracked", 1: "recovered", 2: "interpolated", 3: "lost"}
REPO = Path(__file__).resolve().parents[2]
#: The code whose change can change a run's outputs: part of the run's identity.
STAGE_CODE = ("afnet", "slam_adapters", "configs", "pipeline/mapping/depth_stage.py",
              "afmap_core/geometry.py", "pipeline/mapping/tsdf.py",
              "pipeline/evaluation/depth_metrics.py", "afmap_core/kitti.py",
              "afmap_core/kitti_io.py", "afmap_core/calibration.py",
              "pipeline/mapping/dynamic_regions.py", "pipeline/mapping/recording.py",
              "pipeline/mapping/mapping_run.py", "pipeline/mapping/run_outputs.py")


class StoredDataWarning(UserWarning):
    """A file a previous process stored does not read back; it is computed again."""


def code_sha256() -> str:
    """sha256 over the source files of the stages (STAGE_CODE), in a fixed order."""
    h = hashlib.sha256()
    for entry in STAGE_CODE:
        p = REPO / entry
        for f in sorted(p.rglob("*.py")) if p.is_dir() else [p]:
            if f.is_file():
                h.update(str(f.relative_to(REPO)).encode() + b"\0" + f.read_bytes() + b"\0")
    return h.hexdigest()


def git_commit() -> str | None:
    """The checkout's commit (with '-dirty' when files differ from it), or None."""
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=REPO, capture_output=True,
                              text=True, timeout=10)
        if head.returncode:
            return None
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"],
                               cwd=REPO, capture_output=True, text=True, timeout=10)
        return head.stdout.strip() + ("-dirty" if dirty.stdout.strip() else "")
    except (OSError, subprocess.SubprocessError):
        return None


@dataclass
class RunSummary:
    out_dir: Path
    frames: int
    resumed_frames: int
    timings: dict[str, float]
    metrics: dict
    map_points: int
    mesh_triangles: int
    paths: dict[str, str] = field(default_factory=dict)


class MappingRun:
    """One mapping run of `sequence` into `out_dir` with `cfg`."""

    def __init__(self, cfg: RunConfig, sequence: KittiSequence, out_dir: str | Path,
                 progress: bool = True, stop_after: int | None = None, wait: bool = False):
        """stop_after: end after that many newly computed frames (an interruption on
        purpose, for tests); starting the run again resumes. wait: when another process
        holds `out_dir`, wait for it instead of stopping with a LockedError."""
        self.cfg = cfg
        self.seq = sequence
        self.folder = RunFolder(out_dir)
        self.progress = progress
        self.stop_after = stop_after
        self.wait = wait
        self.timings: dict[str, float] = {}
        #: This process's entry in the manifest's `processes` list.
        self.process = {"pid": os.getpid(), "started": time.time(), "command": sys.argv,
                        "status": "running", "frames_computed": 0, "frames_resumed": 0,
                        "frames_recomputed": 0, "timings_s": self.timings}
        #: The process's peak RSS (MB) when each stage ended (finds the stage that grows).
        self.peak_rss_mb: dict[str, float] = {}
        self.cam = cfg.depth.camera
        last = len(sequence) - 1 if cfg.last_frame is None else cfg.last_frame
        if not 0 <= cfg.first_frame <= last < len(sequence):
            raise DataError(f"frames {cfg.first_frame}..{last} are not inside the sequence "
                            f"(0..{len(sequence) - 1})", sequence.path)
        self.frames = list(range(cfg.first_frame, last + 1))

    # ------------------------------------------------------------------ run
    def run(self) -> RunSummary:
        self._check_inputs()  # everything that can fail on the inputs, before any write
        self.folder.lock(self.wait, on_wait=lambda msg: print(msg, file=sys.stderr))
        try:
            resumed = self._claim_output()
            try:
                traj = self._timed("poses", self._run_poses)
                stats = self._run_frames(traj)
                self._note_peak_rss("frames")
                if stats["complete"]:
                    self._timed("export", lambda: self._export(traj, stats))
            except BaseException as exc:
                self.process["status"] = ("interrupted" if isinstance(exc, KeyboardInterrupt)
                                          else f"failed: {type(exc).__name__}")
                self._write_manifest(complete=False, resumed=resumed)
                raise
            self.process["status"] = "complete" if stats["complete"] else "stopped"
            self._write_manifest(complete=stats["complete"], resumed=resumed)
        finally:
            self.folder.unlock()
        return RunSummary(self.folder.path, len(self.frames), stats["resumed_frames"],
                          self.timings, stats.get("metrics", {}), stats.get("map_points", 0),
                          stats.get("mesh_triangles", 0), stats.get("paths", {}))

    def _timed(self, name, fn):
        t0 = time.perf_counter()
        out = fn()
        self.timings[name] = self.timings.get(name, 0.0) + time.perf_counter() - t0
        self._note_peak_rss(name)
        return out

    def _note_peak_rss(self, stage: str) -> None:
        import resource

        self.peak_rss_mb[stage] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024

    def _check_inputs(self) -> None:
        """Fail before any work on what the sequence or checkpoint cannot give."""
        self.seq.require_camera(self.cam)
        if self.cfg.depth.source == "network":
            import torch

            if self.cfg.depth.threads:
                torch.set_num_threads(self.cfg.depth.threads)
            # The thread count decides the float summation order (docs/conventions.md).
            self.process["torch_threads"] = torch.get_num_threads()
            self.device = resolve_device(self.cfg.depth.device)
            # Through the module: afmap batch's worker swaps in its model-keeping loader.
            self.model = afnet.checkpoint.load_depth_model(self.cfg.depth, self.device)
            if len(self.frames) < self.model.config.num_views:
                raise DataError(f"{len(self.frames)} frames are too few for windows of "
                                f"{self.model.config.num_views} frames", self.seq.path)
        elif not self.seq.has_dense_depth(self.cam):
            raise DataError(f"depth source 'ground-truth' needs dense depth of camera {self.cam} "
                            f"(depth_{self.cam}/, synthetic sequences only)", self.seq.path)
        self.gt_kind = ground_truth_kind(self.seq, self.cam, self.cfg.evaluation.ground_truth)
        self.seq.check_image_sizes(sorted({self.cam, *self.seq.cameras}))
        self._check_pose_source()
        self.folder.check_usable()

    def _check_pose_source(self) -> None:
        """The pose source exists and the sequence has what it needs (its own check)."""

        self.pose_source = get_pose_source(self.cfg.poses, **self.cfg.pose_options.options_for(self.cfg.poses))
        self.pose_source.check(self.seq)
        if isinstance(self.pose_source, TrajectoryFileSource):
            self.pose_source.load(self.seq)  # a file that does not fit fails now, not later

    def identity(self) -> dict:
        """What makes two runs the same run (and so resumable into one folder)."""
        ckpt = None
        if self.cfg.depth.source == "network":
            ckpt = file_sha256(resolve_checkpoint(self.cfg.depth.checkpoint))
        return {"sequence": str(self.seq.path.resolve()), "frames": len(self.seq),
                "config": self.cfg.model_dump(mode="json"), "checkpoint_sha256": ckpt,
                "code_sha256": code_sha256()}

    def _claim_output(self) -> bool:
        ident = self.identity()
        self.key = run_key(ident)
        self.ident = ident
        resumed = self.folder.claim(self.key, ident)
        self.earlier_processes = []
        if resumed:
            for p in self.folder.read_manifest().get("processes", []):
                if p.get("status") == "running":  # we hold the lock: that process is gone
                    p["status"] = "killed"
                self.earlier_processes.append(p)
        removed = self.folder.remove_partials()
        if removed:
            self.process["partial_files_removed"] = [str(p.relative_to(self.folder.path))
                                                     for p in removed]
        self._write_manifest(complete=False, resumed=resumed)
        return resumed

    # ------------------------------------------------------------------ poses
    def _run_poses(self):
        path = self.folder.path / "poses.txt"
        if path.exists() and status_path(path).exists():
            try:
                traj = read_kitti(path, self.seq.times, source=self.cfg.poses)
                traj.status[:] = read_status(status_path(path), len(self.seq))
                return traj
            except AfmapError as exc:
                warnings.warn(f"{exc}; the stored poses are estimated again", StoredDataWarning)
        source = getattr(self, "pose_source", None) or get_pose_source(self.cfg.poses, **self.cfg.pose_options.options_for(self.cfg.poses))
        traj = source.estimate(self.seq, progress=self.progress)
        traj.write_kitti(path)
        return traj

    # ------------------------------------------------------------------ frames
    def _camera_pose(self, traj, t: int) -> np.ndarray:
        """T_w_cam of the depth camera at frame t."""
        return self.seq.calib.T_w_cam(traj.poses[t], self.cam)

    def _dynamic_mask(self, t: int, size) -> np.ndarray | None:
        if self.seq.has_dynamic_masks(self.cam):
            return resize_depth(self.seq.dynamic_mask(t, self.cam).astype(np.uint8), size) > 0
        return None

    def _instance_dynamic_mask(self, t, size, K, gt, depth, traj) -> np.ndarray | None:
        """Real data: the supplementary's SSIM < 0.7 recipe on user-given instance masks."""
        folder = self.cfg.evaluation.instance_masks
        if folder is None:
            return None

        inst = kitti_io.read_mask_png(self.seq.path / folder / f"{frame_name(t)}.png")
        inst = resize_depth(inst.astype(np.uint8), size) > 0
        K_img = self.seq.calib.K(self.cam)
        neighbours = [s for s in (t - 1, t + 1) if 0 <= s < len(self.seq)]
        imgs = [resize_image(self.seq.image(s, self.cam), K_img, size)[0] for s in neighbours]
        T_ref = self._camera_pose(traj, t)
        T = [np.linalg.inv(self._camera_pose(traj, s)) @ T_ref for s in neighbours]
        ref = resize_image(self.seq.image(t, self.cam), K_img, size)[0]
        warp_depth = np.where(gt > 0, gt, depth.d_fuse) if gt is not None else depth.d_fuse
        return dynamic_region_mask(ref, imgs, T, K, warp_depth, inst)

    def _run_frames(self, traj) -> dict:
        from tqdm import tqdm

        cfg = self.cfg
        protocol = PROTOCOLS[cfg.evaluation.protocol]
        n = len(self.frames)
        local = {t: i for i, t in enumerate(self.frames)}
        K_img = self.seq.calib.K(self.cam)
        stage = None
        if cfg.depth.source == "network":
            size = (self.model.config.width, self.model.config.height)
            stage = DepthStage(self.model, n, lambda i: self.seq.image(self.frames[i], self.cam),
                               K_img, lambda i: np.linalg.inv(self._camera_pose(traj, self.frames[i])))
        else:
            size = self.seq.image_size(self.cam)
        tsdf = TsdfMap(cfg.tsdf)
        rec = self._open_recording()
        per_frame: list[dict] = []
        resumed = computed = 0
        stopped = False
        bar = tqdm(self.frames, desc="depth + fusion", unit="frame", disable=not self.progress,
                   dynamic_ncols=True)
        try:
            for t in bar:
                image, K = resize_image(self.seq.image(t, self.cam), K_img, size)
                depth = self._stored_frame(t, size)
                if depth is not None:
                    resumed += 1
                else:
                    if self.stop_after is not None and computed >= self.stop_after:
                        stopped = True
                        break
                    t0 = time.perf_counter()
                    if stage is not None:
                        depth = stage.estimate(local[t])
                    else:
                        d = resize_depth(self.seq.dense_depth(t, self.cam), size)
                        ones = np.ones_like(d)
                        depth = DepthFrame(d, d, d, ones, ones, ones)
                    self.timings["depth"] = self.timings.get("depth", 0.0) + time.perf_counter() - t0
                    self.folder.write_frame(t, depth)
                    computed += 1
                    depth = self.folder.read_frame(t, size)  # what is stored is what is used
                self.process.update(frames_computed=computed, frames_resumed=resumed)
                T_w_cam = self._camera_pose(traj, t)
                status = int(traj.status[t])
                t0 = time.perf_counter()
                gt = ground_truth_depth(self.seq, self.gt_kind, t, self.cam, K, size)
                dyn = self._dynamic_mask(t, size)
                if dyn is None:
                    dyn = self._instance_dynamic_mask(t, size, K, gt, depth, traj)
                row = {"frame": t, "status": STATUS_NAMES.get(status, str(status))}
                for b in BRANCHES:
                    row[b] = depth_metrics(getattr(depth, f"d_{b}"), gt, protocol) if gt is not None else None
                    if dyn is not None and gt is not None:
                        row[f"{b}_dynamic"] = depth_metrics(getattr(depth, f"d_{b}"), gt, protocol, dyn)
                per_frame.append(row)
                self.timings["evaluation"] = self.timings.get("evaluation", 0.0) + time.perf_counter() - t0
                t0 = time.perf_counter()
                if status != 3:  # a lost frame's pose is a prediction: do not fuse it
                    mask = None
                    if cfg.tsdf.min_confidence > 0:
                        mask = np.maximum(depth.M_single, depth.M_multi) >= cfg.tsdf.min_confidence
                    if dyn is not None and cfg.tsdf.exclude_dynamic:
                        mask = ~dyn if mask is None else mask & ~dyn
                    tsdf.integrate(depth.d_fuse, image, K, T_w_cam, mask)
                self.timings["fusion"] = self.timings.get("fusion", 0.0) + time.perf_counter() - t0
                if rec is not None:
                    t0 = time.perf_counter()
                    self._record_frame(rec, local[t], image, K, T_w_cam, depth, gt, row, traj, tsdf)
                    self.timings["recording"] = self.timings.get("recording", 0.0) + time.perf_counter() - t0
                if self.progress and row["fuse"] is not None:
                    bar.set_postfix(abs_rel=f"{row['fuse']['abs_rel']:.3f}")
            bar.close()
        except BaseException:
            if rec is not None:  # Ctrl-C or a failure: keep what was logged beside run.rrd
                rec.__exit__(RuntimeError, None, None)
            raise
        stats = {"complete": not stopped, "resumed_frames": resumed, "per_frame": per_frame,
                 "tsdf": tsdf, "rec": rec}
        if stopped and rec is not None:
            # Keep the partial recording viewable beside, never as, run.rrd.
            rec.__exit__(RuntimeError, None, None)
        return stats

    def _stored_frame(self, t: int, size):
        """Frame t's stored depth, or None when it is not stored or does not read back
        (then it is computed again, with a warning)."""
        if not self.folder.frame_done(t):
            return None
        try:
            return self.folder.read_frame(t, size)
        except AfmapError as exc:
            warnings.warn(f"{exc}; frame {t} is computed again", StoredDataWarning)
            self.process["frames_recomputed"] += 1
            return None

    # ------------------------------------------------------------------ recording
    def _open_recording(self):
        if not self.cfg.record.enabled:
            return None
        from pipeline.mapping.recording import RunRecording  # rerun: only runs that record load it

        rec = RunRecording(self.folder.path / "run.rrd", recording_id=self.key,
                           **self.cfg.record.recording_options())
        return rec

    def _record_frame(self, rec, i, image, K, T_w_cam, depth, gt, row, traj, tsdf) -> None:
        """Log frame self.frames[i] (the i-th frame of this run)."""
        t = self.frames[i]
        err = None
        if gt is not None:
            err = np.where(gt > 0, np.abs(depth.d_fuse - gt), 0.0).astype(np.float32)
        lidar = None
        if self.seq.has_lidar:
            scan = self.seq.scan(t)[:: self.cfg.record.lidar_stride, :3]
            T_w_velo = traj.poses[t] @ self.seq.calib.require_lidar()
            lidar = transform_points(T_w_velo, scan)
        abs_rel = row["fuse"]["abs_rel"] if row.get("fuse") else None
        rec.log_frame(t, float(self.seq.times[t]), image=image, K=K, T_w_cam=T_w_cam,
                      d_fuse=depth.d_fuse, d_single=depth.d_single, d_multi=depth.d_multi,
                      m_single=depth.M_single, m_multi=depth.M_multi, m_warp=depth.M_warp,
                      depth_error=err, lidar_points=lidar, abs_rel=abs_rel, status=row["status"])
        upto = self.frames[: i + 1]
        # The whole ground truth each time: the recording logs it once, as it never changes.
        gt_poses = self.seq.gt_poses[self.frames] if self.seq.gt_poses is not None else None
        rec.log_trajectories(traj.poses[upto], gt_poses, name=self.cfg.poses.split(":")[0],
                             index=t, time=float(self.seq.times[t]))
        if i % self.cfg.record.map_every == 0 or t == self.frames[-1]:
            pcd = tsdf.point_cloud()
            if "positions" in pcd.point and pcd.point.positions.shape[0]:
                step = -(-pcd.point.positions.shape[0] // self.cfg.record.map_max_points)
                pts = pcd.point.positions.numpy()[::step]
                col = (np.clip(pcd.point.colors.numpy()[::step], 0, 1) * 255).astype(np.uint8) \
                    if "colors" in pcd.point else None
                del pcd
                rec.log_map(t, pts, col, time=float(self.seq.times[t]))

    # ------------------------------------------------------------------ outputs
    def _export(self, traj, stats) -> None:
        tsdf, rec = stats.pop("tsdf"), stats.pop("rec")
        metrics = self._metrics(traj, stats["per_frame"])
        write_json(self.folder.path / "metrics.json", metrics)
        n_pts = tsdf.save_point_cloud(self.folder.path / "map.ply")
        if rec is not None:
            # Closed before the mesh is extracted: the recording's buffers are
            # freed before marching cubes takes its map-sized working memory.
            rec.log_summary(self._summary_text(metrics, n_pts))
            rec.close()
            del rec
        n_tri = tsdf.save_mesh(self.folder.path / "mesh.ply")
        # An earlier process's unfinished recording is superseded by the finished run.rrd.
        (self.folder.path / "run.incomplete.rrd").unlink(missing_ok=True)
        stats.update(metrics=metrics, map_points=n_pts, mesh_triangles=n_tri, paths={
            "map": str(self.folder.path / "map.ply"), "mesh": str(self.folder.path / "mesh.ply"),
            "recording": str(self.folder.path / "run.rrd"),
            "metrics": str(self.folder.path / "metrics.json")})

    def _metrics(self, traj, per_frame: list[dict]) -> dict:
        out = {"protocol": self.cfg.evaluation.protocol, "ground_truth": self.gt_kind,
               "camera": self.cam, "frames": len(per_frame), "pose_source": self.cfg.poses,
               "pose_status": {name: int(np.sum(traj.status[self.frames] == code))
                               for code, name in STATUS_NAMES.items()}}
        out["depth"] = {b: mean_metrics([r[b] for r in per_frame]) for b in BRANCHES}
        if any(f"{b}_dynamic" in r for r in per_frame for b in BRANCHES):
            out["depth_dynamic"] = {b: mean_metrics([r.get(f"{b}_dynamic") for r in per_frame])
                                    for b in BRANCHES}
        if self.seq.gt_poses is not None and self.cfg.poses != "gt":
            out["trajectory"] = evaluate(traj, self.seq.gt_poses)
        out["per_frame"] = per_frame
        return json.loads(json.dumps(out, default=float))

    def _summary_text(self, metrics: dict, n_pts: int) -> str:
        lines = [f"# afmap run of {self.seq.path}", "",
                 f"pose source **{self.cfg.poses}**, protocol {metrics['protocol']}, "
                 f"ground truth {metrics['ground_truth']}", "",
                 "| depth | AbsRel | RMSE | a1 |", "|---|---|---|---|"]
        for b in BRANCHES:
            m = metrics["depth"][b]
            lines.append(f"| {b} | {m['abs_rel']:.4f} | {m['rmse']:.3f} | {m['a1']:.3f} |")
        if "trajectory" in metrics:
            lines += ["", f"ATE {metrics['trajectory']['ate']['rmse']:.3f} m"]
        lines += ["", f"map: {n_pts} points in map.ply, its mesh in mesh.ply"]
        return "\n".join(lines)

    def _write_manifest(self, complete: bool, resumed: bool) -> None:
        """manifest.json: the run's identity, and every process that worked on it (its
        frames computed, resumed and recomputed, its timings, how it ended)."""
        ckpt = self.ident.get("checkpoint_sha256") if hasattr(self, "ident") else None
        if not hasattr(self, "_git"):
            self._git = git_commit()
        self.process.update(ended=time.time(), git_commit=self._git,
                            peak_rss_mb_after_stage=self.peak_rss_mb)
        processes = [*getattr(self, "earlier_processes", []), self.process]
        total: dict[str, float] = {}
        for p in processes:
            for k, v in p.get("timings_s", {}).items():
                total[k] = total.get(k, 0.0) + v
        self.folder.write_manifest({
            "run_key": getattr(self, "key", None), "identity": getattr(self, "ident", {}),
            "complete": complete, "resumed": resumed, "checkpoint_sha256": ckpt,
            "code_sha256": getattr(self, "ident", {}).get("code_sha256"),
            "git_commit": self._git,
            "command": sys.argv, "versions": package_versions(), "timings_s": self.timings,
            "timings_s_all_processes": total,
            "peak_rss_mb_after_stage": self.peak_rss_mb, "frames": len(self.frames),
            "processes": processes,
        })
