"""`MappingRun`: a sequence into a trajectory, per-frame depth, a TSDF map and a recording.

run() reads as the stages of ../shared/DESIGN.md:

    _claim_output()      the folder is this run's (resume) or new; never another run's
    _run_poses()         the pose source's trajectory -> poses.txt (+ status)
    _adapt()             (adapt.enabled) the network fine-tuned on this sequence
    with recording:      run.rrd, opened and finished by one `with` (an error or a stop
                         leaves run.incomplete.rrd, never run.rrd)
      _run_frames()      per frame, the stages of frame_stages over a FrameResult:
                         estimate (AFNet depth, or the saved depth of a resumed run),
                         evaluate against ground truth, fuse into the TSDF, record
      _export()          map.ply, mesh.ply, metrics.json
    _write_manifest()    manifest.json: the identity and every process's timings

Its collaborators are passed in or built from the config: `model` (the depth network,
loaded from cfg.depth when not given: `afmap batch` passes the one its worker keeps) and
`poses` (the pose source, built from cfg.poses and cfg.pose_options when not given). The
run's identity is run_identity.run_identity(cfg, sequence), which builds nothing.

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

import contextlib
import json
import os
import resource
import sys
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from afmap_core.atomic import write_json
from afmap_core.device import resolve_device
from afmap_core.errors import AfmapError, DataError, PoseError
from afmap_core.kitti import KittiSequence
from afmap_core.provenance import package_versions
from afnet.checkpoint import load_depth_model
from afnet.precision import inference_precision
from afnet.sequence import SequenceDepthEstimator
from configs.model import BRANCHES
from configs.run import RunConfig
from pipeline.evaluation.depth_metrics import PROTOCOLS, mean_metrics
from pipeline.evaluation.ground_truth import ground_truth_kind
from pipeline.mapping.adaptation_stage import AdaptationReport, adapt_to_run
from pipeline.mapping.frame_stages import (DepthCamera, EstimateStage, EvaluateStage, FrameResult,
                                           FuseStage, RecordStage, StoredDataWarning)
from pipeline.mapping.run_identity import git_commit, run_identity
from pipeline.mapping.run_outputs import RunFolder, run_key
from pipeline.mapping.tsdf import TsdfMap
from slam_adapters.base import PoseSource
from slam_adapters.metrics import evaluate
from slam_adapters.registry import configured_pose_source
from slam_adapters.trajectory import PoseStatus, Trajectory, read_kitti, read_status, status_path
from slam_adapters.trajectory_file import TrajectoryFileSource


class StageTimes:
    """The run's one timer: seconds per stage name (`with times.stage(name):`, summed over
    the blocks of that name that ended without an exception; a stage that fails is not
    timed) and the process's peak RSS (MB) when each run-level stage ended."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = {}
        self.peak_rss_mb: dict[str, float] = {}

    @contextlib.contextmanager
    def stage(self, name: str, note_rss: bool = False):
        """note_rss: also note the peak RSS after the block (the run's stages, not the
        per-frame ones); it finds the stage that grows."""
        t0 = time.perf_counter()
        yield
        self.seconds[name] = self.seconds.get(name, 0.0) + time.perf_counter() - t0
        if note_rss:
            self.note_rss(name)

    def note_rss(self, name: str) -> None:
        self.peak_rss_mb[name] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


@dataclass
class FramesDone:
    """What the frame loop leaves: whether every frame was done (False: stopped on
    purpose, stop_after), how many were read back from the folder, each frame's row of
    metrics.json, and the TSDF map they were fused into."""
    complete: bool
    resumed_frames: int
    per_frame: list[dict]
    tsdf: TsdfMap


@dataclass
class MapOutputs:
    """A finished run's exports: metrics.json's content, the map's points and the mesh's
    triangles, and the files by kind (RunFolder.output_paths)."""
    metrics: dict
    map_points: int
    mesh_triangles: int
    paths: dict[str, str]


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

    def __init__(self, cfg: RunConfig, sequence: KittiSequence, out_dir: str | Path, *,
                 model=None, poses: PoseSource | None = None, progress: bool = True,
                 stop_after: int | None = None, wait: bool = False):
        """model: the depth network (eval mode, on cfg.depth.device) for depth source
        'network'; None loads cfg.depth's checkpoint. poses: the pose source; None builds
        cfg.poses with cfg.pose_options. stop_after: end after that many newly computed
        frames (an interruption on purpose, for tests); starting the run again resumes.
        wait: when another process holds `out_dir`, wait for it instead of stopping with
        a LockedError."""
        self.cfg = cfg
        self.seq = sequence
        self.folder = RunFolder(out_dir)
        self.model = model
        self.pose_source = poses
        self.progress = progress
        self.stop_after = stop_after
        self.wait = wait
        self.times = StageTimes()
        #: This process's entry in the manifest's `processes` list.
        self.process = {"pid": os.getpid(), "started": time.time(), "command": sys.argv,
                        "status": "running", "frames_computed": 0, "frames_resumed": 0,
                        "frames_recomputed": 0, "timings_s": self.times.seconds}
        self.cam = cfg.depth.camera
        self.frames = cfg.frame_ids(len(sequence), sequence.path)
        self.device = None
        self.gt_kind: str | None = None
        self.ident: dict = {}
        self.key: str | None = None
        self.earlier_processes: list[dict] = []
        self.adaptation: AdaptationReport | None = None
        self._git = git_commit()

    # ------------------------------------------------------------------ run
    def run(self) -> RunSummary:
        self._check_inputs()  # everything that can fail on the inputs, before any write
        self.folder.lock(self.wait, on_wait=lambda msg: print(msg, file=sys.stderr))
        try:
            resumed = self._claim_output()
            try:
                with self.times.stage("poses", note_rss=True):
                    traj = self._run_poses()
                self._check_poses(traj)
                if self.cfg.adapt.enabled and self.cfg.depth.source == "network":
                    with self.times.stage("adaptation", note_rss=True):
                        self._adapt(traj)
                frames, outputs = self._frames_and_export(traj)
                self.process["status"] = "complete" if frames.complete else "stopped"
                self._write_manifest(complete=frames.complete, resumed=resumed)
            except BaseException as exc:
                self._note_failure(exc, resumed)
                raise
        finally:
            self.folder.unlock()
        out = outputs or MapOutputs({}, 0, 0, {})
        return RunSummary(self.folder.path, len(self.frames), frames.resumed_frames,
                          self.times.seconds, out.metrics, out.map_points, out.mesh_triangles,
                          out.paths)

    def _frames_and_export(self, traj: Trajectory) -> tuple[FramesDone, MapOutputs | None]:
        """The frames, then (all of them done) the exports, inside the recording's one
        `with`: an error leaves run.incomplete.rrd, and so does a stop on purpose."""
        stages = self._frame_stages(traj)
        with self._recording() as rec:
            frames = self._run_frames(traj, stages, rec)
            self.times.note_rss("frames")
            if not frames.complete:
                if rec is not None:
                    rec.abandon()  # the partial recording stays viewable beside run.rrd
                return frames, None
            with self.times.stage("export", note_rss=True):
                return frames, self._export(traj, frames, rec)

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

    def _check_poses(self, traj: Trajectory) -> None:
        """PoseError when the pose source lost every frame of the run: there is nothing to
        fuse, and a map of no points is no result."""
        lost = traj.status[self.frames] == PoseStatus.LOST
        if len(lost) and lost.all():
            raise PoseError(f"the pose source {self.cfg.poses!r} lost every one of the "
                            f"{len(lost)} frames (no pose it could track); there is nothing to "
                            "map: check the sequence's images or scans, or choose another "
                            "pose source")

    def _adapt(self, traj: Trajectory) -> None:
        """Fine-tune the network on this sequence before its depth (adaptation_stage); the
        weights go to the run folder, so a rerun reads them back."""
        self.adaptation = adapt_to_run(self.model, self.seq, self.cam, self.frames, traj.poses,
                                       self.cfg, self.folder.path, self.gt_kind,
                                       self.ident.get("checkpoint_sha256") or "", self.progress)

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
            if self.model is None:
                self.model = load_depth_model(self.cfg.depth, self.device)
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
        if self.pose_source is None:
            self.pose_source = configured_pose_source(self.cfg.poses, self.cfg.pose_options)
        self.pose_source.check(self.seq)
        if isinstance(self.pose_source, TrajectoryFileSource):
            self.pose_source.load(self.seq)  # a file that does not fit fails now, not later

    def identity(self) -> dict:
        """What makes two runs the same run (run_identity.run_identity)."""
        return run_identity(self.cfg, self.seq)

    def _claim_output(self) -> bool:
        self.ident = self.identity()
        self.key = run_key(self.ident)
        resumed = self.folder.claim(self.key, self.ident)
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
    def _run_poses(self) -> Trajectory:
        path = self.folder.poses_path
        if path.exists() and status_path(path).exists():
            try:
                traj = read_kitti(path, self.seq.times, source=self.cfg.poses)
                traj.status[:] = read_status(status_path(path), len(self.seq))
                return traj
            except AfmapError as exc:
                warnings.warn(f"{exc}; the stored poses are estimated again", StoredDataWarning)
        traj = self.pose_source.estimate(self.seq, progress=self.progress)
        traj.write_kitti(path)
        return traj

    # ------------------------------------------------------------------ frames
    def _frame_stages(self, traj: Trajectory) -> tuple[DepthCamera, EstimateStage, EvaluateStage,
                                                       FuseStage]:
        """-> (camera, estimate, evaluate, fuse), the stages of every frame (the recording's
        stage is made when the recording is open)."""
        cfg = self.cfg
        if cfg.depth.source == "network":
            size = (self.model.config.width, self.model.config.height)
        else:
            size = self.seq.image_size(self.cam)
        camera = DepthCamera(self.seq, self.cam, traj, size)
        depth_stage = None
        if cfg.depth.source == "network":
            depth_stage = SequenceDepthEstimator.for_camera(self.model, self.seq, self.cam,
                                                            traj.poses, frames=self.frames,
                                                            image=camera.image,
                                                            precision=cfg.depth.precision)
        estimate = EstimateStage(self.folder, camera, self.frames, depth_stage,
                                 on_recompute=self._note_recomputed)
        evaluate = EvaluateStage(camera, self.gt_kind, PROTOCOLS[cfg.evaluation.protocol],
                                 cfg.evaluation.instance_masks)
        fuse = FuseStage(TsdfMap(cfg.tsdf), cfg.tsdf)
        return camera, estimate, evaluate, fuse

    def _note_recomputed(self) -> None:
        self.process["frames_recomputed"] += 1

    def _run_frames(self, traj: Trajectory, stages, rec) -> FramesDone:
        """Every frame through estimate, evaluate, fuse and record (frame_stages), each
        timed under its name: depth (the network, or the true depth, on frames not stored
        yet), evaluation, fusion, recording. rec: the open RunRecording, or None."""
        from tqdm import tqdm

        camera, estimate, evaluate, fuse = stages
        record = None
        if rec is not None:
            record = RecordStage(rec, self.seq, traj, self.frames, self.cfg.record,
                                 self.cfg.poses.split(":")[0], fuse.tsdf)
            if self.adaptation is not None:
                rec.log_adaptation(self.adaptation.result.losses, self.adaptation.depth)
        per_frame: list[dict] = []
        resumed = computed = 0
        stopped = False
        clock = self.times.stage
        bar = tqdm(self.frames, desc="depth + fusion", unit="frame", disable=not self.progress,
                   dynamic_ncols=True)
        for i, t in enumerate(bar):
            view = camera.view(t)
            depth = estimate.stored(t)
            if depth is not None:
                resumed += 1
            else:
                if self.stop_after is not None and computed >= self.stop_after:
                    stopped = True
                    break
                with clock("depth"):
                    depth = estimate.depth(t)
                depth = estimate.store(t, depth)
                computed += 1
            self.process.update(frames_computed=computed, frames_resumed=resumed)
            with clock("evaluation"):
                score = evaluate(t, view, depth)
                frame = FrameResult(t, i, traj.poses[t], PoseStatus(int(traj.status[t])),
                                    view, depth, score)
                per_frame.append(frame.row)
            with clock("fusion"):
                fuse(frame)
            if record is not None:
                with clock("recording"):
                    record(frame)
            if self.progress and score.metrics["fuse"] is not None:
                bar.set_postfix(abs_rel=f"{score.metrics['fuse']['abs_rel']:.3f}")
        bar.close()
        # The map's memory grows with the streets it covers (TsdfMap.capacity_mb).
        self.process.update(map_blocks=fuse.tsdf.blocks,
                            map_capacity_mb=round(fuse.tsdf.capacity_mb, 1))
        return FramesDone(not stopped, resumed, per_frame, fuse.tsdf)

    # ------------------------------------------------------------------ recording
    def _recording(self):
        """The run's recording to open with `with` (RunRecording), or a null context giving
        None when the run does not record."""
        if not self.cfg.record.enabled:
            return contextlib.nullcontext(None)
        from pipeline.mapping.recording import RunRecording  # rerun: only runs that record load it

        return RunRecording(self.folder.recording_path, recording_id=self.key,
                            **self.cfg.record.recording_options())

    # ------------------------------------------------------------------ outputs
    def _export(self, traj: Trajectory, frames: FramesDone, rec) -> MapOutputs:
        """map.ply, metrics.json, the recording's summary (and the recording finished as
        run.rrd), then mesh.ply."""
        metrics = self._metrics(traj, frames.per_frame)
        tsdf, folder = frames.tsdf, self.folder
        n_pts = tsdf.save_point_cloud(folder.map_path, write_empty=False)
        if n_pts == 0:
            c = self.cfg.tsdf
            raise DataError(f"the map is empty: no surface of the {len(self.frames)} frames' "
                            "depth was fused and kept (depth inside tsdf.min_depth..max_depth, "
                            f"{c.min_depth:g}..{c.max_depth:g} m, at a pose that was not lost, "
                            f"seen with weight tsdf.weight_threshold {c.weight_threshold:g} or "
                            "more); map.ply and mesh.ply were not written", folder.path)
        write_json(folder.metrics_path, metrics)
        if rec is not None:
            # Closed before the mesh is extracted: the recording's buffers are
            # freed before marching cubes takes its map-sized working memory.
            rec.log_summary(self._summary_text(metrics, n_pts))
            rec.close()
        n_tri = tsdf.save_mesh(folder.mesh_path)
        # An earlier process's unfinished recording is superseded by the finished run.rrd.
        folder.incomplete_recording_path.unlink(missing_ok=True)
        return MapOutputs(metrics, n_pts, n_tri, folder.output_paths())

    def _metrics(self, traj: Trajectory, per_frame: list[dict]) -> dict:
        out = {"protocol": self.cfg.evaluation.protocol, "ground_truth": self.gt_kind,
               "camera": self.cam, "frames": len(per_frame), "pose_source": self.cfg.poses,
               "pose_status": {s.label: int(np.sum(traj.status[self.frames] == s))
                               for s in PoseStatus}}
        out["depth"] = {b: mean_metrics([r[b] for r in per_frame]) for b in BRANCHES}
        if any(f"{b}_dynamic" in r for r in per_frame for b in BRANCHES):
            out["depth_dynamic"] = {b: mean_metrics([r.get(f"{b}_dynamic") for r in per_frame])
                                    for b in BRANCHES}
        if self.adaptation is not None:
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
        times = self.times
        self.process.update(ended=time.time(), git_commit=self._git,
                            peak_rss_mb_after_stage=times.peak_rss_mb)
        processes = [*self.earlier_processes, self.process]
        total: dict[str, float] = {}
        for p in processes:
            for k, v in p.get("timings_s", {}).items():
                total[k] = total.get(k, 0.0) + v
        self.folder.write_manifest({
            "run_key": self.key, "identity": self.ident,
            "complete": complete, "resumed": resumed,
            "checkpoint_sha256": self.ident.get("checkpoint_sha256"),
            "code_sha256": self.ident.get("code_sha256"),
            "git_commit": self._git,
            "command": sys.argv, "versions": package_versions(), "timings_s": times.seconds,
            "timings_s_all_processes": total,
            "peak_rss_mb_after_stage": times.peak_rss_mb, "frames": len(self.frames),
            "processes": processes,
        })
