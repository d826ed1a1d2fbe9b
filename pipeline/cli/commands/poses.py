"""`afmap poses`: estimate the camera poses of a sequence with one pose source and score them.

Writes the trajectory in KITTI format (`--out`), its per-frame status beside it
(`<stem>.status.txt`), optionally TUM format (`--tum`), and, where the sequence
has ground truth, prints the trajectory metrics and writes them to
`<stem>.metrics.json`.
"""
from __future__ import annotations

import json
import sys
import time
from pathlib import Path
from typing import Annotated, Optional

import typer

from afmap_core.atomic import write_json
from afmap_core.errors import ConfigError, DataError
from afmap_core.kitti import GroundTruthOnly
from configs.loading import load, parse_settings
from configs.poses import MonoOrbConfig
from pipeline.cli import options
from pipeline.data.sequence_spec import open_sequence
from slam_adapters.metrics import evaluate
from slam_adapters.registry import SOURCES, get_pose_source
from slam_adapters.trajectory import status_path

HELP = ("Estimate T_w_cam0 for every frame of a sequence with one pose source, write it in "
        "KITTI format with a per-frame status file, and print ATE / RPE / drift / KITTI segment "
        "errors against the ground truth when the sequence has poses/NN.txt (or a raw drive's "
        "oxts/, or a synth: spec's own). The config is the pose source's options (the fields of "
        "its model in configs/poses.py); --set KEY=VALUE (or poses.KEY=VALUE, as in afmap run) "
        "and the flags override them.")

EPILOG = ("Sources: gt (ground truth), orb-stereo (cams 0+1, metric), orb-mono (cam 0; scale "
          "from --scale-policy), kiss-icp (velodyne/ scans and a Tr calib line), file:PATH "
          "(KITTI: 12 numbers a line, one pose per frame; indexed KITTI as kitti-odom-eval "
          "writes it: frame number then the 12, any frames; TUM: 'time tx ty tz qx qy qz qw'; "
          "spaces or commas, '#' lines are comments; frames the file lacks are interpolated, "
          "and only the frames it holds are scored). A file: trajectory is metric (scored with "
          "SE(3)) unless --not-metric or its header line '# metric: false' (or its status "
          "file's) says it is monocular. Example: afmap poses --poses orb-stereo --sequence "
          "data/sequences/06 --out runs/06_orb2.txt")

Poses = Annotated[str, typer.Option(
    "--poses", metavar=options.POSE_SOURCE_METAVAR, parser=options.pose_source,
    help="the pose source")]
Out = options.out("output trajectory (KITTI format); the status goes to FILE's "
                  "<stem>.status.txt, the metrics to <stem>.metrics.json")
ScalePolicyName = MonoOrbConfig.model_fields["scale_policy"].annotation
ScalePolicy = Annotated[Optional[ScalePolicyName], typer.Option(
    "--scale-policy",
    help="orb-mono only: metres from the network's single-view depth at each keyframe against "
         "the map's depth of the pixels optical flow follows (depth; options depth_scale.* of "
         "--config, depth_scale.points=landmarks for the landmarks alone), from the camera "
         "height above the road (ground-height, the default), from a Sim(3) fit to the ground truth "
         "(evaluation only), or the map's own unit")]
NotMetric = Annotated[bool, typer.Option(
    "--not-metric",
    help="file: sources only: the trajectory is monocular (scored with Sim(3)). Default: the "
         "file's '# metric: true|false' header line, else its <stem>.status.txt header, else "
         "metric (SE(3))")]
Orthonormalize = Annotated[bool, typer.Option(
    "--orthonormalize",
    help="file: sources only: a pose whose rotation is not a rotation (|R^T R - I| or "
         "|det R - 1| above 1e-3) is projected onto the nearest rotation with a warning; "
         "default: refused, naming its line")]
Devkit = Annotated[bool, typer.Option(
    "--devkit",
    help="score as the KITTI devkit (and kitti-odom-eval) does: rotation errors acos((trace - "
         "1) / 2), segments starting at frame numbers divisible by 10; default: atan2 angles, "
         "segments from every 10th scored pose (docs/conventions.md)")]
Tum = Annotated[Optional[str], typer.Option(
    "--tum", metavar="FILE", help="also write the trajectory in TUM format")]
GroundTruth = Annotated[Optional[str], typer.Option(
    "--ground-truth", metavar="FILE",
    help="file: sources only, instead of --sequence: score the file against this ground truth "
         "(KITTI poses, one line per frame) alone, as evo and the KITTI devkit do; no images "
         "or calib needed")]
Times = Annotated[Optional[str], typer.Option(
    "--times", metavar="FILE",
    help="with --ground-truth: the frames' times.txt (a TUM file's poses are matched to frames "
         "by time); default 10 Hz")]


def register(app: typer.Typer) -> None:
    app.command("poses", help=HELP, epilog=EPILOG,
                short_help="estimate camera poses with a pose source and score "
                           "them")(options.deferred(command))


def _overrides(poses: str, settings: list[str], scale_policy: str | None, not_metric: bool,
               orthonormalize: bool) -> dict:
    """The source's option overrides: --set's (KEY, poses.KEY or poses.SOURCE.KEY, as in afmap
    run), then the flags'."""
    name = poses.partition(":")[0]
    over = {}
    for k, v in parse_settings(settings).items():
        key = k.removeprefix("poses.")
        head, dot, rest = key.partition(".")
        if dot and head in SOURCES:  # poses.SOURCE.KEY, as afmap run takes it
            if head != name:
                raise ConfigError(f"--set {k}: {head!r} is not the pose source of this command "
                                  f"({poses})")
            key = rest
        over[key] = v
    if scale_policy:
        if name != "orb-mono":
            raise ConfigError(f"--scale-policy is an option of orb-mono, not of {poses}")
        over["scale_policy"] = scale_policy
    if not_metric:
        if name != "file":
            raise ConfigError(f"--not-metric is an option of file: sources, not of {poses}")
        over["metric"] = False
    if orthonormalize:
        if name != "file":
            raise ConfigError(f"--orthonormalize is an option of file: sources, not of "
                              f"{poses}")
        over["orthonormalize"] = True
    return over


def pose_source(poses: str, config: str | None, over: dict):
    """The pose source of --poses with the options of --config and `over` (`_overrides`)."""
    name, _, arg = poses.partition(":")
    model = SOURCES[name][0]
    if model is None:
        if config or over:
            raise ConfigError(f"pose source {name!r} takes no options; got "
                              f"{'--config ' + config if config else ', '.join(over)}")
        return get_pose_source(poses)
    if name == "file":
        over = {"path": arg, **over}
    return get_pose_source(poses, config=load(model, config, over, source="command line"))


def _print_metrics(m: dict) -> None:
    a = m["ate"]
    scale = f", scale {a['scale']:.4f}" if a["align"] == "sim3" else ""
    scored = f"{a['count']} frames" + (f" of {m['frames']}: those the file holds"
                                       if m["scored_frames"] < m["frames"] else "")
    print(f"ATE ({a['align']}{scale})  "
          f"rmse {a['rmse']:.4f} m  mean {a['mean']:.4f}  median {a['median']:.4f}  "
          f"max {a['max']:.4f}  ({scored})")
    if "scale_error" in m:
        s = m["scale_error"]
        print(f"scale error (no alignment)  path x{s['path_ratio']:.4f} the ground truth's "
              f"({s['percent']:+.2f} %): what the Sim(3) figures hide")
    if "ate_se3" in m:
        print(f"ATE (se3, no scale fit)  rmse {m['ate_se3']['rmse']:.4f} m")
    rot = "acos of the trace, as the devkit" if m.get("convention") == "devkit" else "atan2"
    if m.get("rpe"):
        t, r = m["rpe"]["translation"], m["rpe"]["rotation_deg"]
        print(f"RPE (1 frame)  translation mean {t['mean']:.4f} m  rmse {t['rmse']:.4f} m  "
              f"rotation mean {r['mean']:.4f} deg  rmse {r['rmse']:.4f} deg  ({rot}; "
              f"{t['count']} pairs)")
    else:
        print("RPE (1 frame)  n/a (no two consecutive frames scored)")
    d = m["drift"]
    aligned = " (after the Sim(3) alignment)" if a["align"] == "sim3" else ""
    print(f"drift (end point{aligned})  {d['translation_m']:.3f} m = "
          f"{d['translation_percent']:.2f} % of {d['path_length_m']:.1f} m, rotation "
          f"{d['rotation_deg']:.3f} deg")
    if "drift_unaligned" in m:
        d = m["drift_unaligned"]
        print(f"drift (end point, no alignment)  {d['translation_m']:.3f} m = "
              f"{d['translation_percent']:.2f} % of {d['path_length_m']:.1f} m")
    if m["kitti"]:
        k = m["kitti"]
        starts = ("frame numbers divisible by 10" if m.get("convention") == "devkit"
                  else "every 10th scored pose")
        print(f"KITTI segment errors  {k['translation_percent']:.3f} %  "
              f"{k['rotation_deg_per_100m']:.4f} deg/100 m  ({k['count']} segments, starts at "
              f"{starts})")
    else:
        print("KITTI segment errors  n/a (the path is shorter than 100 m)")


def open_input(poses: str, sequence: str | None, ground_truth: str | None, times: str | None,
               progress: bool):
    """The sequence of --sequence, or the ground truth of --ground-truth (file: sources)."""
    if bool(sequence) == bool(ground_truth):
        raise ConfigError("give one input: --sequence SEQ, or (file: sources) --ground-truth "
                          "FILE with its --times")
    if times and not ground_truth:
        raise ConfigError("--times goes with --ground-truth; a sequence has its own times.txt")
    if ground_truth:
        if not poses.startswith("file:"):
            raise ConfigError(f"--ground-truth scores a trajectory file (--poses file:PATH); "
                              f"{poses} computes poses from a sequence: give --sequence")
        return GroundTruthOnly(ground_truth, times)
    return open_sequence(sequence, progress=progress)


def command(poses: Poses, out: Out, sequence: options.SequenceOrNone = None,
            ground_truth: GroundTruth = None, times: Times = None,
            scale_policy: ScalePolicy = None, config: options.Config = None,
            not_metric: NotMetric = False, orthonormalize: Orthonormalize = False,
            devkit: Devkit = False, tum: Tum = None, settings: options.Settings = [],  # noqa: B006
            print_config: options.PrintConfig = False, quiet: options.Quiet = False) -> int:
    source = pose_source(poses, config, _overrides(poses, settings, scale_policy, not_metric,
                                                   orthonormalize))
    if print_config:
        cfg = getattr(source, "cfg", None)
        if cfg is None:
            print("{}  # this source has no options")
            return 0
        return options.print_config(cfg)
    seq = open_input(poses, sequence, ground_truth, times, progress=not quiet)
    out = Path(out)
    outputs = [(out, "--out"), (status_path(out), "--out's status file"),
               (out.with_name(out.stem + ".metrics.json"), "--out's metrics file")]
    for path, what in outputs + ([(Path(tum), "--tum")] if tum else []):
        seq.refuse_overwrite(path, what)
        if poses.startswith("file:") and Path(path).resolve() == Path(poses[5:]).resolve():
            raise DataError(f"{what} is the trajectory file being read (--poses {poses}); "
                            "nothing was written: choose another path", path)
    t0 = time.perf_counter()
    traj = source.estimate(seq, progress=not quiet)
    seconds = time.perf_counter() - t0
    traj.write_kitti(out)
    if tum:
        traj.write_tum(tum)
    counts = ", ".join(f"{k.lower()} {v}" for k, v in traj.status_counts().items() if v)
    print(f"{source.name}: {len(traj)} frames in {seconds:.1f} s ({len(traj) / seconds:.1f} "
          f"frames/s); {counts}")
    if traj.info:
        print("  " + ", ".join(f"{k} {v}" for k, v in traj.info.items()))
    print(f"wrote {out} and {status_path(out)}")
    if seq.gt_poses is None:
        print("no ground truth for this sequence: no metrics", file=sys.stderr)
        return 0
    metrics = evaluate(traj, seq.gt_poses, convention="devkit" if devkit else "afmap")
    metrics.update({"sequence": str(seq.path), "seconds": seconds, "info": traj.info})
    _print_metrics(metrics)
    mpath = out.with_name(out.stem + ".metrics.json")
    write_json(mpath, json.loads(json.dumps(metrics, default=float)))
    print(f"wrote {mpath}")
    return 0
