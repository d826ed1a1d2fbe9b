"""`afmap train`: train AFNet from a YAML config (single process or under torchrun)."""
from __future__ import annotations

import argparse
import json

from configs.train import TrainConfig


def register(sub) -> None:
    p = sub.add_parser(
        "train", help="train AFNet from a YAML config",
        description="Train AFNet on synthetic sequences (generated once into a cache) and/or "
                    "KITTI sequences with LiDAR ground truth. Checkpoints are written atomically "
                    "to OUT/last.pt and a rerun of the same command resumes from them. For "
                    "several processes: torchrun --nproc_per_node 2 -m pipeline.cli train ...")
    p.add_argument("--config", required=True, help="training config, e.g. configs/train_cpu.yaml")
    p.add_argument("--out", default=None, help="output folder (default: out_dir of the config)")
    p.add_argument("--steps", type=int, default=None, help="override optim.steps")
    p.add_argument("--no-resume", action="store_true", help="start from scratch even if "
                   "OUT/last.pt exists")
    p.add_argument("--print-config", action="store_true",
                   help="print the effective config and exit")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import yaml

    cfg = TrainConfig.from_yaml(args.config)
    if args.steps is not None:
        cfg = cfg.model_copy(update={"optim": cfg.optim.model_copy(update={"steps": args.steps})})
        TrainConfig.model_validate(cfg.model_dump())
    if args.print_config:
        data = cfg.model_dump(mode="json")
        data["model"] = cfg.model_config_resolved().model_dump(mode="json")
        print(yaml.safe_dump(data, sort_keys=False))
        return 0
    from pipeline.training.trainer import Trainer

    summary = Trainer(cfg, args.out, resume=not args.no_resume).run()
    print(json.dumps(summary, indent=2, default=float))
    return 0
