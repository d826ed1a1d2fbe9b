"""Validation of a training run: AbsRel per branch on held-back sequences.

`validate(model, model_cfg, val, real_val)` is what `Trainer` logs at every validation
step (metrics.csv, summary.json). The depth comes from the one windowed estimator
(`afnet.sequence.SequenceDepthEstimator`) over the sequences held in memory, as every other
stage's does.
"""
from __future__ import annotations

import numpy as np
import torch

from afnet.sequence import SequenceDepthEstimator
from configs.model import BRANCHES, ModelConfig
from pipeline.evaluation.depth_metrics import AFNET_PROTOCOL, depth_metrics, mean_metrics
from pipeline.training.samples import LoadedSequence
from pipeline.training.training_data import windows


def validate(model, model_cfg: ModelConfig, val: list[LoadedSequence],
             real_val: list[LoadedSequence] = (), every: int = 4) -> dict:
    """Depth metrics per branch (fuse, single, multi) on every `every`-th window of the
    validation sequences `val` and, as real_<branch>, on every window of the held-back
    real frames `real_val` (LiDAR ground truth). model: AFNet, left in eval mode;
    model_cfg: the config its windows and inputs are made for (their sources chosen as
    the model's own, `AFNet.sources`); the model runs where it is."""
    out = validate_on(model, model_cfg, val, every)
    for name, m in validate_on(model, model_cfg, list(real_val), 1).items():
        out[f"real_{name}"] = m
    return out


@torch.inference_mode()
def validate_on(model, model_cfg: ModelConfig, sequences: list[LoadedSequence],
                every: int = 4) -> dict:
    """Depth metrics per branch on every `every`-th window of `sequences` (their poses,
    their ground truth, AFNet protocol at the training size); {} without sequences.

    The windows are the training's (`windows`: the frames with a target, the model's own
    sources); each goes through the one windowed estimator (afnet.sequence), one per
    sequence, as every other stage's depth does. model_cfg's size is the sequences' own."""
    if not sequences:
        return {}
    model.eval()
    ds = windows(sequences, model_cfg, model.sources)
    estimators: dict[int, SequenceDepthEstimator] = {}
    per = {name: [] for name in BRANCHES}
    for s, t in ds.index[::every]:
        seq = sequences[s]
        if s not in estimators:
            estimators[s] = SequenceDepthEstimator(
                model, len(seq), lambda i, seq=seq: seq.images[i], seq.K,
                lambda i, seq=seq: np.linalg.inv(seq.T_w_cam[i]),
                size=(seq.images.shape[2], seq.images.shape[1]), sources=model.sources)
        r = estimators[s].estimate(t)
        for name in per:
            per[name].append(depth_metrics(r.depth(name), seq.depth[t], AFNET_PROTOCOL))
    return {name: mean_metrics(m) for name, m in per.items()}
