"""Compare AFNet checkpoints on a wider selection set of synthetic worlds.

    .venv/bin/python scripts/compare_checkpoints.py \
        --checkpoints checkpoints/afnet_cpu.pt runs/candidate_fusion/afnet_cpu.pt \
        --out runs/compare

The trainer's validation set is two worlds of 25 frames each (every 4th of 100),
too few to choose between two runs whose scores differ by less than the spread
between worlds. This scores each checkpoint on more worlds: seeds 5000-5005 by
default, used neither in training (1000-1023), validation (9000/9001) nor the
held-out evaluation of the tests (4000/4001), at the network's resolution, with
ground-truth poses and the AFNet protocol (1..60 m).

--fusions scores each checkpoint's branches under several fusions ("checkpoint": its
own module; "rule": the parameter-free rule; "none": multi-view as fused), for a
side-by-side of fusions on the same branches.

Prints, per checkpoint (and fusion): fused, single-view and multi-view AbsRel over all
frames, in how many worlds the fused depth is no worse than the better branch,
and the per-world AbsRel; writes OUT/compare.json and OUT/compare.md.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--checkpoints", nargs="+", required=True)
    ap.add_argument("--seeds", type=int, nargs="+", default=list(range(5000, 5006)))
    ap.add_argument("--frames", type=int, default=40)
    ap.add_argument("--fusions", nargs="+", default=["checkpoint"],
                    help="fusions to score each checkpoint's branches with (checkpoint, rule, none)")
    ap.add_argument("--out", default="runs/compare")
    args = ap.parse_args()

    import torch
    from probe_common import heldout_sequences

    from afmap_core.atomic import write_json, write_text
    from afmap_core.provenance import file_sha256
    from configs.run import DepthStageConfig
    from afnet.checkpoint import load_depth_model
    from configs.model import BRANCHES
    from pipeline.experiments.noise_bench import run_noise_bench

    torch.set_num_threads(2)
    results = {}
    for path, fusion in [(c, f) for c in args.checkpoints for f in args.fusions]:
        model = load_depth_model(DepthStageConfig(checkpoint=path, fusion=fusion), torch.device("cpu"))
        key = path if len(args.fusions) == 1 else f"{path} [{fusion}]"
        seqs = heldout_sequences(model.config, args.seeds, args.frames, cache_prefix="select")
        bench = run_noise_bench(model, seqs, 2, settings=("0",), progress=False)
        per_world = {seed: {b: v["0"][b]["abs_rel"] for b in BRANCHES}
                     for seed, v in zip(args.seeds, bench.per_sequence.values())}
        overall = {b: bench.overall["0"][b]["abs_rel"] for b in BRANCHES}
        results[key] = {"sha256": file_sha256(path), "fusion": model.config.fusion,
                         "overall": overall, "per_world": per_world,
                         "fused_no_worse_worlds": sum(m["fuse"] <= min(m["single"], m["multi"])
                                                      for m in per_world.values())}
    lines = [f"# Checkpoints on selection worlds {args.seeds} ({args.frames} frames each, "
             "ground-truth poses, 1..60 m)", "",
             "| checkpoint | fusion | fused | single | multi | worlds with fused <= better branch |",
             "|---|---|---|---|---|---|"]
    for path, r in results.items():
        o = r["overall"]
        lines.append(f"| {path} (`{r['sha256'][:8]}`) | {r['fusion']} | {o['fuse']:.4f} | "
                     f"{o['single']:.4f} | {o['multi']:.4f} | {r['fused_no_worse_worlds']}/{len(args.seeds)} |")
    lines += ["", "Per world, fused / single / multi AbsRel:", "",
              "| seed | " + " | ".join(p for p in results) + " |",
              "|---|" + "---|" * len(results)]
    for seed in args.seeds:
        cells = [f"{r['per_world'][seed]['fuse']:.4f} / {r['per_world'][seed]['single']:.4f} / "
                 f"{r['per_world'][seed]['multi']:.4f}" for r in results.values()]
        lines.append(f"| {seed} | " + " | ".join(cells) + " |")
    out = Path(args.out)
    write_json(out / "compare.json", {"seeds": args.seeds, "frames": args.frames,
                                      "checkpoints": {p: {**r, "per_world": {str(k): v for k, v in
                                                                             r["per_world"].items()}}
                                                      for p, r in results.items()}})
    write_text(out / "compare.md", "\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
