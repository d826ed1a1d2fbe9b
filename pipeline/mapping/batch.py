"""Many mapping runs on Ray: one Ray task per (sequence, pose source) run.

    plan_runs()      the runs of a batch: one RunSpec per (sequence, source), its folder
                     OUT/runs/<sequence>_<source>/ (the same layout as `afmap table`)
    run_batch()      runs them: finished runs are skipped, the others are Ray tasks;
                     one progress bar over runs (and the frames they have written)
    write_batch_summary()   OUT/batch.json and OUT/batch.md: each run's state, the
                     reason of a failure, and where its time went

Every task is an ordinary resumable `MappingRun` writing its own folder, so a
batch that is stopped, or loses a worker, is rerun with the same command and
redoes only the runs whose manifest is not complete (a killed run resumes from
its last finished frame). A run that fails is reported with its reason and the
others go on. The table is read from the runs' metrics.json files, as on the
sequential path, so the numbers are the same.

The engine is an in-process local Ray by default, or an existing cluster with
`address` (or RAY_ADDRESS). What travels to a worker is a RunSpec (the config,
paths, a few kB); the code must be installed on every node, and the sequences,
the checkpoint and OUT must be on storage that every node sees under the same
path (docs/ray.md).

The depth model is loaded once per worker process (ray_workers.worker_model: a
worker keeps the models it loaded, by checkpoint file, format, fusion and device)
and the same eval-mode model goes to every later run it executes
(`MappingRun(..., model=...)`). How Ray is reached is ray_workers' too.
Whether a run is finished is read from its folder and its identity
(run_identity), without building the run.

The stages (mapping_run, the depth estimator: torch, open3d, rerun) are imported inside the
functions that use them: `afmap table --help` imports this module for its Ray options,
and a worker times their import (the "imports" part of a run's time).
"""
from __future__ import annotations

import json
import os
import resource
import socket
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from afmap_core.atomic import write_json
from afmap_core.errors import AfmapError
from configs.run import RunConfig
from pipeline.data.sequence_spec import open_sequence
from pipeline.mapping.run_identity import run_identity
from pipeline.mapping.ray_workers import RayOptions, ray_session, worker_model
from pipeline.mapping.run_outputs import RunFolder, run_key, safe_name, sequence_names

#: The stages of a run's time, in the order the summary shows them.
TIME_PARTS = ("queue", "imports", "model_load", "poses", "depth", "evaluation", "fusion", "recording",
              "export", "other")


class BatchOutcomes(list):
    """RunOutcome per spec, in spec order, with how Ray was reached."""

    ray_start_s: float = 0.0   # ray.init (0 when Ray was already up or nothing ran)
    ray_where: str = "local"


@dataclass
class RunSpec:
    """One mapping run of a batch; what is shipped to the worker that runs it."""

    label: str
    source: str
    run_dir: str                    # absolute
    config: dict                    # RunConfig as JSON, poses set to `source`
    sequence: str | None = None     # absolute sequence folder; None when it failed to open
    error: str | None = None        # why the run cannot start (its sequence failed)

    @property
    def name(self) -> str:
        return Path(self.run_dir).name


@dataclass
class RunOutcome:
    """What became of one run: done (ran now), skipped (complete before) or failed."""

    label: str
    source: str
    run_dir: str
    state: str
    error: str | None = None
    frames: int = 0
    resumed_frames: int = 0
    times_s: dict = field(default_factory=dict)   # TIME_PARTS -> seconds, plus "total"
    worker: dict = field(default_factory=dict)    # pid, host, model_cached


# ---------------------------------------------------------------------- plan
def plan_runs(sequences: list[tuple[str, object]], sources: list[str], out: Path,
              base: RunConfig) -> list[RunSpec]:
    """sequences: (label, KittiSequence or the error that opening it raised)."""

    specs = []
    names = sequence_names([label for label, _ in sequences])
    for label, seq in sequences:
        for source in sources:
            run_dir = (Path(out) / "runs" / f"{names[label]}_{safe_name(source)}").resolve()
            cfg = base.model_copy(update={"poses": source}).model_dump(mode="json")
            if isinstance(seq, Exception):
                specs.append(RunSpec(label, source, str(run_dir), cfg, error=str(seq)))
            else:
                specs.append(RunSpec(label, source, str(run_dir), cfg, str(Path(seq.path).resolve())))
    return specs


def open_sequences(specs: list[str], progress: bool = True) -> list[tuple[str, object]]:
    """(label, KittiSequence), or (label, the AfmapError) for one that cannot be opened,
    so that a missing sequence fails its own runs only."""

    out = []
    for s in specs:
        try:
            out.append((s, open_sequence(s, progress=progress)))
        except AfmapError as exc:
            out.append((s, exc))
    return out


def is_complete(spec: RunSpec) -> bool:
    """The run's folder holds a complete run of exactly this spec (same run key)."""
    manifest = RunFolder(spec.run_dir).manifest_path
    if spec.sequence is None or not manifest.is_file():
        return False
    try:
        have = json.loads(manifest.read_text())
        ident = run_identity(RunConfig.model_validate(spec.config),
                             open_sequence(spec.sequence, progress=False))
        return bool(have.get("complete")) and have.get("run_key") == run_key(ident)
    except (AfmapError, ValueError, OSError):
        return False  # the worker's run says what is wrong


# ---------------------------------------------------------------------- worker side
def _state_path(spec: RunSpec) -> Path:
    return Path(spec.run_dir).parent.parent / "batch" / f"{spec.name}.json"


def execute_run(spec: RunSpec, cwd: str, argv: list[str], submitted: float,
                gpus: float = 0.0) -> dict:
    """The body of a Ray task (also callable in-process): one resumable mapping run.

    Returns a small dict (state, error, timings, worker); the metrics stay in the
    run's folder. An AfmapError (bad input) or a pose source that broke down is a
    failed run with its reason, never an exception out of the task.
    """
    started = time.time()
    t0 = time.perf_counter()
    # A fresh worker process pays these once (torch, open3d); later tasks find them loaded.
    import torch  # noqa: F401

    from afmap_core.device import resolve_device
    from afnet.checkpoint import load_depth_model
    import afnet.sequence  # noqa: F401  (the depth estimator)
    import pipeline.mapping.tsdf  # noqa: F401  (open3d)
    from pipeline.mapping.mapping_run import MappingRun

    imports_s = time.perf_counter() - t0
    if os.path.isdir(cwd):  # relative paths in the config mean what they meant to the driver
        os.chdir(cwd)
    if gpus == 0 and "CUDA_VISIBLE_DEVICES" not in os.environ:
        os.environ["CUDA_VISIBLE_DEVICES"] = ""  # a run without a GPU reserved uses none
    worker = {"pid": os.getpid(), "host": socket.gethostname()}
    write_json(_state_path(spec), {"run": spec.name, "state": "running", "since": started,
                                   **worker})
    note: dict = {}
    result = {"state": "done", "error": None, "frames": 0, "resumed_frames": 0}
    saved_argv = sys.argv
    sys.argv = list(argv)  # the run's manifest records the command that asked for it
    t0 = time.perf_counter()
    try:
        cfg = RunConfig.model_validate(spec.config)
        seq = open_sequence(spec.sequence, progress=False)
        model = None
        if cfg.depth.source == "network":  # the worker's kept model: loaded once a process
            model = worker_model(cfg.depth, resolve_device(cfg.depth.device), note,
                                 load_depth_model)
        run = MappingRun(cfg, seq, spec.run_dir, model=model, progress=False)
        summary = run.run()
        result.update(frames=summary.frames, resumed_frames=summary.resumed_frames,
                      stage_s=dict(summary.timings))
    except AfmapError as exc:
        result.update(state="failed", error=str(exc))
    except (RuntimeError, ValueError) as exc:  # a source that broke down, as in slam_table
        result.update(state="failed", error=f"{type(exc).__name__}: {exc}")
    finally:
        sys.argv = saved_argv
    wall = time.perf_counter() - t0
    stages = result.pop("stage_s", {})
    times = {"queue": max(0.0, started - submitted), "imports": imports_s,
             "model_load": note.get("model_load_s", 0.0)}
    for part in TIME_PARTS[3:-1]:
        times[part] = stages.get(part, 0.0)
    times["other"] = max(0.0, wall - sum(v for k, v in times.items()
                                         if k not in ("queue", "imports")))
    times["total"] = times["queue"] + imports_s + wall
    worker["model_cached"] = note.get("model_cached")
    worker["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    result.update(times_s=times, worker=worker)
    write_json(_state_path(spec), {"run": spec.name, "state": result["state"], "since": started,
                                   "ended": time.time(), "error": result["error"], **worker})
    return result


# ---------------------------------------------------------------------- driver side
def _frames_written(spec: RunSpec) -> int:
    conf = Path(spec.run_dir) / "confidence"
    # NNNNNN.npz is a finished frame; a dot-file beside it is one being written
    return sum(1 for _ in conf.glob("[0-9]*.npz")) if conf.is_dir() else 0


def run_batch(specs: list[RunSpec], options: RayOptions, progress: bool = True
              ) -> BatchOutcomes:
    """Run every spec whose folder is not complete as a Ray task; outcomes in spec order."""
    from tqdm import tqdm

    outcomes: dict[int, RunOutcome] = {}
    result = BatchOutcomes()
    result.ray_where = options.address or os.environ.get("RAY_ADDRESS") or "local"
    todo = []
    for i, spec in enumerate(specs):
        if spec.error is not None:
            outcomes[i] = RunOutcome(spec.label, spec.source, spec.run_dir, "failed", spec.error)
        elif is_complete(spec):
            outcomes[i] = RunOutcome(spec.label, spec.source, spec.run_dir, "skipped")
        else:
            todo.append(i)
    bar = tqdm(total=len(specs), initial=len(outcomes), desc="runs", unit="run",
               disable=not progress, dynamic_ncols=True)
    if todo:
        with ray_session(options) as (ray, start_s):
            result.ray_start_s = start_s
            task = ray.remote(execute_run).options(
                num_cpus=options.cpus_per_run, num_gpus=options.gpus_per_run,
                max_retries=options.retries, retry_exceptions=False, name="afmap-run")
            cwd, argv = os.getcwd(), list(sys.argv)
            pending = {task.remote(specs[i], cwd, argv, time.time(), options.gpus_per_run): i
                       for i in todo}
            while pending:
                ready, _ = ray.wait(list(pending), num_returns=1, timeout=1.0)
                for ref in ready:
                    i = pending.pop(ref)
                    outcomes[i] = _outcome(ray, ref, specs[i])
                    bar.update(1)
                    if progress:
                        o = outcomes[i]
                        bar.write(f"{o.label} / {o.source}: {o.state}"
                                  + (f": {o.error}" if o.error else ""))
                if progress:
                    done = sum(_frames_written(specs[i]) for i in todo)
                    bar.set_postfix(frames=done, running=len(pending))
    bar.close()
    result.extend(outcomes[i] for i in range(len(specs)))
    return result


def _outcome(ray, ref, spec: RunSpec) -> RunOutcome:
    try:
        r = ray.get(ref)
    except ray.exceptions.RayError as exc:
        # The worker process or its node died (after the retries): the folder keeps
        # the frames it finished, and the next batch resumes it.
        lines = [ln for ln in str(exc).splitlines() if ln.strip()]
        why = type(exc).__name__ + (f": {lines[0]}" if lines else "")
        return RunOutcome(spec.label, spec.source, spec.run_dir, "failed",
                          f"the worker running it was lost ({why[:300]}); rerun the same "
                          "command to resume it")
    return RunOutcome(spec.label, spec.source, spec.run_dir, r["state"], r["error"],
                      r["frames"], r["resumed_frames"], r["times_s"], r["worker"])
