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
                short_help="the paper's SLAM-pose depth table over sequences")(command)


@common.with_options_of(common.table_options)
def command(**params):  # the options: pipeline.cli.common.table_options' (afmap batch's too)
    return options.later(run, params)


def run(args) -> int:
    return common.run_table(args)
