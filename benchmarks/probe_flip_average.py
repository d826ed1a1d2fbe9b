"""Test-time mirroring: does averaging a frame's depth with its mirrored window's help?

Each window is run twice, as it is and left-right mirrored (images, intrinsics and poses,
`pipeline.training.samples.mirror`, as training mirrors samples); the mirrored depth is
flipped back and the two are averaged geometrically (sqrt(d d')). Prints AbsRel per branch
(as is / mirrored / averaged) on the held-out synthetic worlds 4000/4001 (every 2nd window,
ground-truth poses, AFNet protocol at the network's size) and on the held-back real frames
40-55 (kiss-icp poses, LiDAR at the network's size, as the trainer validates them).

    .venv/bin/python benchmarks/probe_flip_average.py [--checkpoint checkpoints/afnet_cpu.pt]

Not a pipeline option: benchmarks/RESULTS_probe.md, section 9, says why.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "scripts"))

BRANCHES = ("fuse", "single", "multi")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--checkpoint", default=str(REPO / "checkpoints" / "afnet_cpu.pt"))
    ap.add_argument("--real-config", default=str(REPO / "configs" / "train_cpu_oneway_long.yaml"),
                    help="training config whose data.real names the held-back real frames")
    args = ap.parse_args()

    from afnet.checkpoint import load_checkpoint
    from configs.loading import load
    from configs.train import TrainConfig
    from pipeline.evaluation.depth_metrics import AFNET_PROTOCOL, depth_metrics, mean_metrics
    from pipeline.training.engine import normalise, prepare_batch
    from pipeline.training.samples import load_sequence, mirror
    from pipeline.training.training_data import prepare_training_data, windows
    from probe_common import heldout_sequences

    torch.set_num_threads(2)
    model, _ = load_checkpoint(args.checkpoint)
    model.eval()
    cfg = model.config
    heldout = [load_sequence(s, 2, (cfg.width, cfg.height)) for s in heldout_sequences(cfg)]
    tcfg = load(TrainConfig, args.real_config)
    tcfg.data.synthetic.train_seeds, tcfg.data.synthetic.val_seeds = [], []
    real = prepare_training_data(tcfg).real_val
    print(f"checkpoint {args.checkpoint}")
    print("| frames | branch | as is | mirrored | averaged |\n|---|---|---|---|---|")
    for name, seqs, every in (("held-out synthetic 4000/4001", heldout, 2), ("real frames 40-55", real, 1)):
        ds = windows(seqs, cfg, model.sources)
        per = {(b, k): [] for b in BRANCHES for k in ("as is", "mirrored", "averaged")}
        with torch.inference_mode():
            for i in range(0, len(ds), every):
                b = prepare_batch(torch.utils.data.default_collate([ds[i]]), cfg, torch.device("cpu"))
                im, K, E, d = b["images01"], b["K"], b["extrinsics"], b["depth"]
                r = model(normalise(im, cfg), K, E)
                fim, _, fK, fE = mirror(im, d, K, E, torch.tensor([True]))
                rf = model(normalise(fim, cfg), fK, fE)
                gt = d[0, 0].numpy()
                for br in BRANCHES:
                    a = getattr(r, f"d_{br}")[0, 0]
                    f = getattr(rf, f"d_{br}")[0, 0].flip(-1)
                    for k, pred in (("as is", a), ("mirrored", f), ("averaged", torch.sqrt(a * f))):
                        per[(br, k)].append(depth_metrics(pred.numpy(), gt, AFNET_PROTOCOL))
        for br in BRANCHES:
            cells = " | ".join(f"{mean_metrics(per[(br, k)])['abs_rel']:.4f}" for k in ("as is", "mirrored", "averaged"))
            print(f"| {name} | {br} | {cells} |", flush=True)


if __name__ == "__main__":
    main()
