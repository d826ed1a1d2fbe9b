"""Score a candidate checkpoint against every bound the shipped one is tested on.

    .venv/bin/python scripts/evaluate_candidate.py --checkpoint runs/X/model.pt --json runs/X/bounds.json

Runs, with the same data and protocol as the tests (so that a candidate is chosen by
what the tests will say of it, not by a look-alike):

1. The pose-noise benchmark on the held-out worlds 4000/4001 (40 frames, ground-truth
   poses, the AFNet protocol), as tests/test_shipped_checkpoint.py's fixture, and each
   of that module's bounds (issue 6 and issue 17) with pass or fail.
2. What a pure matcher would show under delta 0.05. Scaling a window's relative poses
   by c = 1 +- delta moves depth triangulated from them by c (exactly for translation;
   the rotations between neighbouring frames are small), so a branch whose depth came
   from matching alone, with the true-pose errors it has, would score mean|c * d / gt - 1|
   at delta 0.05. Its ratio to the true-pose AbsRel is the most the delta-0.05 bound
   (>= 1.3 x) can see of this branch; a ground-truth matcher scores exactly delta.
3. The real frames held back from training (raw drive frames 40-55, kiss-icp poses,
   the KITTI protocol at full resolution), as tests/test_real_depth.py.

Prints a table of the bounds; --json writes every figure.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path


REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

HELD_OUT_SEEDS = (4000, 4001)
DELTA = 0.05


def pure_matcher_reaction(model, seqs, cam: int = 2, delta: float = DELTA) -> dict:
    """AbsRel of each branch at true poses and of c * depth (c = 1 +- delta, the bench's
    halves): {branch: {"true": a, "scaled": b, "ratio": b / a}} over all frames."""
    from afmap_core.geometry import resize_image
    from afnet.pose_noise import noise_signs
    from afnet.sequence import SequenceDepthEstimator
    from pipeline.evaluation.depth_metrics import PROTOCOLS, depth_metrics, mean_metrics
    from configs.model import BRANCHES
    from pipeline.evaluation.ground_truth import ground_truth_depth, ground_truth_kind

    proto = PROTOCOLS["afnet"]
    size = (model.config.width, model.config.height)
    rows = {b: {"true": [], "scaled": []} for b in BRANCHES}
    for seq in seqs:
        K_img = seq.calib.K(cam)
        stage = SequenceDepthEstimator.for_camera(model, seq, cam, seq.gt_poses)
        kind = ground_truth_kind(seq, cam)
        signs = noise_signs(len(seq), 0)  # the bench's halves (seed 0, every frame)
        for t in range(len(seq)):
            _, K = resize_image(seq.image(t, cam), K_img, size)
            gt = ground_truth_depth(seq, kind, t, cam, K, size)
            d = stage.estimate(t, "0", 1)
            c = 1.0 + int(signs[t]) * delta
            for b in BRANCHES:
                pred = d.depth(b)
                rows[b]["true"].append(depth_metrics(pred, gt, proto))
                rows[b]["scaled"].append(depth_metrics(c * pred, gt, proto))
    out = {}
    for b in BRANCHES:
        a = mean_metrics(rows[b]["true"])["abs_rel"]
        s = mean_metrics(rows[b]["scaled"])["abs_rel"]
        out[b] = {"true": a, "scaled": s, "ratio": s / a}
    return out


def bounds(res) -> list[tuple[str, str, bool]]:
    """(name, figures, met) of tests/test_shipped_checkpoint.py's bounds."""
    ab = {s: {b: res.overall[s][b]["abs_rel"] for b in ("fuse", "single", "multi")} for s in res.settings}
    m = ab["0"]
    rr = {b: res.r_rel(b) for b in ("fuse", "single", "multi")}
    every = all(ab[s]["fuse"] <= min(ab[s]["single"], ab[s]["multi"]) for s in res.settings)
    worst = max(res.settings, key=lambda s: ab[s]["fuse"] - min(ab[s]["single"], ab[s]["multi"]))
    out = [
        ("6: fused <= 0.08", f"{m['fuse']:.4f}", m["fuse"] <= 0.08),
        ("6: fused <= better branch", f"{m['fuse']:.4f} / {m['single']:.4f} / {m['multi']:.4f}",
         m["fuse"] <= min(m["single"], m["multi"])),
        ("6: delta 0.05 and ID fused <= 1.05 x single",
         f"{ab['0.05']['fuse']:.4f} vs {ab['0.05']['single']:.4f}; {ab['ID']['fuse']:.4f} vs {ab['ID']['single']:.4f}",
         all(ab[s]["fuse"] <= 1.05 * ab[s]["single"] for s in ("0.05", "ID"))),
        ("6: R-Rel fused < multi", f"{rr['fuse']:.4f} vs {rr['multi']:.4f}", rr["fuse"] < rr["multi"]),
        ("17: fused <= both at every setting", f"worst {worst}: {ab[worst]['fuse']:.4f} / "
         f"{ab[worst]['single']:.4f} / {ab[worst]['multi']:.4f}", every),
        ("17: fused <= 0.07", f"{m['fuse']:.4f}", m["fuse"] <= 0.07),
        ("17: multi <= 0.85 x single", f"{m['multi'] / m['single']:.3f} x", m["multi"] <= 0.85 * m["single"]),
        ("17: multi at delta 0.05 >= 1.3 x", f"{ab['0.05']['multi'] / m['multi']:.3f} x",
         ab["0.05"]["multi"] >= 1.3 * m["multi"]),
        ("17: multi at ID >= 1.5 x", f"{ab['ID']['multi'] / m['multi']:.3f} x", ab["ID"]["multi"] >= 1.5 * m["multi"]),
        ("17: R-Rel fused <= 0.95 x multi", f"{rr['fuse']:.4f} vs {0.95 * rr['multi']:.4f}",
         rr["fuse"] <= 0.95 * rr["multi"]),
    ]
    return out


def main(argv=None) -> int:
    import torch

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--checkpoint", required=True)
    p.add_argument("--no-real", action="store_true", help="leave out the real frames")
    p.add_argument("--json", help="write every figure here")
    p.add_argument("--threads", type=int, default=2)
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)

    from probe_common import heldout_sequences

    from afnet.checkpoint import load_checkpoint
    from pipeline.experiments.noise_bench import run_noise_bench

    model, extra = load_checkpoint(args.checkpoint)
    t0 = time.perf_counter()
    seqs = heldout_sequences(model.config, HELD_OUT_SEEDS, 40)
    res = run_noise_bench(model, seqs, 2, progress=False)
    figures = {"checkpoint": args.checkpoint,
               "total_training_s": (extra.get("train_summary") or {}).get("total_training_s"),
               "noise_bench": {s: {b: res.overall[s][b]["abs_rel"] for b in ("fuse", "single", "multi")}
                               for s in res.settings},
               "r_rel": {b: res.r_rel(b) for b in ("fuse", "single", "multi")}}
    print(f"{args.checkpoint}: held out {HELD_OUT_SEEDS}, {time.perf_counter() - t0:.0f} s; "
          f"training {figures['total_training_s'] or float('nan'):.0f} s")
    print("| setting | fused | single | multi |\n|---|---|---|---|")
    for s, v in figures["noise_bench"].items():
        print(f"| {s} | {v['fuse']:.4f} | {v['single']:.4f} | {v['multi']:.4f} |")
    r = figures["r_rel"]
    print(f"| R-Rel | {r['fuse']:.4f} | {r['single']:.4f} | {r['multi']:.4f} |\n")
    checks = bounds(res)
    print("| bound | figures | met |\n|---|---|---|")
    for name, fig, ok in checks:
        print(f"| {name} | {fig} | {'yes' if ok else 'no'} |")
    figures["bounds"] = [{"bound": n, "figures": f, "met": ok} for n, f, ok in checks]

    pm = pure_matcher_reaction(model, seqs)
    figures["pure_matcher_delta_0.05"] = pm
    print(f"\nA pure matcher with these errors at delta {DELTA}: mean|c d / gt - 1|, c = 1 +- {DELTA}")
    print("| branch | true poses | c x depth | ratio |\n|---|---|---|---|")
    for b, v in pm.items():
        print(f"| {b} | {v['true']:.4f} | {v['scaled']:.4f} | {v['ratio']:.3f} |")

    if not args.no_real:
        from pipeline.experiments.real_frames import DEFAULT_DRIVE, score_real, table

        if Path(DEFAULT_DRIVE).is_dir():
            real = score_real(model, DEFAULT_DRIVE, 40, 56, "kiss-icp", 2, "kitti")
            print("\nReal frames 40-55 (held back), kiss-icp poses, KITTI protocol:")
            print(table(real))
            figures["real_40_56"] = {k: v for k, v in real.items() if k not in ("depth", "gt", "images")}
            ok = real["fuse"]["raw"]["abs_rel"] <= 0.15 and real["fuse"]["raw"]["a1"] >= 0.80
            print(f"17: real fused AbsRel <= 0.15 and delta < 1.25 >= 0.80: {'yes' if ok else 'no'}")
        else:
            print(f"\n(no real frames: {DEFAULT_DRIVE} is absent)")
    if args.json:
        Path(args.json).write_text(json.dumps(figures, indent=1, default=float))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
