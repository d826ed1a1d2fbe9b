"""Shared set-up of the fusion diagnostics (scripts/fusion_probe.py, scripts/fusion_design_probe.py);
`heldout_sequences` also serves scripts/ship_checkpoint.py and scripts/compare_checkpoints.py.

Both take the shipped checkpoint with every weight frozen, draw augmented
training batches as configs/train_cpu.yaml's trainer does, and score a model
on the validation seeds (the trainer's protocol) and on the held-out seeds
4000/4001 (40 frames, ground-truth poses).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

REPO = Path(__file__).resolve().parents[1]


def frozen_setup(checkpoint: str):
    """-> (train config, its TrainingData (training windows, validation sequences, held-back
    real frames), frozen eval model)."""
    from afnet.checkpoint import load_checkpoint
    from configs.loading import load
    from configs.train import TrainConfig
    from pipeline.training.training_data import prepare_training_data

    torch.set_num_threads(2)
    cfg = load(TrainConfig, REPO / "configs" / "train_cpu.yaml")
    data = prepare_training_data(cfg, progress=True)
    model, _ = load_checkpoint(checkpoint)
    model.eval()
    for p in model.parameters():
        p.requires_grad_(False)
    return cfg, data, model


def augmented_batch(data, cfg, model_cfg, step: int, seed: int, noise_step: int | None = None):
    """Training batch `step` of a permutation seeded by `seed`, with pose-noise and photometric
    augmentation (pose noise as at training step `noise_step`, default `step`).
    -> (normalised images (B, N, 3, H, W), K (B, 4, 4), extrinsics (B, N, 4, 4), depth (B, 1, H, W))."""
    from pipeline.training.augment import photometric
    from pipeline.training.engine import (augment_poses, global_batch_indices, normalise,
                                          prepare_batch)

    idx = global_batch_indices(len(data), cfg.optim.batch_size, step, seed)
    b = prepare_batch(torch.utils.data.default_collate([data[int(i)] for i in idx]), model_cfg,
                      torch.device("cpu"))
    rng = np.random.default_rng([seed, step])
    gen = torch.Generator().manual_seed(int(rng.integers(2**31)))
    images01, E, _ = augment_poses(b["images01"], b["extrinsics"], cfg.augment, rng,
                                   step if noise_step is None else noise_step)
    images01 = photometric(images01, gen, cfg.augment.photometric)
    return normalise(images01, model_cfg), b["K"], E, b["depth"]


def heldout_sequences(model_cfg, seeds=(4000, 4001), frames: int = 40, cache_prefix: str = "heldout"):
    """Synthetic worlds `seeds` at the model's size (camera 2 only), cached under
    cache/synth/<cache_prefix><seed>_f<frames>."""
    from configs.synth import SynthConfig
    from pipeline.data.synth import generate_sequence

    return [generate_sequence(SynthConfig(seed=s, frames=frames, width=model_cfg.width,
                                          height=model_cfg.height, cameras=(2,), lidar=False),
                              REPO / "cache" / "synth" / f"{cache_prefix}{s}_f{frames}", "00",
                              progress=False)
            for s in seeds]


def scores(cfg, model, data, seqs) -> tuple[dict, dict]:
    """-> (validation AbsRel per branch as the trainer of `cfg` scores it on `data`,
    held-out AbsRel per branch on `seqs`), rounded to 1e-4."""
    from configs.model import BRANCHES
    from pipeline.experiments.noise_bench import run_noise_bench
    from pipeline.training.validation import validate

    v = validate(model, cfg.model_config_resolved(), data.val, data.real_val, torch.device("cpu"))
    bench = run_noise_bench(model, seqs, 2, settings=("0",), progress=False)
    return ({k: round(m["abs_rel"], 4) for k, m in v.items()},
            {b: round(bench.overall["0"][b]["abs_rel"], 4) for b in BRANCHES})
