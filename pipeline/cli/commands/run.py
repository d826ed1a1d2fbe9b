"""`afmap run`: map one sequence (poses, AFNet depth, TSDF map, rerun recording)."""
from __future__ import annotations

from typing import Annotated

import typer

from pipeline.cli import options
from pipeline.cli.common import print_run_summary, run_config
from pipeline.cli.options import POSE_OPTIONS_HELP
from pipeline.data.sequence_spec import open_sequence

HELP = ("Estimate poses with a pose source, run AFNet on every frame, fuse the depth into a "
        "TSDF map, evaluate against ground truth where it exists and write OUT/{poses.txt, "
        "depth/, confidence/, map.ply, mesh.ply, run.rrd, metrics.json, manifest.json}. Running "
        "the same command again resumes an interrupted run. The config is a run config "
        "(configs/run_default.yaml spells out every key).")

Out = options.out("output folder (new, or this run's to resume)")
Wait = Annotated[bool, typer.Option(
    "--wait", help="when another afmap process holds --out (or is generating the same synth: "
                   "sequence), wait for it to finish instead of stopping")]


def register(app: typer.Typer) -> None:
    app.command("run", help=HELP, epilog=POSE_OPTIONS_HELP,
                short_help="map a sequence: poses, AFNet depth, TSDF map, rerun "
                           "recording")(options.deferred(command))


def command(sequence: options.Sequence, out: Out, config: options.Config = None,
            poses: options.Poses = None, poses_config: options.PosesConfig = None,
            checkpoint: options.Checkpoint = None, fusion: options.FusionOption = None,
            camera: options.Camera = None, settings: options.Settings = [],  # noqa: B006
            print_config: options.PrintConfig = False, quiet: options.Quiet = False,
            wait: Wait = False, adapt: options.Adapt = False) -> int:
    cfg = run_config(config=config, settings=settings, poses_config=poses_config, poses=poses,
                     checkpoint=checkpoint, fusion=fusion, camera=camera, adapt=adapt)
    if print_config:
        return options.print_config(cfg)
    from pipeline.mapping.mapping_run import MappingRun

    seq = open_sequence(sequence, progress=not quiet, wait=wait)
    summary = MappingRun(cfg, seq, out, progress=not quiet, wait=wait).run()
    print_run_summary(summary)
    if summary.metrics:          # complete: metrics.json is written
        from pipeline.reports.report_html import write_run_report

        print(f"report   {write_run_report(summary.out_dir)} (and report.md)")
    return 0
