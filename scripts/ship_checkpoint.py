"""Ship a finished training run as the project's checkpoint, with its provenance.

    .venv/bin/python scripts/ship_checkpoint.py --config configs/train_cpu_real.yaml \
        --init-config configs/train_cpu.yaml --out checkpoints/afnet_cpu.pt

Copies RUN/model.pt to OUT and writes OUT's provenance beside it
(`afnet_cpu.provenance.json` and `.md`): the exact training command, seeds,
steps, wall time and per-step time, the machine, the validation metrics of the
last validation, and the held-out evaluations: the pose-noise benchmark on seeds
never used in training and, for a run with real drives, the held-back real frames
under the standard KITTI protocol (scripts/score_real.py).

A command line over pipeline.experiments.checkpoint_scoring.ship_checkpoint (the copy and
the provenance: pipeline.training.shipping).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--run", default=None, help="the run folder (default: the config's out_dir)")
    ap.add_argument("--config", default="configs/train_cpu_fusion.yaml")
    ap.add_argument("--out", default="checkpoints/afnet_cpu.pt")
    ap.add_argument("--heldout-seeds", type=int, nargs="+", default=[4000, 4001])
    ap.add_argument("--heldout-frames", type=int, default=40)
    ap.add_argument("--init-config", nargs="*", default=[],
                    help="for a run with init_from: the training configs that made that checkpoint, "
                         "first run first (their commands go first in the provenance)")
    ap.add_argument("--first-command", default=None,
                    help="for a recipe whose first stage is not `afmap train` (e.g. scripts/matching_stage.py): "
                         "that stage's command line, put first in the provenance")
    args = ap.parse_args(argv)

    from pipeline.experiments.checkpoint_scoring import ship_checkpoint
    from pipeline.training.shipping import UnshippableRun

    try:
        shipped = ship_checkpoint(args.config, args.out, run=args.run, heldout_seeds=args.heldout_seeds,
                                  heldout_frames=args.heldout_frames, init_configs=args.init_config,
                                  first_command=args.first_command)
    except UnshippableRun as exc:
        sys.exit(str(exc))
    print(shipped.markdown, end="")


if __name__ == "__main__":
    main()
