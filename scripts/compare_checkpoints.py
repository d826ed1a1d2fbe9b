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
and the per-world AbsRel; writes OUT/compare.json and OUT/compare.md. A command line over
pipeline.experiments.checkpoint_scoring.compare_checkpoints (the tables:
pipeline.training.candidate_scoring).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--checkpoints", nargs="+", required=True)
    ap.add_argument("--seeds", type=int, nargs="+", default=list(range(5000, 5006)))
    ap.add_argument("--frames", type=int, default=40)
    ap.add_argument("--fusions", nargs="+", default=["checkpoint"],
                    help="fusions to score each checkpoint's branches with (checkpoint, rule, none)")
    ap.add_argument("--out", default="runs/compare")
    args = ap.parse_args(argv)

    import torch

    from pipeline.experiments.checkpoint_scoring import compare_checkpoints

    torch.set_num_threads(2)
    comparison = compare_checkpoints(args.checkpoints, seeds=args.seeds, frames=args.frames,
                                     fusions=args.fusions, out=args.out)
    print(comparison.markdown, end="")


if __name__ == "__main__":
    main()
