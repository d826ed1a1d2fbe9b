"""`afmap table`: the paper's SLAM-pose depth table over sequences and pose sources."""
from __future__ import annotations

import typer

from pipeline.cli import common, options
from pipeline.cli.options import POSE_OPTIONS_HELP

HELP = ("Map every sequence with every pose source (one afmap run each, in OUT/runs/), then "
        "tabulate AbsRel of fused, single-view and multi-view depth per sequence and source "
        "with each source's ATE. Writes OUT/report.md, slam_table.{csv,json} and a top view of "
        "the trajectories per sequence. The config is the run config of every run "
        "(--print-config prints it).")


def register(app: typer.Typer) -> None:
    app.command("table", help=HELP, epilog=POSE_OPTIONS_HELP,
                short_help="the paper's SLAM-pose depth table over sequences")(options.deferred(command))


#: The command: pipeline.cli.common.run_table, whose typed options afmap batch shares.
command = common.run_table
