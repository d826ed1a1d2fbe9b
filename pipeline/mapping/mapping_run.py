"""`MappingRun`: a sequence into a trajectory, per-frame depth, a TSDF map and a recording.

run() reads as the stages of ../shared/DESIGN.md:

    _claim_output()      the folder is this run's (resume) or new; never another run's
    _run_poses()         the pose source's trajectory -> poses.txt (+ status)
    _run_frames()        per frame, the stages of frame_stages over a FrameResult:
                         estimate (AFNet depth, or the saved depth of a resumed run),
                         evaluate against ground truth, fuse into the TSDF, record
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
from afmap_core.atomic import write_json
from afmap_core.device import resolve_device
from afmap_core.errors import AfmapError, DataError, PoseError
from afmap_core.kitti import KittiSequence
from afmap_core.provenance import file_sha256, package_versions
from configs.model import BRANCHES
from configs.run import RunConfig
from afnet.checkpoint import resolve_checkpoint
from afnet.precision import inference_precision
from afnet.sequence import SequenceDepthEstimator
from pipeline.evaluation.depth_metrics import PROTOCOLS, mean_metrics
from pipeline.evaluation.ground_truth import ground_truth_kind
from pipeline.mapping.adaptation_stage import adapt_to_run
from pipeline.mapping.frame_stages import (DepthCamera, EstimateStage, EvaluateStage, FrameResult,
                                           FuseStage, RecordStage, StoredDataWarning, status_name)
from pipeline.mapping.run_outputs import RunFolder, run_key
from pipeline.mapping.tsdf import TsdfMap
from slam_adapters.metrics import evaluate
from slam_adapters.registry import get_pose_source
from slam_adapters.trajectory import PoseStatus, read_kitti, read_status, status_path
from slam_adapters.trajectory_file import TrajectoryFileSource

REPO = Path(__file__).resolve().parents[2]
#: The code whose change can change a run's outputs: part of the run's identity.
STAGE_CODE = ("afnet", "slam_adapters", "configs", "afmap_core/geometry.py",
              "pipeline/mapping/tsdf.py",
              "pipeline/evaluation/depth_metrics.py", "afmap_core/kitti.py",
              "afmap_core/kitti_io.py", "afmap_core/calibration.py",
              "pipeline/mapping/dynamic_regions.py", "pipeline/mapping/recording.py",
              "pipeline/mapping/mapping_run.py", "pipeline/mapping/frame_stages.py",
              "pipeline/mapping/run_outputs.py")


class _Clock:
    """`with _Clock(timings, name):` adds the block's seconds to timings[name] when it ends
    without an exception (a stage that fails is not timed)."""

    def __init__(self, timings: dict[str, float], name: str):
        self.timings, self.name = timings, name

    def __enter__(self):
        self.t0 = time.perf_counter()

    def __exit__(self, exc_type, exc, tb):
        if exc_type is None:
            self.timings[self.name] = self.timings.get(self.name, 0.0) + time.perf_counter() - self.t0
        return False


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


def pose_correction_summary(choices: list[dict]) -> dict:
    """AFNet-Pose over a run: of the frames' sources (per_frame "pose_correction"), how many
    took the module's pose, and the mean SSIM of the warps under the input and under the
    taken pose."""
    taken = [p for c in choices for p in c["predicted"]]
    s_in = [s for c in choices for s in c["ssim_input"]]
    s_pr = [s for c in choices for s in c["ssim_predicted"]]
    s_taken = [b if p else a for c in choices
               for p, a, b in zip(c["predicted"], c["ssim_input"], c["ssim_predicted"])]
    return {"frames": len(choices), "sources": len(taken),
            "predicted_taken": int(sum(taken)), "predicted_share": float(np.mean(taken)),
            "ssim_input_mean": float(np.mean(s_in)), "ssim_predicted_mean": float(np.mean(s_pr)),
            "ssim_taken_mean": float(np.mean(s_taken))}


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
        self.frames = cfg.frame_ids(len(sequence), sequence.path)

    # ------------------------------------------------------------------ run
    def run(self) -> RunSummary:
        self._check_inputs()  # everything that can fail on the inputs, before any write
        self.folder.lock(self.wait, on_wait=lambda msg: print(msg, file=sys.stderr))
        try:
            resumed = self._claim_output()
            try:
                traj = self._timed("poses", self._run_poses)
                self._check_poses(traj)
                if self.cfg.adapt.enabled and self.cfg.depth.source == "network":
                    self._timed("adaptation", lambda: self._adapt(traj))
                stats = self._run_frames(traj)
                self._note_peak_rss("frames")
                if stats["complete"]:
                    self._timed("export", lambda: self._export(traj, stats))
                self.process["status"] = "complete" if stats["complete"] else "stopped"
                self._write_manifest(complete=stats["complete"], resumed=resumed)
            except BaseException as exc:
                self._note_failure(exc, resumed)
                raise
        finally:
            self.folder.unlock()
        return RunSummary(self.folder.path, len(self.frames), stats["resumed_frames"],
                          self.timings, stats.get("metrics", {}), stats.get("map_points", 0),
                          stats.get("mesh_triangles", 0), stats.get("paths", {}))

    def _note_failure(self, exc: BaseException, resumed: bool) -> None:
        """The manifest says how this process ended (interrupted, or failed and why); on a
        disk too full even for that, a warning says the manifest is not up to date."""
        if isinstance(exc, KeyboardInterrupt):  # Ctrl-C, and SIGTERM (errors.Terminated)
            self.process["status"] = "interrupted"
        else:
            self.process["status"] = f"failed: {type(exc).__name__}"
            self.process["error"] = " ".join(str(exc).split())
        for attempt in range(2):
            try:
                self._write_manifest(complete=False, resumed=resumed)
                return
            except (OSError, AfmapError) as why:
                # A full disk: the unfinished recording (the largest file, and one a
                # rerun writes anew) makes room for the manifest.
                if attempt or not self.folder.remove_partial_recordings():
                    warnings.warn(f"{self.folder.manifest_path} could not be updated ({why}); "
                                  "it may still say 'running'", StoredDataWarning)
                    return

    def _check_poses(self, traj) -> None:
        """PoseError when the pose source lost every frame of the run: there is nothing to
        fuse, and a map of no points is no result."""
        lost = traj.status[self.frames] == PoseStatus.LOST
        if len(lost) and lost.all():
            raise PoseError(f"the pose source {self.cfg.poses!r} lost every one of the "
                            f"{len(lost)} frames (no pose it could track); there is nothing to "
                            "map: check the sequence's images or scans, or choose another "
                            "pose source")

    def _adapt(self, traj) -> None:
        """Fine-tune the network on this sequence before its depth (adaptation_stage); the
        weights go to the run folder, so a rerun reads them back."""
        self.adaptation = adapt_to_run(self.model, self.seq, self.cam, self.frames, traj.poses,
                                       self.cfg, self.folder.path, self.gt_kind,
                                       self.ident.get("checkpoint_sha256") or "", self.progress)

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
            inference_precision(self.device, self.cfg.depth.precision)  # fp16 on a CPU: fails now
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
    def _clock(self, name: str) -> _Clock:
        """`with self._clock(name):` adds the block's time to timings[name]."""
        return _Clock(self.timings, name)

    def _frame_stages(self, traj, size: tuple[int, int]):
        """-> (camera, estimate, evaluate, fuse, record or None), the stages of every frame."""
        cfg = self.cfg
        camera = DepthCamera(self.seq, self.cam, traj, size)
        depth_stage = None
        if cfg.depth.source == "network":
            depth_stage = SequenceDepthEstimator.for_camera(self.model, self.seq, self.cam,
                                                            traj.poses, frames=self.frames,
                                                            precision=cfg.depth.precision)
        estimate = EstimateStage(self.folder, camera, self.frames, depth_stage,
                                 on_recompute=self._note_recomputed)
        evaluate = EvaluateStage(camera, self.gt_kind, PROTOCOLS[cfg.evaluation.protocol],
                                 cfg.evaluation.instance_masks)
        fuse = FuseStage(TsdfMap(cfg.tsdf), cfg.tsdf)
        rec = self._open_recording()
        record = None
        if rec is not None:
            record = RecordStage(rec, self.seq, traj, self.frames, cfg.record,
                                 cfg.poses.split(":")[0], fuse.tsdf)
        return camera, estimate, evaluate, fuse, record

    def _note_recomputed(self) -> None:
        self.process["frames_recomputed"] += 1

    def _run_frames(self, traj) -> dict:
        """Every frame through estimate, evaluate, fuse and record (frame_stages), each
        timed under its name: depth (the network, or the true depth, on frames not stored
        yet), evaluation, fusion, recording."""
        from tqdm import tqdm

        if self.cfg.depth.source == "network":
            size = (self.model.config.width, self.model.config.height)
        else:
            size = self.seq.image_size(self.cam)
        camera, estimate, evaluate, fuse, record = self._frame_stages(traj, size)
        rec = record.rec if record is not None else None
        adaptation = getattr(self, "adaptation", None)
        if rec is not None and adaptation is not None:
            rec.log_adaptation(adaptation.result.losses, adaptation.depth)
        per_frame: list[dict] = []
        resumed = computed = 0
        stopped = False
        bar = tqdm(self.frames, desc="depth + fusion", unit="frame", disable=not self.progress,
                   dynamic_ncols=True)
        try:
            for i, t in enumerate(bar):
                view = camera.view(t)
                depth = estimate.stored(t)
                if depth is not None:
                    resumed += 1
                else:
                    if self.stop_after is not None and computed >= self.stop_after:
                        stopped = True
                        break
                    with self._clock("depth"):
                        depth = estimate.depth(t)
                    depth = estimate.store(t, depth)
                    computed += 1
                self.process.update(frames_computed=computed, frames_resumed=resumed)
                with self._clock("evaluation"):
                    score = evaluate(t, view, depth)
                    frame = FrameResult(t, i, traj.poses[t], PoseStatus(int(traj.status[t])),
                                        view, depth, score)
                    per_frame.append(frame.row)
                with self._clock("fusion"):
                    fuse(frame)
                if record is not None:
                    with self._clock("recording"):
                        record(frame)
                if self.progress and score.metrics["fuse"] is not None:
                    bar.set_postfix(abs_rel=f"{score.metrics['fuse']['abs_rel']:.3f}")
            bar.close()
        except BaseException:
            if rec is not None:  # Ctrl-C or a failure: keep what was logged beside run.rrd
                rec.__exit__(RuntimeError, None, None)
            raise
        stats = {"complete": not stopped, "resumed_frames": resumed, "per_frame": per_frame,
                 "tsdf": fuse.tsdf, "rec": rec}
        if stopped and rec is not None:
            # Keep the partial recording viewable beside, never as, run.rrd.
            rec.__exit__(RuntimeError, None, None)
        return stats

    # ------------------------------------------------------------------ recording
    def _open_recording(self):
        if not self.cfg.record.enabled:
            return None
        from pipeline.mapping.recording import RunRecording  # rerun: only runs that record load it

        rec = RunRecording(self.folder.path / "run.rrd", recording_id=self.key,
                           **self.cfg.record.recording_options())
        return rec

    # ------------------------------------------------------------------ outputs
    def _export(self, traj, stats) -> None:
        tsdf, rec = stats.pop("tsdf"), stats.pop("rec")
        try:
            self._write_outputs(traj, stats, tsdf, rec)
        except BaseException:
            if rec is not None:  # finished as run.incomplete.rrd, or dropped if it cannot be
                rec.__exit__(RuntimeError, None, None)
            raise

    def _write_outputs(self, traj, stats, tsdf, rec) -> None:
        metrics = self._metrics(traj, stats["per_frame"])
        n_pts = tsdf.save_point_cloud(self.folder.path / "map.ply", write_empty=False)
        if n_pts == 0:
            c = self.cfg.tsdf
            raise DataError(f"the map is empty: no surface of the {len(self.frames)} frames' "
                            "depth was fused and kept (depth inside tsdf.min_depth..max_depth, "
                            f"{c.min_depth:g}..{c.max_depth:g} m, at a pose that was not lost, "
                            f"seen with weight tsdf.weight_threshold {c.weight_threshold:g} or "
                            "more); map.ply and mesh.ply were not written", self.folder.path)
        write_json(self.folder.path / "metrics.json", metrics)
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
               "pose_status": {status_name(s): int(np.sum(traj.status[self.frames] == s))
                               for s in PoseStatus}}
        out["depth"] = {b: mean_metrics([r[b] for r in per_frame]) for b in BRANCHES}
        if any(f"{b}_dynamic" in r for r in per_frame for b in BRANCHES):
            out["depth_dynamic"] = {b: mean_metrics([r.get(f"{b}_dynamic") for r in per_frame])
                                    for b in BRANCHES}
        if getattr(self, "adaptation", None) is not None:
            out["adaptation"] = self.adaptation.as_dict()
        choices = [r["pose_correction"] for r in per_frame if "pose_correction" in r]
        if choices:
            out["pose_correction"] = pose_correction_summary(choices)
        if self.gt_kind == "none":
            out["depth_unavailable"] = (f"no depth ground truth for camera {self.cam} (no LiDAR "
                                        "scans, no dense depth): the depth metrics are null")
        if self.seq.gt_poses is not None and self.cfg.poses != "gt":
            try:
                out["trajectory"] = evaluate(traj, self.seq.gt_poses)
            except PoseError as exc:  # e.g. a monocular path that does not move: no Sim(3)
                out["trajectory"] = None  # the map and depth stand; the metric says why not
                out["trajectory_unavailable"] = str(exc)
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
        if metrics.get("trajectory"):
            lines += ["", f"ATE {metrics['trajectory']['ate']['rmse']:.3f} m"]
        elif metrics.get("trajectory_unavailable"):
            lines += ["", f"no trajectory metrics: {metrics['trajectory_unavailable']}"]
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
