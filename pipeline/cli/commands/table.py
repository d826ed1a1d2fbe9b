"""`afmap table`: the paper's SLAM-pose depth table over sequences and pose sources."""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from pipeline.cli.commands.run import (add_pose_options, config_with_pose_options, parse_settings,
                                       split_pose_settings)
from pipeline.data.sequence_spec import open_sequence
from pipeline.mapping.batch import add_ray_arguments, open_sequences, ray_options
from pipeline.reports.batch import write_batch_summary


def register(sub) -> None:
    p = sub.add_parser(
        "table", help="the paper's SLAM-pose depth table over sequences",
        description="Map every sequence with every pose source (one afmap run each, in "
                    "OUT/runs/), then tabulate AbsRel of fused, single-view and multi-view depth "
                    "per sequence and source with each source's ATE. Writes OUT/report.md, "
                    "slam_table.{csv,json} and a top view of the trajectories per sequence.")
    p.add_argument("--sequences", nargs="+", required=True,
                   help="sequence folders or synth:SEED[:FRAMES[:WxH]] specs")
    p.add_argument("--poses", nargs="+", default=["gt", "orb-stereo", "orb-mono", "kiss-icp"],
                   help="pose sources (default: gt orb-stereo orb-mono kiss-icp; also file:PATH)")
    p.add_argument("--out", required=True, help="report folder")
    p.add_argument("--config", default=None, help="run config YAML for every run")
    p.add_argument("--checkpoint", default=None, help="AFNet checkpoint (default: shipped)")
    p.add_argument("--camera", type=int, default=None, help="camera fed to the network")
    p.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE",
                   help="any run config value for every run, e.g. tsdf.voxel_size=0.05, or a "
                        "pose-source option: poses.deskew=true poses.orb-mono.camera=2")
    add_pose_options(p)
    p.add_argument("--record", action="store_true", help="also write each run's rerun recording")
    p.add_argument("--quiet", action="store_true")

    add_ray_arguments(p)  # --ray / --address: one Ray task per run (pipeline/mapping/batch.py)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from pipeline.experiments.slam_table import run_slam_table
    from pipeline.reports.slam_table import write_table_report

    over, pose_items = split_pose_settings(parse_settings(args.set))
    over["record.enabled"] = args.record
    if args.checkpoint:
        over["depth.checkpoint"] = args.checkpoint
    if args.camera is not None:
        over["depth.camera"] = args.camera
    base = config_with_pose_options(args.config, over, pose_items, args.poses_config,
                                    sources=args.poses)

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
    return 0
