"""Seconds per training step (forward, loss, backward, AdamW) for model configs.

Used to choose the CPU-sized training configuration by measurement. Prints, per
config: parameters, GFLOP per step (torch FlopCounterMode), seconds per step,
achieved GFLOP/s against the ~83 GFLOP/s fp32 matmul peak of this machine.

    .venv/bin/python benchmarks/bench_train_step.py --batch 4 --steps 3 \
        --config configs/afnet_small.yaml [--set width=416 height=128 ...]
"""
from __future__ import annotations

import argparse
import time

import torch
import yaml
from torch.utils.flop_counter import FlopCounterMode

PEAK = 83.0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--config", default="configs/afnet_small.yaml")
    ap.add_argument("--set", nargs="*", default=[], help="overrides key=value (YAML values)")
    ap.add_argument("--batch", type=int, default=4)
    ap.add_argument("--steps", type=int, default=3)
    ap.add_argument("--channels-last", action="store_true",
                    help="2D convolutions in channels_last (afnet.model.use_channels_last)")
    ap.add_argument("--bf16", action="store_true", help="forward under torch.autocast(bfloat16)")
    ap.add_argument("--compile", action="store_true",
                    help="the model under torch.compile (inductor; compile time reported apart)")
    args = ap.parse_args()

    from afnet.loss import afnet_loss
    from afnet.model import AFNet, use_channels_last
    from configs.model import ModelConfig

    data = yaml.safe_load(open(args.config))
    for kv in args.set:
        k, v = kv.split("=", 1)
        data[k] = yaml.safe_load(v)
    cfg = ModelConfig.model_validate(data)
    model = AFNet(cfg)
    opt = torch.optim.AdamW(model.parameters(), lr=1e-4)
    B, N, H, W = args.batch, cfg.num_views, cfg.height, cfg.width
    images = torch.randn(B, N, 3, H, W)
    K = torch.eye(4).repeat(B, 1, 1)
    K[:, 0, 0] = K[:, 1, 1] = 0.58 * W
    K[:, 0, 2], K[:, 1, 2] = W / 2, H / 2
    E = torch.eye(4).repeat(B, N, 1, 1)
    E[:, 1, 2, 3] = 1.0
    E[:, 2, 2, 3] = -1.0
    gt = torch.rand(B, 1, H, W) * 40 + 2

    if args.channels_last:
        use_channels_last(model)
    run = torch.compile(model) if args.compile else model

    def step():
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=args.bf16):
            r = run(images, K, E)
        loss = afnet_loss(r, gt)
        opt.zero_grad()
        loss.total.backward()
        opt.step()

    model.train()
    t = time.perf_counter()
    step()  # warm-up (and compilation)
    print(f"first step {time.perf_counter() - t:.1f} s")
    times = []
    for _ in range(args.steps):
        t = time.perf_counter()
        step()
        times.append(time.perf_counter() - t)
    # Counted last: a step under FlopCounterMode runs far slower and would skew timing.
    run = model  # FlopCounterMode does not see inside a compiled graph
    with FlopCounterMode(display=False) as fc:
        step()
    gflop = fc.get_total_flops() / 1e9
    s = min(times)
    params = sum(p.numel() for p in model.parameters())
    print(f"{cfg.backbone} {W}x{H} D={cfg.num_depth_bins} batch {B}: {params/1e6:.2f} M params, "
          f"{gflop:.1f} GFLOP/step, {s:.3f} s/step (best of {args.steps}), "
          f"{gflop/s:.1f} GFLOP/s = {100*gflop/s/PEAK:.0f}% of {PEAK:.0f} peak, "
          f"threads {torch.get_num_threads()}"
          f"{', channels_last' if args.channels_last else ''}{', bf16 autocast' if args.bf16 else ''}"
          f"{', torch.compile' if args.compile else ''}")


if __name__ == "__main__":
    main()
