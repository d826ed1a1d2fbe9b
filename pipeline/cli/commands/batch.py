"""`afmap batch`: many mapping runs on Ray, gathered into the SLAM-pose table.

The same runs, folders and report as `afmap table --ray` (its options are the
table's), plus OUT/batch.md and batch.json: each run's state, the reason of a
failure and where its time went. Exit status 1 when a run failed.
"""
from __future__ import annotations

import json
from pathlib import Path

import typer

from pipeline.cli import common, options

HELP = ("Map every sequence with every pose source, one Ray task per (sequence, pose source) "
        "run, on a local Ray in this process or on the cluster of --address / RAY_ADDRESS. Each "
        "run is an ordinary resumable afmap run in OUT/runs/<sequence>_<source>/: run the same "
        "command again after a stop or a lost worker and only the unfinished runs are redone. "
        "Writes the SLAM-pose table (OUT/report.md, slam_table.{csv,json}, trajectory plots) "
        "and OUT/batch.{md,json}: each run's state, why it failed, where its time went. See "
        "docs/ray.md for clusters, GPUs and shared storage. The config is the run config of "
        "every run, as in afmap table.")


def register(app: typer.Typer) -> None:
    app.command("batch", help=HELP, epilog=options.POSE_OPTIONS_HELP,
                short_help="many mapping runs on Ray (local, or a cluster with "
                           "--address)")(options.deferred(command))


# The table's own typed options, less --ray (always on here), so both commands take the
# same options and cannot drift apart.
@common.with_options_of(common.run_table, drop=("ray",))
def command(**params) -> int:
    code = common.run_table(**params, ray=True)
    if params["print_config"]:
        return code
    out = Path(params["out"])
    print((out / "batch.md").read_text())
    runs = json.loads((out / "batch.json").read_text())["runs"]
    return 1 if any(r["state"] == "failed" for r in runs) else 0
