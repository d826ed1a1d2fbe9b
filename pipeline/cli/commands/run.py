"""`afmap run`: map one sequence (poses, AFNet depth, TSDF map, rerun recording)."""
from __future__ import annotations

import argparse

import yaml

from afmap_core.errors import ConfigError
from configs.poses import pose_config_items, pose_option_overrides
from configs.run import RunConfig
from pipeline.data.sequence_spec import open_sequence


def register(sub) -> None:
    p = sub.add_parser(
        "run", help="map a sequence: poses, AFNet depth, TSDF map, rerun recording",
        description="Estimate poses with a pose source, run AFNet on every frame, fuse the "
                    "depth into a TSDF map, evaluate against ground truth where it exists and "
                    "write OUT/{poses.txt, depth/, confidence/, map.ply, mesh.ply, run.rrd, "
                    "metrics.json, manifest.json}. Running the same command again resumes an "
                    "interrupted run.")
    p.add_argument("--sequence", required=True,
                   help="sequence folder <root>/sequences/NN, or synth:SEED[:FRAMES[:WxH]]")
    p.add_argument("--out", required=True, help="output folder (new, or this run's to resume)")
    p.add_argument("--config", default=None, help="run config YAML (see configs/run_default.yaml)")
    p.add_argument("--poses", default=None,
                   help="pose source: gt | orb-stereo | orb-mono | kiss-icp | file:PATH")
    add_pose_options(p)
    p.add_argument("--checkpoint", default=None, help="AFNet checkpoint (default: the shipped one)")
    p.add_argument("--fusion", choices=["checkpoint", "af", "guided", "rule", "none"], default=None,
                   help="fusion of the two branches (default: the checkpoint's own)")
    p.add_argument("--camera", type=int, default=None, help="camera fed to the network")
    p.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE",
                   help="any config value, e.g. tsdf.voxel_size=0.05 record.enabled=false, "
                        "or a pose-source option: poses.deskew=true poses.camera=2")
    p.add_argument("--print-config", action="store_true", help="print the effective config and exit")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.add_argument("--wait", action="store_true",
                   help="when another afmap process holds --out (or is generating the same "
                        "synth: sequence), wait for it to finish instead of stopping")
    p.set_defaults(func=run)


POSE_OPTIONS_HELP = (
    "Pose-source options (the fields of each source's model in configs/poses.py): "
    "--set poses.KEY=VALUE sets KEY on the pose source(s) that have it, "
    "poses.SOURCE.KEY=VALUE on that source only, e.g. poses.deskew=true "
    "poses.kitti_scan_correction=true (kiss-icp), poses.camera=2 poses.scale_policy=none "
    "(orb-mono), poses.orb-stereo.cameras=[2,3]; --poses-config FILE holds the same as YAML "
    "(deskew: true, or kiss-icp: {deskew: true}). --print-config shows every option.")


def add_pose_options(p) -> None:
    """--poses-config, shared by run, table and depth (--set poses.* goes with --set)."""
    p.add_argument("--poses-config", default=None, metavar="YAML",
                   help="pose-source options as YAML, e.g. 'deskew: true' or "
                        "'orb-mono: {camera: 2}' (see the epilog)")
    import textwrap

    p.epilog = ((p.epilog.rstrip() + "\n\n") if p.epilog else "") + textwrap.fill(
        POSE_OPTIONS_HELP, 92, break_on_hyphens=False)


def parse_settings(pairs: list[str]) -> dict:
    """--set KEY=VALUE pairs as {dotted key: YAML-parsed value}."""

    over = {}
    for kv in pairs:
        if "=" not in kv:
            raise ConfigError(f"--set {kv!r}: expected KEY=VALUE")
        k, v = kv.split("=", 1)
        try:
            over[k] = yaml.safe_load(v)
        except yaml.YAMLError as exc:
            raise ConfigError(f"--set {kv!r}: the value is not valid YAML "
                              f"({' '.join(str(exc).split())[:160]})") from None
    return over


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

    cfg = RunConfig.from_yaml(path, over)
    items = (pose_config_items(poses_config, sources) if poses_config else []) + pose_items
    if not items:
        return cfg
    routed = pose_option_overrides(sources or [cfg.poses], items)
    return RunConfig.from_yaml(path, {**over, **routed})


def effective_config(args):
    over, pose_items = split_pose_settings(parse_settings(args.set))
    for key, value in (("poses", args.poses), ("depth.checkpoint", args.checkpoint),
                       ("depth.fusion", args.fusion), ("depth.camera", args.camera)):
        if value is not None:
            over[key] = value
    return config_with_pose_options(args.config, over, pose_items, args.poses_config)


def run(args: argparse.Namespace) -> int:
    cfg = effective_config(args)
    if args.print_config:
        print(cfg.to_yaml())
        return 0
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
    print(f"map      {summary.paths.get('map')} ({summary.map_points} points)")
    print(f"mesh     {summary.paths.get('mesh')} ({summary.mesh_triangles} triangles)")
    print(f"recording {summary.paths.get('recording')}")
    print(f"metrics  {summary.paths.get('metrics')}")
