"""`afmap train`: train AFNet from a YAML config (single process or under torchrun)."""
from __future__ import annotations

import json
import os
from typing import Annotated, Optional

import typer

from configs.loading import load, parse_settings
from configs.train import TrainConfig
from pipeline.cli import options

HELP = ("Train AFNet on synthetic sequences (generated once into a cache) and/or KITTI "
        "sequences with LiDAR ground truth. Checkpoints are written atomically to OUT/last.pt "
        "and a rerun of the same command resumes from them. For several processes: torchrun "
        "--nproc_per_node 2 -m pipeline.cli train ... The config is a training config, e.g. "
        "configs/train_cpu.yaml (without --config: the defaults in configs/train.py).")

Out = options.out("output folder (default: out_dir of the config)", required=False)
Steps = Annotated[Optional[int], typer.Option("--steps", help="override optim.steps")]
Jobs = Annotated[int, typer.Option(
    "--jobs", min=1, help="generate the synthetic worlds missing from the cache with this many "
    "processes before training (default 1: the trainer generates them one after another)")]
NoResume = Annotated[bool, typer.Option(
    "--no-resume", help="start from scratch even if OUT/last.pt exists")]


def register(app: typer.Typer) -> None:
    app.command("train", help=HELP,
                short_help="train AFNet from a YAML config")(options.deferred(command))


def effective_config(config: str | None, settings: list[str], steps: int | None) -> TrainConfig:
    over = parse_settings(settings)
    if steps is not None:
        over["optim.steps"] = steps
    return load(TrainConfig, config, over)


def command(config: options.Config = None, out: Out = None, steps: Steps = None,
            jobs: Jobs = 1, no_resume: NoResume = False, settings: options.Settings = [],  # noqa: B006
            print_config: options.PrintConfig = False, quiet: options.Quiet = False) -> int:
    cfg = effective_config(config, settings, steps)
    if print_config:
        data = cfg.model_dump(mode="json")
        data["model"] = cfg.model_config_resolved().model_dump(mode="json")
        return options.print_config(data)
    from pipeline.training.trainer import Trainer

    if jobs > 1 and os.environ.get("RANK", "0") == "0":  # under torchrun, rank 0 alone
        from pipeline.training.training_data import generate_worlds

        generate_worlds(cfg, jobs)
    summary = Trainer(cfg, out, resume=not no_resume, progress=not quiet).run()
    print(json.dumps(summary, indent=2, default=float))
    return 0
