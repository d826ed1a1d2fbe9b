"""OUT/batch.json and OUT/batch.md of a batch of mapping runs on Ray (pipeline.mapping.batch):
each run's state, the reason of a failure, and where its time went."""
from __future__ import annotations

from dataclasses import asdict
from pathlib import Path

from afmap_core.atomic import write_json, write_text
from pipeline.mapping.batch import TIME_PARTS, BatchOutcomes
from pipeline.mapping.ray_workers import RayOptions
from pipeline.reports.report_files import markdown_table


def write_batch_summary(out: Path, outcomes: BatchOutcomes, options: RayOptions,
                        wall_s: float, command: list[str]) -> Path:
    """OUT/batch.json (every outcome) and OUT/batch.md (state and time split per run)."""
    out = Path(out)
    start = getattr(outcomes, "ray_start_s", 0.0)
    where = getattr(outcomes, "ray_where", "local")
    write_json(out / "batch.json", {"command": list(command), "wall_s": wall_s,
                                    "ray_start_s": start, "ray": where,
                                    "options": asdict(options),
                                    "runs": [asdict(o) for o in outcomes]})
    header = ["run", "state", "frames (resumed)", "worker", "peak RSS MB"] + [f"{p} s" for p in TIME_PARTS] \
        + ["total s"]
    rows = []
    for o in outcomes:
        w = f"{o.worker.get('host', '')}:{o.worker.get('pid', '')}" if o.worker else ""
        if o.worker.get("model_cached"):
            w += " (model kept)"
        rows.append([f"{o.label} / {o.source}", o.state,
                     f"{o.frames} ({o.resumed_frames})" if o.state == "done" else "", w,
                     f"{o.worker['peak_rss_mb']:.0f}" if o.worker else ""]
                    + [f"{o.times_s[p]:.2f}" if o.times_s else "" for p in TIME_PARTS]
                    + [f"{o.times_s['total']:.2f}" if o.times_s else ""])
    failed = [f"- **{o.label} / {o.source}**: {o.error}" for o in outcomes if o.state == "failed"]
    counts = {s: sum(o.state == s for o in outcomes) for s in ("done", "skipped", "failed")}
    text = "\n\n".join([
        "# Batch of mapping runs", "",
        f"{len(outcomes)} runs in {wall_s:.1f} s: {counts['done']} ran, {counts['skipped']} "
        f"were complete before (skipped), {counts['failed']} failed. Ray: {where} "
        f"(started or joined in {start:.1f} s), {options.cpus_per_run:g} CPU and "
        f"{options.gpus_per_run:g} GPU per run.",
        "Where each run's time went (queue: from submission to its start on a worker, a new "
        "worker process's start included; imports: torch and open3d, paid once per worker "
        "process; model_load: 0 where the worker kept the model of an earlier run; other: "
        "opening the sequence, hashing checkpoint and code for the run's identity, writing "
        "depth files and the manifest). Peak RSS is the worker process's, so far.",
        markdown_table(header, rows),
        ("## Failed runs\n\n" + "\n".join(failed)) if failed else ""])
    write_text(out / "batch.md", text + "\n")
    return out / "batch.md"
