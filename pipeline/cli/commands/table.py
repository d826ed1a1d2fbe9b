"""`afmap table`: the paper's SLAM-pose depth table over sequences and pose sources."""
from __future__ import annotations

import sys
import time
from pathlib import Path
from typing import Annotated

import typer

from pipeline.cli import options
from pipeline.cli.commands.run import config_with_pose_options, split_pose_settings
from pipeline.cli.options import POSE_OPTIONS_HELP, parse_settings
from pipeline.data.sequence_spec import open_sequence
from pipeline.mapping.batch import open_sequences, ray_options
from pipeline.reports.batch import write_batch_summary

HELP = ("Map every sequence with every pose source (one afmap run each, in OUT/runs/), then "
        "tabulate AbsRel of fused, single-view and multi-view depth per sequence and source "
        "with each source's ATE. Writes OUT/report.md, slam_table.{csv,json} and a top view of "
        "the trajectories per sequence. The config is the run config of every run "
        "(--print-config prints it).")

DEFAULT_SOURCES = ["gt", "orb-stereo", "orb-mono", "kiss-icp"]
Out = options.out("report folder")
Record = Annotated[bool, typer.Option("--record", help="also write each run's rerun recording")]


def register(app: typer.Typer) -> None:
    app.command("table", help=HELP, epilog=POSE_OPTIONS_HELP,
                short_help="the paper's SLAM-pose depth table over sequences")(command)


def command(sequences: options.SequenceList, out: Out,
            poses: options.PoseList = DEFAULT_SOURCES, config: options.Config = None,  # noqa: B006
            checkpoint: options.Checkpoint = None, camera: options.Camera = None,
            settings: options.Settings = [], poses_config: options.PosesConfig = None,  # noqa: B006
            record: Record = False, print_config: options.PrintConfig = False,
            quiet: options.Quiet = False, ray: options.Ray = False,
            address: options.Address = None, cpus_per_run: options.CpusPerRun = 1.0,
            gpus_per_run: options.GpusPerRun = 0.0, workers: options.Workers = None,
            retries: options.Retries = 1):
    return options.later(run, locals())


def base_config(args):
    """The run config of every run of the table."""
    over, pose_items = split_pose_settings(parse_settings(args.settings))
    over["record.enabled"] = args.record
    if args.checkpoint:
        over["depth.checkpoint"] = args.checkpoint
    if args.camera is not None:
        over["depth.camera"] = args.camera
    return config_with_pose_options(args.config, over, pose_items, args.poses_config,
                                    sources=args.poses)


def run(args) -> int:
    base = base_config(args)
    if args.print_config:
        return options.print_config(base)
    from pipeline.experiments.slam_table import run_slam_table
    from pipeline.reports.slam_table import write_table_report

    ray = ray_options(args)
    if ray is None:
        seqs = [(s, open_sequence(s, progress=not args.quiet)) for s in args.sequences]
    else:  # on Ray a sequence that cannot be opened fails its own runs only
        seqs = open_sequences(args.sequences, progress=not args.quiet)
    out = Path(args.out)
    t0 = time.perf_counter()
    table = run_slam_table(seqs, args.poses, out, base, progress=not args.quiet, ray=ray)
    if table.batch is not None:
        write_batch_summary(out, table.batch, ray, time.perf_counter() - t0, sys.argv)
    report = write_table_report(out, table, seqs, base, sys.argv)
    print(report.read_text())
    failed = [(label, source) for (label, source), cell in table.cells.items() if cell.error]
    if failed:  # the table is written, but it is not whole: say so and exit 1 (as afmap batch)
        print(f"{len(failed)} of {len(table.cells)} runs failed: "
              + ", ".join(f"{label} / {source}" for label, source in failed)
              + f" (their reasons are in {report})", file=sys.stderr)
        return 1
    return 0
