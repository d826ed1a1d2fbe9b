"""`afmap batch`: many mapping runs on Ray, gathered into the SLAM-pose table.

The same runs, folders and report as `afmap table --ray` (its options are the
table's), plus OUT/batch.md and batch.json: each run's state, the reason of a
failure and where its time went. Exit status 1 when a run failed.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

from pipeline.cli.commands import table


def register(sub) -> None:
    # The table's own parser as the parent, so both commands take the same options
    # (pose-source options included) and cannot drift apart.
    holder = argparse.ArgumentParser(add_help=False).add_subparsers()
    table.register(holder)
    parent = holder.choices["table"]
    p = sub.add_parser(
        "batch", parents=[parent], conflict_handler="resolve", add_help=True,
        help="many mapping runs on Ray (a local Ray, or a cluster with --address)",
        description="Map every sequence with every pose source, one Ray task per (sequence, "
                    "pose source) run, on a local Ray in this process or on the cluster of "
                    "--address / RAY_ADDRESS. Each run is an ordinary resumable afmap run in "
                    "OUT/runs/<sequence>_<source>/: run the same command again after a stop or "
                    "a lost worker and only the unfinished runs are redone. Writes the SLAM-pose "
                    "table (OUT/report.md, slam_table.{csv,json}, trajectory plots) and "
                    "OUT/batch.{md,json}: each run's state, why it failed, where its time went. "
                    "See docs/ray.md for clusters, GPUs and shared storage.")
    for action in p._actions:
        if action.dest == "ray":  # always on here
            action.help = argparse.SUPPRESS
    p.set_defaults(func=run, ray=True)


def run(args: argparse.Namespace) -> int:
    args.ray = True
    table.run(args)
    out = Path(args.out)
    print((out / "batch.md").read_text())
    runs = json.loads((out / "batch.json").read_text())["runs"]
    return 1 if any(r["state"] == "failed" for r in runs) else 0
