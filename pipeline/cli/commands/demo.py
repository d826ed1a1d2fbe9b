"""`afmap demo`: the embedded default end to end.

Generates a synthetic KITTI-layout sequence (a seed never used in training),
maps it with the shipped checkpoint and stereo visual odometry poses, and
prints where the map, the recording and the report are.
"""
from __future__ import annotations

import argparse
from pathlib import Path

from configs.run import RunConfig
from configs.synth import SynthConfig
from pipeline.cli.commands.run import print_summary
from pipeline.data.synth import generate_sequence
from pipeline.reports.demo import write_demo_report

DEMO_SEED = 4242


def register(sub) -> None:
    p = sub.add_parser(
        "demo", help="generate a synthetic sequence and map it end to end",
        description="Generate a synthetic sequence (seed %d, held out from training) under "
                    "OUT/data, then run the whole pipeline on it: ORB stereo poses, AFNet depth "
                    "with the shipped checkpoint, TSDF map, rerun recording, metrics. Running it "
                    "again reuses what is already done." % DEMO_SEED)
    p.add_argument("--out", default="runs/demo", help="output folder (default runs/demo)")
    p.add_argument("--frames", type=int, default=60, help="frames to generate (default 60)")
    p.add_argument("--poses", default="orb-stereo", help="pose source (default orb-stereo)")
    p.add_argument("--seed", type=int, default=DEMO_SEED, help="synthetic world seed")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from pipeline.mapping.mapping_run import MappingRun

    out = Path(args.out)
    progress = not args.quiet
    synth = SynthConfig(seed=args.seed, frames=args.frames)
    print(f"[1/2] synthetic sequence: seed {args.seed}, {args.frames} frames, "
          f"{synth.width}x{synth.height}, cameras 0-3 + LiDAR")
    seq = generate_sequence(synth, out / "data", "00", progress=progress)
    print(f"[2/2] mapping {seq.path} with {args.poses} poses")
    cfg = RunConfig(poses=args.poses)
    summary = MappingRun(cfg, seq, out / "run", progress=progress).run()
    print_summary(summary)
    report = out / "run" / "report.md"
    write_demo_report(report, summary)
    from pipeline.reports.report_html import write_report_html
    print(f"report   {write_report_html(report)}")
    print(f"report   {report}")
    print(f"view the recording with: .venv/bin/rerun {summary.paths.get('recording')}")
    return 0
