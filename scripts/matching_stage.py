"""The matching stage's old command line (issue 17; the shipped recipe's stage 1), kept working.

The stage is `afmap train`'s now (stage: matching, pipeline/training/matching_stage.py):

    .venv/bin/afmap train --config configs/train_matching.yaml --out runs/matching_stage

This wrapper maps the flags it had onto that config's keys and runs the same `Trainer`
(configs/train_matching.yaml lists them); --eval-only scores OUT/model.pt again.

    .venv/bin/python scripts/matching_stage.py --steps 1200 --out runs/matching_stage
    .venv/bin/python scripts/matching_stage.py --eval-only --out runs/matching_stage
    .venv/bin/python scripts/matching_stage.py --data-size 640x192 --crop 320x96 --seeds 1000-1011 \
        --eval-size 640x192 --out runs/matching_stage_crops   # 320x96 steps at 640x192's parallax
    .venv/bin/python scripts/matching_stage.py --steps 1200 --depth-planes inverse --matching-scale 2 \
        --out runs/matching_stage_half   # the cost volume at 1/2 resolution (160x48)
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from afnet.checkpoint import load_checkpoint  # noqa: E402
from configs.loading import load  # noqa: E402
from configs.train import TrainConfig  # noqa: E402
from pipeline.evaluation.depth_bands import bands_markdown  # noqa: E402
from pipeline.training.matching_stage import MatchingStep, write_evaluation  # noqa: E402
from pipeline.training.trainer import Trainer  # noqa: E402

CONFIG = REPO / "configs" / "train_matching.yaml"


def _size(text: str) -> list[int]:
    return [int(v) for v in text.lower().split("x")]


def _seeds(text: str) -> list[int]:
    a, b = (int(v) for v in text.split("-"))
    return list(range(a, b + 1))


#: flag -> (config key, value parser); a flag left out keeps the config's value.
FLAGS = {
    "steps": ("optim.steps", int), "batch": ("optim.batch_size", int), "lr": ("optim.max_lr", float),
    "ce_weight": ("matching.ce_weight", float), "min_baseline": ("sources.min_baseline", float),
    "max_depth": ("model_overrides.max_depth", float),
    "visibility": ("model_overrides.visibility", str), "depth_planes": ("model_overrides.depth_planes", str),
    "matching_scale": ("model_overrides.matching_scale", int), "init": ("init_from", str),
    "seeds": ("data.synthetic.train_seeds", _seeds), "data_size": ("matching.data_size", _size),
    "crop": ("matching.crop", _size), "eval_size": ("matching.eval_size", _size),
    "threads": ("threads", int), "seed": ("seed", int),
}


def config(args: argparse.Namespace) -> TrainConfig:
    over = {key: parse(getattr(args, flag)) for flag, (key, parse) in FLAGS.items()
            if getattr(args, flag) is not None}
    if args.steps is not None:
        over["val_every"] = max(args.steps, 1)  # the volume scored once, at the end
    return load(TrainConfig, CONFIG, over)


def arguments() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default=None, help="output folder (default: the config's out_dir)")
    p.add_argument("--steps", type=int)
    p.add_argument("--batch", type=int)
    p.add_argument("--lr", type=float)
    p.add_argument("--ce-weight", type=float)
    p.add_argument("--min-baseline", type=float)
    p.add_argument("--max-depth", type=float)
    p.add_argument("--visibility", choices=("release", "masked"))
    p.add_argument("--depth-planes", choices=("log", "inverse"))
    p.add_argument("--matching-scale", type=int, choices=(4, 2))
    p.add_argument("--init", help="start from this checkpoint's weights (init_from)")
    p.add_argument("--seeds", help="A-B: the training worlds' seeds")
    p.add_argument("--eval-only", action="store_true", help="score OUT/model.pt again")
    p.add_argument("--data-size", help="WxH of the training frames")
    p.add_argument("--crop", help="WxH random crops of them per step")
    p.add_argument("--eval-size", help="WxH of the held-out frames scored")
    p.add_argument("--threads", type=int)
    p.add_argument("--seed", type=int)
    return p


def main(argv=None) -> int:
    args = arguments().parse_args(argv)
    cfg = config(args)
    out = Path(args.out or cfg.out_dir)
    if args.eval_only:
        model, _ = load_checkpoint(out / "model.pt")
        result = MatchingStep(cfg, cfg.model_config_resolved(), model.cost_volume.depths.device).validate(model)
        write_evaluation(out, result)
        print(bands_markdown(result))
        return 0
    summary = Trainer(cfg, out).run()
    print(json.dumps(summary, indent=2, default=float))
    return 0


if __name__ == "__main__":
    sys.exit(main())
