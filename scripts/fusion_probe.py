"""Diagnostic: is the shipped checkpoint's AF module under-trained?

    .venv/bin/python scripts/fusion_probe.py --steps 600 --max-lr 1e-3

Fine-tunes only `model.fusion` of checkpoints/afnet_cpu.pt (branches frozen, in
eval mode) on configs/train_cpu.yaml's data and augmentation (AdamW, one-cycle
to --max-lr), then prints the validation AbsRel (the trainer's protocol) and
the held-out AbsRel (seeds 4000/4001, 40 frames, ground-truth poses). Nothing
is saved. Results: checkpoints/README.md.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import torch

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--steps", type=int, default=600)
    ap.add_argument("--max-lr", type=float, default=1e-3)
    ap.add_argument("--checkpoint", default=str(REPO / "checkpoints" / "afnet_cpu.pt"))
    args = ap.parse_args()

    from afnet.checkpoint import load_checkpoint
    from afnet.loss import afnet_loss
    from configs.synth import SynthConfig
    from configs.train import TrainConfig
    from pipeline.noise_bench import run_noise_bench
    from pipeline.synth import generate_sequence
    from pipeline.training.augment import photometric
    from pipeline.training.engine import augment_poses, global_batch_indices, normalise, prepare_batch
    from pipeline.training.trainer import Trainer

    torch.set_num_threads(2)
    cfg = TrainConfig.from_yaml(REPO / "configs" / "train_cpu.yaml")
    trainer = Trainer(cfg, REPO / "runs" / "fusion_probe", resume=False)
    data, val = trainer._prepare_data()
    model, _ = load_checkpoint(args.checkpoint)
    model.eval()
    for p in model.parameters():
        p.requires_grad_(False)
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
        idx = global_batch_indices(len(data), cfg.optim.batch_size, step, 123)
        b = prepare_batch(torch.utils.data.default_collate([data[int(i)] for i in idx]), mc,
                          torch.device("cpu"))
        rng = np.random.default_rng([123, step])
        gen = torch.Generator().manual_seed(int(rng.integers(2**31)))
        images01, E = augment_poses(b["images01"], b["extrinsics"], cfg.augment, rng, step)
        images01 = photometric(images01, gen, cfg.augment.photometric)
        loss = afnet_loss(model(normalise(images01, mc), b["K"], E), b["depth"], 1.0, depth_range)
        opt.zero_grad()
        loss.total.backward()
        opt.step()
        sched.step()
        if step % 100 == 0:
            print(f"step {step}: loss {float(loss.total.detach()):.3f}, {time.time() - t0:.0f} s", flush=True)
    print(f"fusion-only training: {time.time() - t0:.0f} s for {args.steps} steps")
    trainer.model = model
    v = trainer._validate(val)
    print("validation AbsRel", {k: round(m["abs_rel"], 4) for k, m in v.items()})
    seqs = [generate_sequence(SynthConfig(seed=s, frames=40, width=mc.width, height=mc.height,
                                          cameras=(2,), lidar=False),
                              REPO / "cache" / "synth" / f"heldout{s}_f40", "00", progress=False)
            for s in (4000, 4001)]
    bench = run_noise_bench(model, seqs, 2, settings=("0",), progress=False)
    print("held-out AbsRel", {b: round(bench.overall["0"][b]["abs_rel"], 4)
                              for b in ("fuse", "single", "multi")})


if __name__ == "__main__":
    main()
