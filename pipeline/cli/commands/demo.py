"""`afmap demo`: the embedded default end to end.

Generates a synthetic KITTI-layout sequence (a seed never used in training),
maps it with the shipped checkpoint and stereo visual odometry poses, and
prints where the map, the recording and the report are.
"""
from __future__ import annotations

import shlex
from pathlib import Path
from typing import Annotated, Optional

import typer

from configs.loading import parse_settings
from configs.synth import SynthConfig
from pipeline.cli import options
from pipeline.cli.common import config_with_pose_options, print_run_summary, split_pose_settings
from pipeline.data.synth import generate_sequence
from pipeline.reports.demo import write_demo_report

DEMO_SEED = 4242
DEMO_POSES = "orb-stereo"

HELP = ("Generate a synthetic sequence (seed %d, held out from training) under OUT/data, then "
        "run the whole pipeline on it: ORB stereo poses, AFNet depth with the shipped "
        "checkpoint, TSDF map, rerun recording, metrics. Running it again reuses what is "
        "already done. The config is the run config of the mapping run (default: poses "
        "%s, the rest as in afmap run)." % (DEMO_SEED, DEMO_POSES))

Out = options.out("output folder (OUT/data: the sequence, OUT/run: the run)")
Frames = Annotated[int, typer.Option("--frames", help="frames to generate")]
Seed = Annotated[int, typer.Option("--seed", help="synthetic world seed")]
Poses = Annotated[Optional[str], typer.Option(
    "--poses", metavar=options.POSE_SOURCE_METAVAR, parser=options.pose_source,
    help=f"pose source (default: the config's, else {DEMO_POSES})")]


def register(app: typer.Typer) -> None:
    app.command("demo", help=HELP,
                short_help="generate a synthetic sequence and map it end to "
                           "end")(options.deferred(command))


def effective_config(config: str | None, settings: list[str], poses: str | None):
    """The run config of the demo's mapping run: --poses, else the config's, else DEMO_POSES."""
    over, pose_items = split_pose_settings(parse_settings(settings))
    if poses:
        over["poses"] = poses
    elif config is None and "poses" not in over:
        over["poses"] = DEMO_POSES
    return config_with_pose_options(config, over, pose_items, None)


def view_hint(run_dir: Path) -> str:
    """How to open a run's recording, wherever afmap is installed (a virtualenv's, pipx's or
    the system's: `afmap` is on the PATH where it is installed)."""
    return f"view the recording with: afmap view {shlex.quote(str(run_dir))}  (--web for the browser)"


def command(out: Out = "runs/demo", frames: Frames = 60, poses: Poses = None,
            seed: Seed = DEMO_SEED, config: options.Config = None,
            settings: options.Settings = [],  # noqa: B006
            print_config: options.PrintConfig = False, quiet: options.Quiet = False) -> int:
    cfg = effective_config(config, settings, poses)
    if print_config:
        return options.print_config(cfg)
    from pipeline.mapping.mapping_run import MappingRun

    root = Path(out)
    progress = not quiet
    synth = SynthConfig(seed=seed, frames=frames)
    print(f"[1/2] synthetic sequence: seed {seed}, {frames} frames, "
          f"{synth.width}x{synth.height}, cameras 0-3 + LiDAR")
    seq = generate_sequence(synth, root / "data", "00", progress=progress)
    print(f"[2/2] mapping {seq.path} with {cfg.poses} poses")
    summary = MappingRun(cfg, seq, root / "run", progress=progress).run()
    print_run_summary(summary)
    report = root / "run" / "report.md"
    write_demo_report(report, summary)
    from pipeline.reports.report_html import write_report_html
    print(f"report   {write_report_html(report)}")
    print(f"report   {report}")
    if summary.paths.get("recording"):
        print(view_hint(root / "run"))
    return 0
