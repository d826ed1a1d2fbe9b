"""Does a checkpoint's multi-view branch use the poses?

    .venv/bin/python scripts/pose_sensitivity.py CHECKPOINT [CHECKPOINT ...]

On held-out seed 4000 (40 frames at 320x96, camera 2), with the default drive
(one full stop) and with a drive without the stop, prints the multi-view AbsRel
(pipeline.evaluation.depth_metrics' AFNet protocol: 1..60 m and its crop; every 4th
frame) with the true relative poses, with
them scaled by 1.05, and with no motion at all (scaled by 0), next to the
single-view AbsRel. Source frames follow the checkpoint's source_min_baseline.
A branch that matches across views gets much worse without
motion; one that ignores the cost volume does not change.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("checkpoints", nargs="+")
    args = ap.parse_args()

    from afnet.checkpoint import load_checkpoint
    from afnet.model import normalize_image
    from afnet.pose_noise import perturb_extrinsics
    from configs.synth import WorldConfig
    from pipeline.evaluation.depth_metrics import AFNET_PROTOCOL, depth_metrics
    from pipeline.training.samples import WindowDataset, load_sequence
    from pipeline.training.training_data import synthetic_sequence

    cache = REPO / "cache" / "synth"
    seqs = {"default drive": synthetic_sequence(4000, 40, (320, 96), cache, cameras=(2,)),
            "no stop": synthetic_sequence(4000, 40, (320, 96), cache, cameras=(2,),
                                          world=WorldConfig(stop=False))}
    print("| checkpoint | drive | multi, true poses | multi, x1.05 | multi, no motion | single |")
    print("|---|---|---|---|---|---|")
    for ck in args.checkpoints:
        model = load_checkpoint(ck)[0].eval()
        size = (model.config.width, model.config.height)
        for name, seq in seqs.items():
            ds = WindowDataset([load_sequence(seq, 2, size)], 2, model.config.source_min_baseline)
            multi = {1.0: [], 1.05: [], 0.0: []}
            single = []
            for i in range(2, len(ds) - 2, 4):
                s = ds[i]
                imgs = torch.stack([normalize_image(x.permute(1, 2, 0).numpy(), model.config.image_mean,
                                                    model.config.image_std) for x in s["images"]])[None]
                gt = s["depth"][0].numpy()
                abs_rel = lambda d: depth_metrics(d[0, 0].numpy(), gt, AFNET_PROTOCOL)["abs_rel"]
                for c in multi:
                    E = s["extrinsics"][None] if c == 1.0 else perturb_extrinsics(s["extrinsics"][None], c)
                    with torch.no_grad():
                        r = model(imgs, s["K"][None], E)
                    multi[c].append(abs_rel(r.d_multi))
                    if c == 1.0:
                        single.append(abs_rel(r.d_single))
            print(f"| {ck} | {name} | {np.mean(multi[1.0]):.4f} | {np.mean(multi[1.05]):.4f} | "
                  f"{np.mean(multi[0.0]):.4f} | {np.mean(single):.4f} |")


if __name__ == "__main__":
    main()
