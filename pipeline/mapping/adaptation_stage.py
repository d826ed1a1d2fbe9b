"""The adaptation stage of `afmap run --adapt` and `afmap depth --adapt`: the network fine-
tuned on the sequence's own images under the run's poses (afnet.adaptation), then a few
frames' depth unadapted against adapted, scored where the sequence has depth ground truth.

Adaptation itself reads the images of the run's camera and of its stereo partner and the
poses of the run's pose source, nothing else; the ground truth is read afterwards, by the
comparison, as the run's own evaluation reads it.

Outputs in the run folder: `adapted.pt` (the weights, afnet.adaptation), and the report
(`AdaptationReport.as_dict`) in metrics.json under `adaptation`.
"""
from __future__ import annotations

import copy
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from afnet.adaptation import AdaptationResult, SequenceImages, adapt
from afnet.sequence import SequenceDepthEstimator
from configs.model import BRANCHES
from pipeline.evaluation.depth_metrics import PROTOCOLS, depth_metrics, mean_metrics
from pipeline.evaluation.ground_truth import ground_truth_depth

#: The stereo partner of each camera (KITTI's rig: grey 0/1, colour 2/3).
STEREO_PARTNER = {0: 1, 1: 0, 2: 3, 3: 2}


@dataclass
class AdaptationReport:
    """The adaptation's result, and the compared frames: per frame and on average, each
    branch's metrics before and after (None without ground truth); `depth` holds the fused
    depth (H, W) before and after of each compared frame, for the recording."""

    result: AdaptationResult
    frames: list[int]
    before: dict
    after: dict
    depth: dict[int, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)
    protocol: str = "afnet"

    def as_dict(self) -> dict:
        return {**self.result.as_dict(), "compared_frames": self.frames,
                "protocol": f"{self.protocol} (at the network's size)",
                "before": self.before, "after": self.after}


def adapt_to_run(model, seq, cam: int, frames: list[int], poses_w_cam0: np.ndarray, cfg,
                 out_dir: Path, gt_kind: str, checkpoint_id: str,
                 progress: bool = True) -> AdaptationReport:
    """Adapt `model` (in place) to frames `frames` of camera `cam` of `seq` under
    `poses_w_cam0` (every frame's T_w_cam0, the run's trajectory); cfg: the run config
    (its `adapt` and `evaluation`)."""
    size = (model.config.width, model.config.height)
    T_w_cam = np.stack([seq.calib.T_w_cam(poses_w_cam0[t], cam) for t in frames])
    partner = STEREO_PARTNER[cam]
    has_partner = cfg.adapt.stereo and partner in seq.cameras
    data = SequenceImages.read(
        len(frames), lambda i: seq.image(frames[i], cam), seq.calib.K(cam), T_w_cam, size,
        partner=(lambda i: seq.image(frames[i], partner)) if has_partner else None,
        T_w_partner=np.stack([seq.calib.T_w_cam(poses_w_cam0[t], partner) for t in frames])
        if has_partner else None)
    n_compare = min(cfg.adapt.compare_frames, len(frames))
    picks = sorted({int(round(x)) for x in np.linspace(0, len(frames) - 1, n_compare)}) \
        if n_compare else []
    unadapted = copy.deepcopy(model) if picks else None
    result = adapt(model, data, cfg.adapt, out_dir,
                   {"checkpoint": checkpoint_id, "camera": cam, "frames": [frames[0], frames[-1]]},
                   progress)
    before_rows, after_rows, depth = [], [], {}
    if picks:
        protocol = PROTOCOLS[cfg.evaluation.protocol]
        est_before = SequenceDepthEstimator.for_camera(unadapted, seq, cam, poses_w_cam0,
                                                        frames=frames)
        est_after = SequenceDepthEstimator.for_camera(model, seq, cam, poses_w_cam0, frames=frames)
        for i in picks:
            b, a = est_before.estimate(i), est_after.estimate(i)
            depth[frames[i]] = (b.d_fuse, a.d_fuse)
            gt = None
            if gt_kind != "none":
                gt = ground_truth_depth(seq, gt_kind, frames[i], cam, data.K, size)
            for rows, r in ((before_rows, b), (after_rows, a)):
                rows.append({br: (None if gt is None else depth_metrics(r.depth(br), gt,
                                                                         protocol))
                             for br in BRANCHES})
    def mean(rows):
        if not rows or gt_kind == "none":
            return None
        return {br: mean_metrics([r[br] for r in rows]) for br in BRANCHES}

    return AdaptationReport(result, [frames[i] for i in picks], mean(before_rows),
                            mean(after_rows), depth, cfg.evaluation.protocol)
