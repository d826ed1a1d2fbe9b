"""The paper's synthetic pose-noise benchmark (its table labelled tab:Robust1).

For every frame of every sequence, the relative poses of the window are
perturbed (afnet.pose_noise): Euler angles and translation times 1 + delta for
half the samples and 1 - delta for the other half (the halves drawn with a
seed), delta in {0, 0.01, 0.025, 0.05}; and "ID": identity relative poses with
the source images replaced by the reference. Poses are the ground truth.
AbsRel (and the other metrics) of the fused, single-view and multi-view depth
are averaged per setting; R-Rel = mean + standard deviation (population) of a
branch's AbsRel over the five settings.

Each frame's features are computed once and reused by every setting and window.

With an AFNet-Pose checkpoint (the pose correction module, afnet.pose_correction) the
benchmark is run twice over the same frames: as loaded (the paper's AFNet-Pose row) and with
the module switched off (`AFNet.pose_correction_off`, the input poses as they are: the AFNet
row), so the two rows differ by the module only.
"""
from __future__ import annotations

import os
import socket
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from afmap_core.device import resolve_device
from afmap_core.errors import AfmapError, DataError
from afmap_core.geometry import resize_image
from afmap_core.kitti import KittiSequence
from afnet.checkpoint import load_depth_model
from afnet.pose_noise import BENCHMARK_SETTINGS, noise_signs
from afnet.sequence import SequenceDepthEstimator
from configs.model import BRANCHES
from configs.run import DepthStageConfig
from pipeline.data.sequence_spec import open_sequence
from pipeline.evaluation.depth_metrics import PROTOCOLS, depth_metrics, mean_metrics
from pipeline.evaluation.ground_truth import ground_truth_depth, ground_truth_kind
from pipeline.mapping.ray_workers import RayOptions, ray_session, worker_model


@dataclass
class NoiseBenchResult:
    settings: tuple[str, ...]
    sequences: list[str]
    # per_sequence[name][setting][branch] -> mean metrics dict
    per_sequence: dict = field(default_factory=dict)
    # overall[setting][branch] -> mean metrics over all frames of all sequences
    overall: dict = field(default_factory=dict)
    #: AFNet-Pose: the same benchmark with the pose correction module off (None otherwise)
    pose_off: "NoiseBenchResult | None" = None

    def r_rel(self, branch: str, where: dict | None = None) -> float:
        where = self.overall if where is None else where
        values = [where[s][branch]["abs_rel"] for s in self.settings]
        return float(np.mean(values) + np.std(values))

    def as_dict(self) -> dict:
        out = {"settings": list(self.settings), "sequences": self.sequences,
               "overall": self.overall, "per_sequence": self.per_sequence,
               "r_rel": {b: self.r_rel(b) for b in BRANCHES},
               "r_rel_per_sequence": {n: {b: self.r_rel(b, v) for b in BRANCHES}
                                      for n, v in self.per_sequence.items()}}
        if self.pose_off is not None:
            out["pose_correction_off"] = self.pose_off.as_dict()
            out["pose_correction_gain"] = self.pose_correction_gain()
        return out

    def pose_correction_gain(self) -> dict:
        """{setting: {branch: relative AbsRel change of AFNet-Pose against the module off}}
        (negative: the module lowers the error); {} without the module."""
        if self.pose_off is None:
            return {}
        return {s: {b: self.overall[s][b]["abs_rel"] / self.pose_off.overall[s][b]["abs_rel"] - 1.0
                    for b in BRANCHES} for s in self.settings}


def run_noise_bench(model, sequences: list[KittiSequence], cam: int = 2,
                    settings: tuple[str, ...] | None = None, protocol: str = "afnet",
                    seed: int = 0, every: int = 1, progress: bool = True,
                    compare_pose_correction: bool = True) -> NoiseBenchResult:
    """Run the benchmark with `model` (AFNet, eval mode) on ground-truth poses; with an
    AFNet-Pose model and `compare_pose_correction`, also with its module off (`pose_off`)."""

    settings = tuple(settings or BENCHMARK_SETTINGS)

    def bench(pose_off: bool) -> NoiseBenchResult:
        return combine_rows(settings, [
            (str(seq.path), sequence_rows(model, seq, cam, settings, protocol, seed, every,
                                          progress, pose_off)) for seq in sequences])

    result = bench(False)
    if compare_pose_correction and model.has_pose_correction:
        result.pose_off = bench(True)
    return result


def sequence_rows(model, seq: KittiSequence, cam: int, settings: tuple[str, ...],
                  protocol: str = "afnet", seed: int = 0, every: int = 1,
                  progress: bool = True, pose_off: bool = False) -> dict:
    """One sequence's per-frame metrics: rows[setting][branch] -> list of metric dicts
    (one per frame; None without ground truth); `pose_off`: AFNet-Pose's module switched
    off. A Ray task runs one (pipeline/mapping/ray_workers.py)."""
    if pose_off:
        with model.pose_correction_off():
            return sequence_rows(model, seq, cam, settings, protocol, seed, every, progress)
    from tqdm import tqdm

    proto = PROTOCOLS[protocol]
    size = (model.config.width, model.config.height)
    if seq.gt_poses is None:
        raise DataError("the noise benchmark perturbs ground-truth poses; the sequence "
                        "has none", seq.path)
    seq.require_camera(cam)
    gt_kind = ground_truth_kind(seq, cam)
    if gt_kind == "none":
        raise DataError(f"the noise benchmark needs ground-truth depth: camera {cam} has no dense "
                        "depth and the sequence has no LiDAR", seq.path)
    K_img = seq.calib.K(cam)
    stage = SequenceDepthEstimator.for_camera(model, seq, cam, seq.gt_poses)
    frames = list(range(0, len(seq), every))
    signs = noise_signs(len(frames), seed)
    rows = {s: {b: [] for b in BRANCHES} for s in settings}
    label = " (pose correction off)" if not model.use_pose_correction else ""
    for i, t in enumerate(tqdm(frames, desc=f"noise bench {seq.path.name}{label}",
                               disable=not progress, unit="frame")):
        _, K = resize_image(seq.image(t, cam), K_img, size)
        gt = ground_truth_depth(seq, gt_kind, t, cam, K, size)
        for s in settings:
            d = stage.estimate(t, s, int(signs[i]))
            for b in BRANCHES:
                rows[s][b].append(depth_metrics(d.depth(b), gt, proto))
    return rows


def combine_rows(settings: tuple[str, ...], named_rows: list[tuple[str, dict]]
                 ) -> NoiseBenchResult:
    """The result of sequences' rows (sequence_rows), in the order given: per sequence
    means, and means over all frames of all sequences."""
    result = NoiseBenchResult(tuple(settings), [])
    all_rows = {s: {b: [] for b in BRANCHES} for s in settings}
    for name, rows in named_rows:
        result.sequences.append(name)
        result.per_sequence[name] = {s: {b: mean_metrics(rows[s][b]) for b in BRANCHES}
                                     for s in settings}
        for s in settings:
            for b in BRANCHES:
                all_rows[s][b].extend(rows[s][b])
    result.overall = {s: {b: mean_metrics(all_rows[s][b]) for b in BRANCHES} for s in settings}
    return result


# ---------------------------------------------------------------------- on Ray
def noise_rows_task(depth_cfg: dict, sequence: str, settings: tuple[str, ...], protocol: str,
                    seed: int, every: int, cwd: str, gpus: float = 0.0,
                    compare_pose_correction: bool = True) -> dict:
    """A Ray task: the pose-noise benchmark's per-frame rows of one sequence."""
    if os.path.isdir(cwd):
        os.chdir(cwd)
    if gpus == 0 and "CUDA_VISIBLE_DEVICES" not in os.environ:
        os.environ["CUDA_VISIBLE_DEVICES"] = ""
    note: dict = {}
    try:
        cfg = DepthStageConfig.model_validate(depth_cfg)
        model = worker_model(cfg, resolve_device(cfg.device), note, load_depth_model)
        seq = open_sequence(sequence, progress=False)
        rows = sequence_rows(model, seq, cfg.camera, tuple(settings), protocol, seed, every,
                             progress=False)
        rows_off = sequence_rows(model, seq, cfg.camera, tuple(settings), protocol, seed, every,
                                 progress=False, pose_off=True) \
            if compare_pose_correction and model.has_pose_correction else None
    except AfmapError as exc:
        return {"error": str(exc)}
    return {"rows": rows, "rows_pose_off": rows_off,
            "worker": {"pid": os.getpid(), "host": socket.gethostname(), **note}}


def run_noise_bench_on_ray(depth_cfg, sequences: list, options: RayOptions,
                           settings: tuple[str, ...] | None = None, protocol: str = "afnet",
                           seed: int = 0, every: int = 1, progress: bool = True,
                           compare_pose_correction: bool = True):
    """pipeline.experiments.noise_bench.run_noise_bench with one Ray task per sequence; the same result
    (the rows are gathered in sequence order and averaged here). A sequence that fails
    is an AfmapError naming it, as on the sequential path."""
    from tqdm import tqdm

    settings = tuple(settings or BENCHMARK_SETTINGS)
    names = [str(seq.path) for seq in sequences]
    with ray_session(options) as (ray, _):
        task = ray.remote(noise_rows_task).options(
            num_cpus=options.cpus_per_run, num_gpus=options.gpus_per_run,
            max_retries=options.retries, retry_exceptions=False, name="afmap-noise-bench")
        refs = [task.remote(depth_cfg.model_dump(mode="json"), str(Path(n).resolve()), settings,
                            protocol, seed, every, os.getcwd(), options.gpus_per_run,
                            compare_pose_correction)
                for n in names]
        results = {}
        with tqdm(total=len(refs), desc="sequences", unit="seq", disable=not progress) as bar:
            pending = list(refs)
            while pending:
                ready, pending = ray.wait(pending, num_returns=1)
                for ref in ready:
                    try:
                        results[ref] = ray.get(ref)
                    except ray.exceptions.RayError as exc:
                        results[ref] = {"error": f"the worker running it was lost "
                                                 f"({type(exc).__name__})"}
                    bar.update(1)
    for name, ref in zip(names, refs):
        if "error" in results[ref]:
            raise DataError(f"noise bench of {name} failed: {results[ref]['error']}")
    result = combine_rows(settings, [(n, results[r]["rows"]) for n, r in zip(names, refs)])
    if all(results[r].get("rows_pose_off") is not None for r in refs):
        result.pose_off = combine_rows(settings, [(n, results[r]["rows_pose_off"])
                                                  for n, r in zip(names, refs)])
    return result
