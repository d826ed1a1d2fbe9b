"""Shipping a finished training run as a checkpoint, with its provenance.

`finished_summary(run)` reads a run folder's summary.json and refuses a run that cannot be
shipped (`UnshippableRun`); `copy_checkpoint(run, out)` copies RUN/model.pt to OUT
atomically; `provenance_record(...)` and `provenance_markdown(...)` state where the checkpoint
came from (command, seeds, steps, wall time, machine, validation, held-out scores) and
`provenance_paths(out)` names the files they go to beside it (`<stem>.provenance.json`
and `.md`).

Scoring the checkpoint on the held-out worlds needs the pose-noise benchmark and the real
frames of `pipeline.experiments`, a layer above this one: `ship_checkpoint` in
`pipeline.experiments.checkpoint_scoring` runs the whole (scripts/ship_checkpoint.py) and
passes the scores in here.
"""
from __future__ import annotations

import json
import os
import platform
import shutil
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

import torch

from afmap_core.atomic import atomic_path
from afmap_core.errors import DataError
from afmap_core.provenance import file_sha256
from configs.model import BRANCHES
from configs.train import TrainConfig
from pipeline.training.candidate_scoring import BenchResult


class UnshippableRun(DataError):
    """A training run that cannot be shipped: not finished, or its training time unknown."""


def finished_summary(run: str | Path) -> dict:
    """RUN/summary.json (the trainer's summary) of a run that can be shipped. Raises
    UnshippableRun when the run has not finished, or when its wall time or total training
    time is unknown (it, or a run it was built on, resumed from a checkpoint written before
    the trainer recorded its wall time)."""
    run = Path(run)
    summary = json.loads((run / "summary.json").read_text())
    if not summary.get("finished"):
        raise UnshippableRun("the training run has not finished; resume it first", run)
    if summary.get("wall_time_s") is None or summary.get("total_training_s") is None:
        raise UnshippableRun("the run's training time is unknown (it, or a run it was "
                             "built on, resumed from a checkpoint written before the trainer "
                             "recorded its wall time); the provenance cannot state it",
                             run / "summary.json")
    return summary


def copy_checkpoint(run: str | Path, out: str | Path) -> Path:
    """Copy RUN/model.pt to `out` atomically (a reader sees the old file or the whole new
    one) -> `out`."""
    out = Path(out)
    with atomic_path(out) as tmp:
        shutil.copyfile(Path(run) / "model.pt", tmp)
    return out


def machine() -> dict:
    """The machine a checkpoint was shipped on: cpu (model name), cores, torch version and
    threads, python, platform."""
    cpu = "unknown"
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {"cpu": cpu, "cores": os.cpu_count(), "torch": torch.__version__,
            "torch_threads": torch.get_num_threads(), "python": platform.python_version(),
            "platform": platform.platform()}


def training_command(config: str | Path, init_configs: Iterable[str | Path] = (),
                     first_command: str | None = None) -> str:
    """The command line that made a checkpoint: `first_command` (a first stage that is not
    `afmap train`), then `afmap train --config C` for each of `init_configs` (first run
    first) and `config`, joined with ` && `."""
    return " && ".join([*([first_command] if first_command else []),
                        *(f".venv/bin/afmap train --config {c}" for c in [*init_configs, config])])


def provenance_paths(out: str | Path) -> tuple[Path, Path]:
    """(<stem>.provenance.json, <stem>.provenance.md) beside the checkpoint `out`."""
    base = Path(out).with_suffix("")
    return (base.with_name(base.name + ".provenance.json"),
            base.with_name(base.name + ".provenance.md"))


def provenance_record(out: str | Path, cfg: TrainConfig, model, summary: Mapping[str, Any],
                      command: str, heldout_seeds: Sequence[int], bench: BenchResult,
                      real: Mapping[str, dict]) -> dict:
    """The provenance of the shipped checkpoint `out` (its .provenance.json): its sha256 and
    size in bytes, `command`, the training and model configs, the parameter count, the
    train/validation/held-out seeds, steps, batch size, wall time (s) and s/step (per stage),
    where it was initialised from, the machine, the last validation (summary["validation"]:
    {branch: metrics}), `real` ({drive: score_real's figures and "table"}) and the held-out
    benchmark `bench` (its as_dict()). model: the AFNet loaded from `out`; summary: the
    run's finished_summary."""
    out = Path(out)
    syn = cfg.data.synthetic
    return {
        "checkpoint": str(out), "sha256": file_sha256(out), "bytes": out.stat().st_size,
        "command": command,
        "train_config": cfg.model_dump(mode="json"),
        "model_config": model.config.model_dump(mode="json"),
        "parameters": sum(p.numel() for p in model.parameters()),
        "train_seeds": syn.train_seeds if syn else [],
        "validation_seeds": syn.val_seeds if syn else [],
        "heldout_seeds": list(heldout_seeds),
        "steps": summary["steps"], "batch_size": cfg.optim.batch_size,
        "wall_time_s": summary["wall_time_s"], "seconds_per_step": summary["seconds_per_step"],
        "resumed_from_step": summary["resumed_from_step"],
        "init_from": summary.get("init_from"),
        "total_wall_time_s": summary.get("total_training_s") or (
            summary["wall_time_s"] + ((summary.get("init_from") or {}).get("wall_time_s") or 0.0)),
        "real_heldout": dict(real),
        "stage_steps": summary.get("stage_steps", {"joint": summary["steps"]}),
        "seconds_per_step_by_stage": summary.get("seconds_per_step_by_stage", {}),
        "code_version": summary["code_version"], "machine": machine(),
        "validation": summary["validation"],
        "heldout_noise_bench": bench.as_dict(),
    }


def provenance_markdown(prov: Mapping[str, Any], cfg: TrainConfig, model, bench: BenchResult,
                        metrics_rows: Sequence[str]) -> str:
    """The .provenance.md of `prov` (provenance_record): a summary of the training, the last
    validation's AbsRel/RMSE (m)/a1 per branch, the held-out benchmark's AbsRel per setting
    and R-Rel, the held-back real frames' tables, and `metrics_rows` (the run's metrics.csv
    lines) verbatim. Ends with a newline."""
    name = Path(prov["checkpoint"]).name
    heldout = list(prov["heldout_seeds"])
    init = prov["init_from"]
    stages = prov["stage_steps"]
    o = bench.overall
    lines = [
        f"# Provenance of `{name}`", "",
        f"- sha256 `{prov['sha256']}`, {prov['bytes'] / 1e6:.1f} MB, {prov['parameters']:,} parameters",
        f"- trained with `{prov['command']}` (code `{prov['code_version']}`)",
        f"- {prov['steps']} steps of batch {prov['batch_size']}, "
        f"{prov['wall_time_s'] / 60:.1f} min wall time over the run's processes "
        f"({prov['seconds_per_step']:.2f} s/step; resumed from step {prov['resumed_from_step']})",
        *([f"- started from `{init['path']}` (sha256 `{init['sha256'][:8]}…`, "
           f"{init['steps']} steps in {init['wall_time_s'] / 60:.1f} min, "
           f"{init['wall_time_s'] / init['steps']:.2f} s/step with its validations, "
           f"fusion {init['fusion']}"
           + (", not kept" if not init['fusion_loaded'] else "") + "): "
           f"total training time {prov['total_wall_time_s'] / 60:.1f} min"]
          if init else []),
        *([f"- two stages: {stages['branches']} steps of the branches (fusion left out), "
           f"then {stages['fusion']} steps of the fusion module alone on the frozen branches "
           f"({prov['seconds_per_step_by_stage'].get('1', float('nan')):.2f} and "
           f"{prov['seconds_per_step_by_stage'].get('2', float('nan')):.2f} s/step)"]
          if "fusion" in stages and not init else []),
        *([f"- {stages['fusion']} steps of the fusion module alone on the frozen branches "
           f"of that checkpoint"] if init and "fusion" in stages else []),
        *(["- real drives: " + "; ".join(
            f"{d.path} frames {d.train_frames[0]}-{d.train_frames[1] - 1} trained on (x{d.repeat}, {d.poses} "
            "poses), " + (f"frames {d.val_frames[0]}-{d.val_frames[1] - 1} held back" if d.val_frames else
                          "none held back") for d in cfg.data.real)] if cfg.data.real else []),
        f"- fusion: {model.config.fusion}",
        f"- machine: {prov['machine']['cpu']}, {prov['machine']['cores']} cores, torch "
        f"{prov['machine']['torch']}",
        f"- training worlds: seeds {prov['train_seeds'][0]}..{prov['train_seeds'][-1]} "
        f"(cameras 2 and 3); validation: {prov['validation_seeds']}; held out: {heldout}",
        f"- generator world of training and validation: "
        f"{cfg.data.synthetic.world.model_dump(exclude_defaults=True) if cfg.data.synthetic else {}} "
        "(the held-out sequences use the default drive, with its stop)",
        f"- pose noise: prob. {cfg.augment.pose_noise_prob}, delta up to {cfg.augment.pose_noise_max_delta}, "
        f"ID prob. {cfg.augment.identity_prob}, from step {cfg.augment.pose_noise_from_step}",
        "- source frames: " + (f"the nearest on each side at least {model.sources.min_baseline} m "
                                "from the reference (sources.min_baseline), in training and in use"
                                if model.sources.min_baseline > 0 else "the adjacent frames"),
        "", "## Validation at the last step (ground-truth poses, AFNet protocol)", "",
        "| depth | AbsRel | RMSE | a1 |", "|---|---|---|---|",
    ]
    for b, m in prov["validation"].items():
        lines.append(f"| {b} | {m['abs_rel']:.4f} | {m['rmse']:.3f} | {m['a1']:.3f} |")
    lines += ["", f"## Held-out seeds {heldout}: pose-noise benchmark (AbsRel)", "",
              "| depth | " + " | ".join(bench.settings) + " | R-Rel |",
              "|---|" + "---|" * (len(bench.settings) + 1)]
    for b in BRANCHES:
        lines.append(f"| {b} | " + " | ".join(f"{o[s][b]['abs_rel']:.4f}" for s in bench.settings)
                     + f" | {bench.r_rel(b):.4f} |")
    for path, r in prov["real_heldout"].items():
        first, stop = r["frames"]
        lines += ["", f"## Held-back real frames {first}-{stop - 1} of {path} ({r['poses']} poses, "
                      f"KITTI protocol: {r['protocol']})", "", r["table"]]
    lines += ["", "Training curves: `metrics.csv` rows of the run:", "", "```", *metrics_rows, "```"]
    return "\n".join(lines) + "\n"
