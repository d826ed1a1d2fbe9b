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

Prints a table of the bounds; --json writes every figure. A command line over
pipeline.experiments.checkpoint_scoring.evaluate_candidate (the bounds and the pure-matcher
reaction: pipeline.training.candidate_scoring).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path


REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))


def main(argv=None) -> int:
    import torch

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--checkpoint", required=True)
    p.add_argument("--no-real", action="store_true", help="leave out the real frames")
    p.add_argument("--json", help="write every figure here")
    p.add_argument("--threads", type=int, default=2)
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)

    from pipeline.experiments.checkpoint_scoring import evaluate_candidate

    evaluate_candidate(args.checkpoint, real=not args.no_real, json_path=args.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
