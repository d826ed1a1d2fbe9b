"""Validation of a training run: AbsRel per branch on held-back sequences.

`validate(model, model_cfg, val, real_val)` is what `Trainer` logs at every validation
step (metrics.csv, summary.json), and what the probes in scripts/ score a model with.
"""
from __future__ import annotations

import torch

from configs.model import BRANCHES, ModelConfig
from pipeline.evaluation.depth_metrics import AFNET_PROTOCOL, depth_metrics, mean_metrics
from pipeline.training.engine import normalise, prepare_batch
from pipeline.training.samples import LoadedSequence
from pipeline.training.training_data import windows


def validate(model, model_cfg: ModelConfig, val: list[LoadedSequence],
             real_val: list[LoadedSequence] = (), device: torch.device | None = None,
             every: int = 4) -> dict:
    """Depth metrics per branch (fuse, single, multi) on every `every`-th window of the
    validation sequences `val` and, as real_<branch>, on every window of the held-back
    real frames `real_val` (LiDAR ground truth). model: AFNet, left in eval mode;
    model_cfg: the config its windows and inputs are made for (their sources chosen as
    the model's own, `AFNet.sources`); device: the model's."""
    out = validate_on(model, model_cfg, val, device, every)
    for name, m in validate_on(model, model_cfg, list(real_val), device, 1).items():
        out[f"real_{name}"] = m
    return out


@torch.inference_mode()
def validate_on(model, model_cfg: ModelConfig, sequences: list[LoadedSequence],
                device: torch.device | None = None, every: int = 4) -> dict:
    """Depth metrics per branch on every `every`-th window of `sequences` (their poses,
    their ground truth, AFNet protocol at the training size); {} without sequences."""
    if not sequences:
        return {}
    device = device or next(model.parameters()).device
    model.eval()
    ds = windows(sequences, model_cfg, model.sources)
    per = {name: [] for name in BRANCHES}
    for i in range(0, len(ds), every):
        b = prepare_batch(torch.utils.data.default_collate([ds[i]]), model_cfg, device)
        r = model(normalise(b["images01"], model_cfg), b["K"], b["extrinsics"])
        gt = b["depth"][0, 0].cpu().numpy()
        for name in per:
            pred = r.depth(name)[0, 0].cpu().numpy()
            per[name].append(depth_metrics(pred, gt, AFNET_PROTOCOL))
    return {name: mean_metrics(m) for name, m in per.items()}
