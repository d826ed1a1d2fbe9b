"""`afmap run`: map one sequence (poses, AFNet depth, TSDF map, rerun recording)."""
from __future__ import annotations

from typing import Annotated

import typer

from configs.loading import load
from configs.poses import pose_config_items, pose_option_overrides
from configs.run import RunConfig
from pipeline.cli import options
from pipeline.cli.options import POSE_OPTIONS_HELP, parse_settings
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
                short_help="map a sequence: poses, AFNet depth, TSDF map, rerun recording")(command)


def command(sequence: options.Sequence, out: Out, config: options.Config = None,
            poses: options.Poses = None, poses_config: options.PosesConfig = None,
            checkpoint: options.Checkpoint = None, fusion: options.FusionOption = None,
            camera: options.Camera = None, settings: options.Settings = [],  # noqa: B006
            print_config: options.PrintConfig = False, quiet: options.Quiet = False,
            wait: Wait = False, adapt: options.Adapt = False):
    return options.later(run, locals())


def split_pose_settings(over: dict) -> tuple[dict, list]:
    """(the run-config settings, the `poses.*` ones as configs.poses items)."""
    rest = {k: v for k, v in over.items() if not k.startswith("poses.")}
    items = [(k.removeprefix("poses."), v, f"--set {k}={v!r}") for k, v in over.items()
             if k.startswith("poses.")]
    return rest, items


def config_with_pose_options(path, over: dict, pose_items: list, poses_config: str | None,
                             sources: list[str] | None = None):
    """RunConfig of YAML `path` with `over`, and the pose options of `poses_config` and
    `pose_items` routed to `sources` (default: the config's own pose source)."""

    cfg = load(RunConfig, path, over)
    items = (pose_config_items(poses_config, sources) if poses_config else []) + pose_items
    if not items:
        return cfg
    routed = pose_option_overrides(sources or [cfg.poses], items)
    return load(RunConfig, path, {**over, **routed})


def effective_config(args):
    over, pose_items = split_pose_settings(parse_settings(args.settings))
    for key, value in (("poses", args.poses), ("depth.checkpoint", args.checkpoint),
                       ("depth.fusion", args.fusion), ("depth.camera", args.camera)):
        if value is not None:
            over[key] = value
    if getattr(args, "adapt", False):
        over["adapt.enabled"] = True
    return config_with_pose_options(args.config, over, pose_items, args.poses_config)


def run(args) -> int:
    cfg = effective_config(args)
    if args.print_config:
        return options.print_config(cfg)
    from pipeline.mapping.mapping_run import MappingRun

    seq = open_sequence(args.sequence, progress=not args.quiet, wait=args.wait)
    summary = MappingRun(cfg, seq, args.out, progress=not args.quiet, wait=args.wait).run()
    print_summary(summary)
    if summary.metrics:          # complete: metrics.json is written
        from pipeline.reports.report_html import write_run_report

        print(f"report   {write_run_report(summary.out_dir)} (and report.md)")
    return 0


def print_summary(summary) -> None:
    m = summary.metrics
    print(f"frames {summary.frames} ({summary.resumed_frames} resumed)")
    print("timings " + ", ".join(f"{k} {v:.1f} s" for k, v in summary.timings.items()))
    if m.get("depth"):
        for b, v in m["depth"].items():
            if v["frames"]:
                print(f"AbsRel {b:6s} {v['abs_rel']:.4f}  (RMSE {v['rmse']:.3f} m, "
                      f"a1 {v['a1']:.3f}, {v['frames']} frames)")
    if m.get("trajectory"):
        print(f"ATE {m['trajectory']['ate']['rmse']:.3f} m")
    if m.get("adaptation"):
        print(adaptation_line(m["adaptation"]))
    print(f"map      {summary.paths.get('map')} ({summary.map_points} points)")
    print(f"mesh     {summary.paths.get('mesh')} ({summary.mesh_triangles} triangles)")
    print(f"recording {summary.paths.get('recording')}")
    print(f"metrics  {summary.paths.get('metrics')}")


def adaptation_line(a: dict) -> str:
    """One line of a run's sequence adaptation (metrics.json's `adaptation`)."""
    if not a["steps"] and not a.get("resumed"):
        return f"adapted  not at all: {a['stopped']} (adapt.min_parallax_m); the network as it was"
    how = "read back from adapted.pt" if a.get("resumed") else f"{a['seconds']:.0f} s"
    line = f"adapted  {a['steps']} steps ({how})"
    if a.get("before") and a.get("after") and a["before"]["fuse"]["frames"]:
        line += (f"; fused AbsRel on frames {a['compared_frames']}: "
                 f"{a['before']['fuse']['abs_rel']:.4f} -> {a['after']['fuse']['abs_rel']:.4f}")
    return line
