"""Ship a finished training run as the project's checkpoint, with its provenance.

    .venv/bin/python scripts/ship_checkpoint.py --config configs/train_cpu_real.yaml \
        --init-config configs/train_cpu.yaml --out checkpoints/afnet_cpu.pt

Copies RUN/model.pt to OUT and writes OUT's provenance beside it
(`afnet_cpu.provenance.json` and `.md`): the exact training command, seeds,
steps, wall time and per-step time, the machine, the validation metrics of the
last validation, and the held-out evaluations: the pose-noise benchmark on seeds
never used in training and, for a run with real drives, the held-back real frames
under the standard KITTI protocol (scripts/score_real.py).
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))


def machine() -> dict:
    import torch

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


def main() -> None:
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
    args = ap.parse_args()

    from probe_common import heldout_sequences

    from afmap_core.atomic import atomic_path, write_json, write_text
    from afmap_core.provenance import file_sha256
    from afnet.checkpoint import load_checkpoint
    from configs.loading import load
    from configs.train import TrainConfig
    from configs.model import BRANCHES
    from pipeline.experiments.noise_bench import run_noise_bench
    from pipeline.experiments.real_frames import score_real, table

    run = Path(args.run or load(TrainConfig, args.config).out_dir)
    summary = json.loads((run / "summary.json").read_text())
    if not summary.get("finished"):
        sys.exit(f"{run}: the training run has not finished; resume it first")
    if summary.get("wall_time_s") is None or summary.get("total_training_s") is None:
        sys.exit(f"{run}/summary.json: the run's training time is unknown (it, or a run it was "
                 "built on, resumed from a checkpoint written before the trainer recorded its "
                 "wall time); the provenance cannot state it")
    out = Path(args.out)
    with atomic_path(out) as tmp:
        shutil.copyfile(run / "model.pt", tmp)
    model, extra = load_checkpoint(out)
    cfg = load(TrainConfig, args.config)
    seqs = heldout_sequences(model.config, args.heldout_seeds, args.heldout_frames)
    bench = run_noise_bench(model, seqs, 2, progress=True)
    rows = (run / "metrics.csv").read_text().splitlines()
    real = {}
    for drive in cfg.data.real:
        if drive.val_frames is not None:
            r = score_real(model, drive.path, *drive.val_frames, drive.poses, drive.camera)
            real[drive.path] = {k: v for k, v in r.items() if k not in ("depth", "gt", "images")}
            real[drive.path]["table"] = table(r)
    prov = {
        "checkpoint": str(out), "sha256": file_sha256(out), "bytes": out.stat().st_size,
        "command": " && ".join([*([args.first_command] if args.first_command else []),
                                *(f".venv/bin/afmap train --config {c}"
                                  for c in [*args.init_config, args.config])]),
        "train_config": cfg.model_dump(mode="json"),
        "model_config": model.config.model_dump(mode="json"),
        "parameters": sum(p.numel() for p in model.parameters()),
        "train_seeds": cfg.data.synthetic.train_seeds if cfg.data.synthetic else [],
        "validation_seeds": cfg.data.synthetic.val_seeds if cfg.data.synthetic else [],
        "heldout_seeds": args.heldout_seeds,
        "steps": summary["steps"], "batch_size": cfg.optim.batch_size,
        "wall_time_s": summary["wall_time_s"], "seconds_per_step": summary["seconds_per_step"],
        "resumed_from_step": summary["resumed_from_step"],
        "init_from": summary.get("init_from"),
        "total_wall_time_s": summary.get("total_training_s") or (
            summary["wall_time_s"] + ((summary.get("init_from") or {}).get("wall_time_s") or 0.0)),
        "real_heldout": real,
        "stage_steps": summary.get("stage_steps", {"joint": summary["steps"]}),
        "seconds_per_step_by_stage": summary.get("seconds_per_step_by_stage", {}),
        "code_version": summary["code_version"], "machine": machine(),
        "validation": summary["validation"],
        "heldout_noise_bench": bench.as_dict(),
    }
    base = out.with_suffix("")
    write_json(base.with_name(base.name + ".provenance.json"), prov)
    o = bench.overall
    lines = [
        f"# Provenance of `{out.name}`", "",
        f"- sha256 `{prov['sha256']}`, {prov['bytes'] / 1e6:.1f} MB, {prov['parameters']:,} parameters",
        f"- trained with `{prov['command']}` (code `{prov['code_version']}`)",
        f"- {prov['steps']} steps of batch {prov['batch_size']}, "
        f"{prov['wall_time_s'] / 60:.1f} min wall time over the run's processes "
        f"({prov['seconds_per_step']:.2f} s/step; resumed from step {prov['resumed_from_step']})",
        *([f"- started from `{prov['init_from']['path']}` (sha256 `{prov['init_from']['sha256'][:8]}…`, "
           f"{prov['init_from']['steps']} steps in {prov['init_from']['wall_time_s'] / 60:.1f} min, "
           f"{prov['init_from']['wall_time_s'] / prov['init_from']['steps']:.2f} s/step with its validations, "
           f"fusion {prov['init_from']['fusion']}"
           + (", not kept" if not prov['init_from']['fusion_loaded'] else "") + "): "
           f"total training time {prov['total_wall_time_s'] / 60:.1f} min"]
          if prov["init_from"] else []),
        *([f"- two stages: {prov['stage_steps']['branches']} steps of the branches (fusion left out), "
           f"then {prov['stage_steps']['fusion']} steps of the fusion module alone on the frozen branches "
           f"({prov['seconds_per_step_by_stage'].get('1', float('nan')):.2f} and "
           f"{prov['seconds_per_step_by_stage'].get('2', float('nan')):.2f} s/step)"]
          if "fusion" in prov["stage_steps"] and not prov["init_from"] else []),
        *([f"- {prov['stage_steps']['fusion']} steps of the fusion module alone on the frozen branches "
           f"of that checkpoint"] if prov["init_from"] and "fusion" in prov["stage_steps"] else []),
        *(["- real drives: " + "; ".join(
            f"{d.path} frames {d.train_frames[0]}-{d.train_frames[1] - 1} trained on (x{d.repeat}, {d.poses} "
            "poses), " + (f"frames {d.val_frames[0]}-{d.val_frames[1] - 1} held back" if d.val_frames else
                          "none held back") for d in cfg.data.real)] if cfg.data.real else []),
        f"- fusion: {model.config.fusion}",
        f"- machine: {prov['machine']['cpu']}, {prov['machine']['cores']} cores, torch "
        f"{prov['machine']['torch']}",
        f"- training worlds: seeds {prov['train_seeds'][0]}..{prov['train_seeds'][-1]} "
        f"(cameras 2 and 3); validation: {prov['validation_seeds']}; held out: {args.heldout_seeds}",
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
    for b, m in summary["validation"].items():
        lines.append(f"| {b} | {m['abs_rel']:.4f} | {m['rmse']:.3f} | {m['a1']:.3f} |")
    lines += ["", f"## Held-out seeds {args.heldout_seeds}: pose-noise benchmark (AbsRel)", "",
              "| depth | " + " | ".join(bench.settings) + " | R-Rel |",
              "|---|" + "---|" * (len(bench.settings) + 1)]
    for b in BRANCHES:
        lines.append(f"| {b} | " + " | ".join(f"{o[s][b]['abs_rel']:.4f}" for s in bench.settings)
                     + f" | {bench.r_rel(b):.4f} |")
    for path, r in real.items():
        first, stop = r["frames"]
        lines += ["", f"## Held-back real frames {first}-{stop - 1} of {path} ({r['poses']} poses, "
                      f"KITTI protocol: {r['protocol']})", "", r["table"]]
    lines += ["", "Training curves: `metrics.csv` rows of the run:", "", "```", *rows, "```"]
    write_text(base.with_name(base.name + ".provenance.md"), "\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
