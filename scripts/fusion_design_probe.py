"""Diagnostic: which fusion design can pick the better branch per pixel?

    .venv/bin/python scripts/fusion_design_probe.py --batches 400 --steps 2000

Freezes the branches of checkpoints/afnet_cpu.pt, records the fusion inputs of
--batches training batches (configs/train_cpu.yaml's data, pose-noise and
photometric augmentation), trains each candidate fusion on those records
(the fused L1 term of the loss), and prints validation AbsRel (the trainer's
protocol) and held-out AbsRel (seeds 4000/4001, 40 frames, ground-truth poses)
with each candidate in the shipped model. Nothing is saved.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import torch
from torch import nn

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from afnet.fusion import AdaptiveFusion, FusionInputs, GuidedFusion  # noqa: E402


class Recorder(nn.Module):
    """Delegates to the shipped fusion and keeps a detached CPU copy of its inputs."""

    def __init__(self, inner: nn.Module):
        super().__init__()
        self.inner = inner
        self.records: list[FusionInputs] = []

    def forward(self, x: FusionInputs):
        self.records.append(FusionInputs(**{k: None if v is None else v.detach().clone()
                                            for k, v in x.__dict__.items()}))
        return self.inner(x)


def build(name: str, mc) -> nn.Module:
    if name == "af":
        return AdaptiveFusion(mc.num_views, mc.fusion_channels, mc.min_depth, mc.max_depth)
    if name == "guided":
        return GuidedFusion(mc, use_features=False)
    if name == "guided_feat":
        return GuidedFusion(mc, use_features=True)
    raise SystemExit(f"unknown candidate {name}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--batches", type=int, default=400)
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--max-lr", type=float, default=2e-3)
    ap.add_argument("--candidates", nargs="+", default=["af", "guided", "guided_feat"])
    ap.add_argument("--checkpoint", default=str(REPO / "checkpoints" / "afnet_cpu.pt"))
    args = ap.parse_args()

    from afnet.checkpoint import load_checkpoint
    from configs.synth import SynthConfig
    from configs.train import TrainConfig
    from pipeline.noise_bench import run_noise_bench
    from pipeline.synth import generate_sequence
    from pipeline.training.augment import photometric
    from pipeline.training.engine import augment_poses, global_batch_indices, normalise, prepare_batch
    from pipeline.training.trainer import Trainer

    torch.set_num_threads(2)
    cfg = TrainConfig.from_yaml(REPO / "configs" / "train_cpu.yaml")
    trainer = Trainer(cfg, REPO / "runs" / "fusion_design_probe", resume=False)
    data, val = trainer._prepare_data()
    model, _ = load_checkpoint(args.checkpoint)
    model.eval()
    for p in model.parameters():
        p.requires_grad_(False)
    mc = model.config
    lo, hi = mc.min_depth, mc.max_depth
    shipped = model.fusion
    rec = Recorder(shipped)
    model.fusion = rec
    gts = []
    t0 = time.time()
    with torch.no_grad():
        for step in range(args.batches):
            idx = global_batch_indices(len(data), cfg.optim.batch_size, step, 777)
            b = prepare_batch(torch.utils.data.default_collate([data[int(i)] for i in idx]), mc,
                              torch.device("cpu"))
            rng = np.random.default_rng([777, step])
            gen = torch.Generator().manual_seed(int(rng.integers(2**31)))
            images01, E = augment_poses(b["images01"], b["extrinsics"], cfg.augment, rng, step + 10**6)
            images01 = photometric(images01, gen, cfg.augment.photometric)
            model(normalise(images01, mc), b["K"], E)
            gt = b["depth"]
            gts.append(torch.where((gt >= lo) & (gt <= hi), gt, torch.zeros_like(gt)))
    records = rec.records
    print(f"recorded {len(records)} batches in {time.time() - t0:.0f} s", flush=True)

    seqs = [generate_sequence(SynthConfig(seed=s, frames=40, width=mc.width, height=mc.height,
                                          cameras=(2,), lidar=False),
                              REPO / "cache" / "synth" / f"heldout{s}_f40", "00", progress=False)
            for s in (4000, 4001)]

    def evaluate(fusion: nn.Module, label: str) -> None:
        model.fusion = fusion.eval()
        trainer.model = model
        v = trainer._validate(val)
        bench = run_noise_bench(model, seqs, 2, settings=("0",), progress=False)
        print(f"{label}: validation", {k: round(m["abs_rel"], 4) for k, m in v.items()},
              "held-out", {b: round(bench.overall["0"][b]["abs_rel"], 4) for b in ("fuse", "single", "multi")},
              flush=True)

    with torch.no_grad():
        evaluate(shipped, "shipped af")
    for name in args.candidates:
        torch.manual_seed(0)
        fusion = build(name, mc)
        opt = torch.optim.AdamW(fusion.parameters(), lr=args.max_lr, weight_decay=1e-2)
        sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=args.max_lr, total_steps=args.steps, pct_start=0.1)
        t0 = time.time()
        fusion.train()
        for step in range(args.steps):
            k = int(np.random.default_rng([5, step]).integers(len(records)))
            d_fuse, _ = fusion(records[k])
            gt = gts[k]
            valid = (gt > 0).float()
            loss = ((d_fuse - gt).abs() * valid).sum() / valid.sum().clamp(min=1)
            opt.zero_grad()
            loss.backward()
            opt.step()
            sched.step()
        n_par = sum(p.numel() for p in fusion.parameters())
        print(f"{name}: {n_par} parameters, {args.steps} steps in {time.time() - t0:.0f} s", flush=True)
        with torch.no_grad():
            evaluate(fusion, name)


if __name__ == "__main__":
    main()
