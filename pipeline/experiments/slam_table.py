"""The paper's SLAM-pose table: depth error per sequence under each pose source.

Every (sequence, pose source) pair is one mapping run (pipeline.mapping.mapping_run)
in `<out>/runs/<sequence>_<source>/`; the table reads the runs' metrics.json,
so its numbers are the runs' numbers. A source that fails on a sequence
(missing sensor, lost track beyond recovery, bad file) is in the table as
failed, with its reason, not as a number.
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

from afmap_core.device import resolve_device
from afmap_core.errors import AfmapError
from afnet.checkpoint import load_depth_model
from configs.run import RunConfig
from pipeline.mapping.batch import plan_runs, run_batch
from pipeline.mapping.mapping_run import MappingRun
from pipeline.mapping.run_outputs import METRICS, safe_name, sequence_names


@dataclass
class Cell:
    """One (sequence, source): the run's metrics, or why it failed."""

    run_dir: Path
    metrics: dict | None = None
    error: str | None = None

    def abs_rel(self, branch: str) -> float | None:
        if not self.metrics:
            return None
        m = self.metrics["depth"][branch]
        return m["abs_rel"] if m["frames"] else None

    @property
    def pose_correction_share(self) -> float | None:
        """AFNet-Pose: the share of the run's sources that took the module's pose (None
        without the module or when it was switched off)."""
        pc = (self.metrics or {}).get("pose_correction")
        return pc["predicted_share"] if pc else None

    @property
    def ate(self) -> float | None:
        if not self.metrics:
            return None
        if self.metrics.get("trajectory"):
            return self.metrics["trajectory"]["ate"]["rmse"]
        return 0.0 if self.metrics["pose_source"] == "gt" else None


@dataclass
class SlamTable:
    sequences: list[str]
    sources: list[str]
    cells: dict = field(default_factory=dict)  # (sequence, source) -> Cell
    batch: list | None = None  # on Ray: pipeline.mapping.batch.RunOutcome per run


def run_slam_table(sequences: list[tuple[str, object]], sources: list[str], out: Path,
                   base: RunConfig, progress: bool = True, ray=None) -> SlamTable:
    """sequences: (label, KittiSequence) pairs; base: the run config (poses replaced).

    ray: pipeline.mapping.ray_workers.RayOptions to run the runs as Ray tasks (a sequence may then be
    (label, the error that opening it raised): its runs fail, the others go on)."""

    table = SlamTable([label for label, _ in sequences], list(sources))
    if ray is not None:
        return _run_on_ray(table, sequences, out, base, progress, ray)
    names = sequence_names([label for label, _ in sequences])
    model = _shared_model(base)
    for label, seq in sequences:
        for source in sources:
            run_dir = out / "runs" / f"{names[label]}_{safe_name(source)}"
            cell = Cell(run_dir)
            cfg = base.model_copy(update={"poses": source})
            try:
                MappingRun(cfg, seq, run_dir, model=model, progress=progress).run()
                cell.metrics = json.loads((run_dir / METRICS).read_text())
            except AfmapError as exc:
                cell.error = str(exc)
            except (RuntimeError, ValueError) as exc:  # a source that broke down
                cell.error = f"{type(exc).__name__}: {exc}"
            table.cells[(label, source)] = cell
            if progress:
                state = "failed" if cell.error else f"AbsRel {cell.abs_rel('fuse')}"
                print(f"{label} / {source}: {state}", flush=True)
    return table


def _shared_model(base: RunConfig):
    """The depth network every run of the table uses (the same config but the poses), loaded
    once; None when the runs load none, or when it does not load: then each run fails on it
    with its own message, as without the sharing."""
    if base.depth.source != "network":
        return None
    try:
        return load_depth_model(base.depth, resolve_device(base.depth.device))
    except AfmapError:
        return None


def _run_on_ray(table: SlamTable, sequences, out: Path, base: RunConfig, progress: bool,
                options) -> SlamTable:
    """The same runs and cells as the loop above, each run a Ray task (pipeline.mapping.batch)."""

    specs = plan_runs(sequences, table.sources, out, base)
    table.batch = run_batch(specs, options, progress=progress)
    for spec, outcome in zip(specs, table.batch):
        cell = Cell(Path(out) / "runs" / Path(spec.run_dir).name, error=outcome.error)
        if not cell.error:
            cell.metrics = json.loads((cell.run_dir / METRICS).read_text())
        table.cells[(spec.label, spec.source)] = cell
    return table
