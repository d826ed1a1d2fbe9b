"""Diagnostic: is the shipped checkpoint's AF module under-trained?

    .venv/bin/python scripts/fusion_probe.py --steps 600 --max-lr 1e-3

Fine-tunes only `model.fusion` of checkpoints/afnet_cpu.pt (branches frozen, in
eval mode) on configs/train_cpu.yaml's data and augmentation (AdamW, one-cycle
to --max-lr), then prints the validation AbsRel (the trainer's protocol) and
the held-out AbsRel (seeds 4000/4001, 40 frames, ground-truth poses). Nothing
is saved. Results: checkpoints/README.md, measured on sha256 adc56192 (the joint
run with its AF module, runs/train_cpu_baseline/model.pt after `afmap train
--config configs/train_cpu.yaml`; give it with --checkpoint to redo them).
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import torch

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "scripts"))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--steps", type=int, default=600)
    ap.add_argument("--max-lr", type=float, default=1e-3)
    ap.add_argument("--checkpoint", default=str(REPO / "checkpoints" / "afnet_cpu.pt"))
    args = ap.parse_args()

    from afnet.loss import afnet_loss
    from probe_common import augmented_batch, frozen_setup, heldout_sequences, scores

    cfg, data, model = frozen_setup(args.checkpoint)
    params = list(model.fusion.parameters())
    for p in params:
        p.requires_grad_(True)
    opt = torch.optim.AdamW(params, lr=args.max_lr, weight_decay=1e-2)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=args.max_lr, total_steps=args.steps,
                                                pct_start=0.1)
    mc = model.config
    depth_range = (mc.min_depth, mc.max_depth)
    t0 = time.time()
    for step in range(args.steps):
        images, K, E, depth = augmented_batch(data.train, cfg, mc, step, 123)
        loss = afnet_loss(model(images, K, E), depth, 1.0, depth_range)
        opt.zero_grad()
        loss.total.backward()
        opt.step()
        sched.step()
        if step % 100 == 0:
            print(f"step {step}: loss {float(loss.total.detach()):.3f}, {time.time() - t0:.0f} s", flush=True)
    print(f"fusion-only training: {time.time() - t0:.0f} s for {args.steps} steps")
    v, held = scores(cfg, model, data, heldout_sequences(mc))
    print("validation AbsRel", v)
    print("held-out AbsRel", held)


if __name__ == "__main__":
    main()
