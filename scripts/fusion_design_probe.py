"""Diagnostic: which fusion design can pick the better branch per pixel?

    .venv/bin/python scripts/fusion_design_probe.py --batches 400 --steps 2000

Freezes the branches of checkpoints/afnet_cpu.pt, records the fusion inputs of
--batches training batches (configs/train_cpu.yaml's data, pose-noise and
photometric augmentation), trains each candidate fusion on those records
(the fused L1 term of the loss), and prints validation AbsRel (the trainer's
protocol) and held-out AbsRel (seeds 4000/4001, 40 frames, ground-truth poses)
with each candidate in the shipped model. Nothing is saved. The figures in
checkpoints/README.md were measured on sha256 adc56192 (the joint run with its
AF module, runs/train_cpu_baseline/model.pt after `afmap train --config
configs/train_cpu.yaml`; give it with --checkpoint to redo them).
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
sys.path.insert(0, str(REPO / "scripts"))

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

    from probe_common import augmented_batch, frozen_setup, heldout_sequences, scores

    cfg, data, model = frozen_setup(args.checkpoint)
    mc = model.config
    lo, hi = mc.min_depth, mc.max_depth
    shipped = model.fusion
    rec = Recorder(shipped)
    model.fusion = rec
    gts = []
    t0 = time.time()
    with torch.no_grad():
        for step in range(args.batches):
            images, K, E, gt = augmented_batch(data.train, cfg, mc, step, 777, noise_step=step + 10**6)
            model(images, K, E)
            gts.append(torch.where((gt >= lo) & (gt <= hi), gt, torch.zeros_like(gt)))
    records = rec.records
    print(f"recorded {len(records)} batches in {time.time() - t0:.0f} s", flush=True)
    seqs = heldout_sequences(mc)

    def evaluate(fusion: nn.Module, label: str) -> None:
        model.fusion = fusion.eval()
        v, held = scores(cfg, model, data, seqs)
        print(f"{label}: validation", v, "held-out", held, flush=True)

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
