"""The checkpoint life cycle's runs, each scoring checkpoints on held-out synthetic worlds
with the pose-noise benchmark (ground-truth poses, AFNet protocol 1..60 m):

- `ship_checkpoint`: ship a finished training run as a checkpoint with its provenance
  (scripts/ship_checkpoint.py);
- `evaluate_candidate`: score a candidate against every bound the shipped checkpoint is
  tested on (scripts/evaluate_candidate.py);
- `compare_checkpoints`: checkpoints (and fusions) side by side on the selection worlds
  (scripts/compare_checkpoints.py).

What they read and write is `pipeline.training.shipping` (the run's summary, the atomic copy,
the provenance) and `pipeline.training.candidate_scoring` (the worlds, the bounds, the
tables); they live here because the benchmark and the real-frame scoring they run are
experiments, a layer above pipeline.training.
"""
from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterable, Sequence

import torch

from afmap_core.atomic import write_json, write_text
from afmap_core.provenance import file_sha256
from afnet.checkpoint import load_checkpoint, load_depth_model
from configs.loading import load
from configs.run import DepthStageConfig
from configs.train import TrainConfig
from pipeline.experiments.noise_bench import run_noise_bench
from pipeline.experiments.real_frames import DEFAULT_DRIVE, score_real, table
from pipeline.training.candidate_scoring import (
    DELTA, HELD_OUT_SEEDS, HELDOUT_CACHE, SELECTION_SEEDS, bounds, comparison_entry,
    comparison_markdown, comparison_record, heldout_sequences, noise_bench_figures,
    pure_matcher_reaction, real_frames_bound)
from pipeline.training.shipping import (
    copy_checkpoint, finished_summary, provenance_markdown, provenance_paths, provenance_record,
    training_command)

#: The held-back real frames of evaluate_candidate: raw drive frames [40, 56).
REAL_FRAMES = (40, 56)


@dataclass(frozen=True)
class ShippedCheckpoint:
    """A shipped checkpoint: its path, its provenance (the .provenance.json's content) and
    the .provenance.md's text, and the two files' paths."""

    path: Path
    provenance: dict
    markdown: str
    provenance_json: Path
    provenance_md: Path


@dataclass(frozen=True)
class Comparison:
    """compare_checkpoints' result: results[name] is a comparison_entry (AbsRel overall and
    per world), `markdown` the compare.md text; the files written under the output folder."""

    results: dict
    markdown: str
    json_path: Path
    md_path: Path


def ship_checkpoint(config: str | Path, out: str | Path = "checkpoints/afnet_cpu.pt", *,
                    run: str | Path | None = None, heldout_seeds: Sequence[int] = HELD_OUT_SEEDS,
                    heldout_frames: int = 40, init_configs: Iterable[str | Path] = (),
                    first_command: str | None = None, cache_dir: str | Path = HELDOUT_CACHE,
                    progress: bool = True) -> ShippedCheckpoint:
    """Copy RUN/model.pt (run: the training config's out_dir by default) to `out`
    atomically and write its provenance beside it: the training command (`first_command`,
    then `afmap train` for `init_configs` and `config`), seeds, steps, wall time, machine,
    the last validation, the pose-noise benchmark on the held-out worlds `heldout_seeds`
    (`heldout_frames` frames at the model's size) and, for each real drive of the config with
    val_frames, those frames under the KITTI protocol.

    Raises UnshippableRun (nothing written) for a run that has not finished or whose
    training time is unknown."""
    cfg = load(TrainConfig, config)
    run = Path(run or cfg.out_dir)
    summary = finished_summary(run)
    out = copy_checkpoint(run, out)
    model, _ = load_checkpoint(out)
    seqs = heldout_sequences(model.config, heldout_seeds, heldout_frames, cache_dir=cache_dir)
    bench = run_noise_bench(model, seqs, 2, progress=progress)
    rows = (run / "metrics.csv").read_text().splitlines()
    real = {}
    for drive in cfg.data.real:
        if drive.val_frames is not None:
            r = score_real(model, drive.path, *drive.val_frames, drive.poses, drive.camera)
            real[drive.path] = {k: v for k, v in r.items() if k not in ("depth", "gt", "images")}
            real[drive.path]["table"] = table(r)
    command = training_command(config, init_configs, first_command)
    prov = provenance_record(out, cfg, model, summary, command, heldout_seeds, bench, real)
    json_path, md_path = provenance_paths(out)
    write_json(json_path, prov)
    markdown = provenance_markdown(prov, cfg, model, bench, rows)
    write_text(md_path, markdown)
    return ShippedCheckpoint(out, prov, markdown, json_path, md_path)


def evaluate_candidate(checkpoint: str | Path, *, real: bool = True,
                       json_path: str | Path | None = None,
                       seeds: Sequence[int] = HELD_OUT_SEEDS, frames: int = 40,
                       real_drive: str | Path = DEFAULT_DRIVE,
                       cache_dir: str | Path = HELDOUT_CACHE,
                       echo: Callable[[str], None] = print) -> dict:
    """Score the checkpoint with the tests' data and protocol and echo each table as it is
    done -> every figure (written to `json_path` too, when given):

    {"checkpoint", "total_training_s" (s, None if unrecorded),
     "noise_bench": {setting: {branch: AbsRel}}, "r_rel": {branch: R-Rel},
     "bounds": [{"bound", "figures", "met"}] (candidate_scoring.bounds),
     "pure_matcher_delta_0.05": {branch: {"true", "scaled", "ratio"}},
     "real_40_56": score_real's figures (only with `real` and the drive present)}.

    The benchmark runs on the worlds `seeds` of `frames` frames (the tests': 4000/4001, 40)
    at the model's size; `real`: also the raw drive's frames 40-55 with kiss-icp poses at
    full resolution (KITTI protocol)."""
    model, extra = load_checkpoint(checkpoint)
    t0 = time.perf_counter()
    seqs = heldout_sequences(model.config, seeds, frames, cache_dir=cache_dir)
    res = run_noise_bench(model, seqs, 2, progress=False)
    figures = {"checkpoint": str(checkpoint),
               "total_training_s": (extra.get("train_summary") or {}).get("total_training_s"),
               **noise_bench_figures(res)}
    echo(f"{checkpoint}: held out {tuple(seeds)}, {time.perf_counter() - t0:.0f} s; "
         f"training {figures['total_training_s'] or float('nan'):.0f} s")
    echo("| setting | fused | single | multi |\n|---|---|---|---|")
    for s, v in figures["noise_bench"].items():
        echo(f"| {s} | {v['fuse']:.4f} | {v['single']:.4f} | {v['multi']:.4f} |")
    r = figures["r_rel"]
    echo(f"| R-Rel | {r['fuse']:.4f} | {r['single']:.4f} | {r['multi']:.4f} |\n")
    checks = bounds(res)
    echo("| bound | figures | met |\n|---|---|---|")
    for name, fig, ok in checks:
        echo(f"| {name} | {fig} | {'yes' if ok else 'no'} |")
    figures["bounds"] = [{"bound": n, "figures": f, "met": ok} for n, f, ok in checks]

    pm = pure_matcher_reaction(model, seqs)
    figures["pure_matcher_delta_0.05"] = pm
    echo(f"\nA pure matcher with these errors at delta {DELTA}: mean|c d / gt - 1|, c = 1 +- {DELTA}")
    echo("| branch | true poses | c x depth | ratio |\n|---|---|---|---|")
    for b, v in pm.items():
        echo(f"| {b} | {v['true']:.4f} | {v['scaled']:.4f} | {v['ratio']:.3f} |")

    if real:
        if Path(real_drive).is_dir():
            scored = score_real(model, real_drive, *REAL_FRAMES, "kiss-icp", 2, "kitti")
            echo("\nReal frames 40-55 (held back), kiss-icp poses, KITTI protocol:")
            echo(table(scored))
            figures["real_40_56"] = {k: v for k, v in scored.items() if k not in ("depth", "gt", "images")}
            ok = real_frames_bound(scored)
            echo(f"17: real fused AbsRel <= 0.15 and delta < 1.25 >= 0.80: {'yes' if ok else 'no'}")
        else:
            echo(f"\n(no real frames: {real_drive} is absent)")
    if json_path:
        Path(json_path).write_text(json.dumps(figures, indent=1, default=float))
    return figures


def compare_checkpoints(checkpoints: Sequence[str | Path], *,
                        seeds: Sequence[int] = SELECTION_SEEDS, frames: int = 40,
                        fusions: Sequence[str] = ("checkpoint",), out: str | Path = "runs/compare",
                        cache_dir: str | Path = HELDOUT_CACHE) -> Comparison:
    """Score each checkpoint (under each of `fusions`: "checkpoint", its own module; "rule";
    "none") on the selection worlds `seeds` of `frames` frames (cached as select<seed>) at
    setting "0", on the CPU, and write OUT/compare.json and OUT/compare.md. A result is named
    by its path, or "PATH [FUSION]" with more than one fusion."""
    seeds = list(seeds)
    results = {}
    for path, fusion in [(c, f) for c in checkpoints for f in fusions]:
        model = load_depth_model(DepthStageConfig(checkpoint=str(path), fusion=fusion), torch.device("cpu"))
        key = str(path) if len(fusions) == 1 else f"{path} [{fusion}]"
        seqs = heldout_sequences(model.config, seeds, frames, cache_prefix="select",
                                 cache_dir=cache_dir)
        bench = run_noise_bench(model, seqs, 2, settings=("0",), progress=False)
        results[key] = comparison_entry(file_sha256(path), model.config.fusion, bench, seeds)
    markdown = comparison_markdown(results, seeds, frames)
    out = Path(out)
    write_json(out / "compare.json", comparison_record(results, seeds, frames))
    write_text(out / "compare.md", markdown)
    return Comparison(results, markdown, out / "compare.json", out / "compare.md")
