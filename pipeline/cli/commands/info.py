"""`afmap info`: what a KITTI-layout sequence folder or a KITTI raw drive holds."""
from __future__ import annotations

from typing import Annotated

import numpy as np
import typer

from pipeline.cli import options
from pipeline.data.sequence_spec import open_sequence, parse_synth_spec
from pipeline.data.synth_cache import cache_root, is_generated

HELP = ("Print frames, cameras, image sizes, LiDAR, ground truth and stereo baselines of a "
        "sequence folder <root>/sequences/NN, a KITTI raw drive <date>/<date>_drive_NNNN_sync "
        "(calibration in the date folder) or a synthetic spec synth:SEED:FRAMES:WxH. It reads "
        "and has no config: no --config, --set or --print-config here.")

SequenceArgument = Annotated[str, typer.Argument(
    metavar="SEQUENCE", help="a sequence folder, e.g. data/sequences/00, a raw drive folder, "
                             "e.g. raw/2011_09_26/2011_09_26_drive_0001_sync, or synth:SEED...")]


def register(app: typer.Typer) -> None:
    app.command("info", help=HELP,
                short_help="describe a KITTI-layout sequence folder or raw drive")(options.deferred(command))


def describe_spec(spec: str) -> int:
    """A synthetic spec not generated yet: what it would hold and take (info reads; it does
    not start the generator)."""
    from pipeline.data.synth.footprint import check_fits, estimate

    cfg = parse_synth_spec(spec)
    root = cache_root(cfg)
    memory, disk = estimate(cfg)
    print(f"sequence   {spec} (not generated yet: any command that reads it generates it "
          f"into {root})")
    print(f"frames     {cfg.frames}  (0.000 .. {(cfg.frames - 1) / cfg.fps:.3f} s)")
    for cam in cfg.cameras:
        print(f"camera {cam}   {cfg.width}x{cfg.height}  ({'grey' if cam < 2 else 'colour'})")
    print(f"lidar      {'yes' if cfg.lidar else 'no'}")
    print("poses      the generator's ground truth")
    print(f"needs      about {memory / 1e9:.2f} GB of memory and {disk / 1e9:.2f} GB of disk")
    check_fits(cfg, root, f"synthetic spec {spec!r}")
    return 0


def command(sequence: SequenceArgument) -> int:
    if sequence.startswith("synth:") and not is_generated(cache_root(parse_synth_spec(sequence))):
        return describe_spec(sequence)
    seq = open_sequence(sequence)
    print(f"sequence   {seq.path}")
    for missing in getattr(seq, "missing", ()):
        print(f"missing    {missing}")
    print(f"frames     {len(seq)}  ({seq.times[0]:.3f} .. {seq.times[-1]:.3f} s)")
    for cam in seq.cameras:
        w, h = seq.image_size(cam)
        print(f"camera {cam}   {w}x{h}  fx={seq.calib.K(cam)[0, 0]:.3f}  "
              f"baseline to cam0 {seq.calib.baseline(cam):.4f} m")
    print(f"lidar      {'yes' if seq.has_lidar else 'no'}")
    if seq.gt_poses is not None:
        steps = np.linalg.norm(np.diff(seq.gt_poses[:, :3, 3], axis=0), axis=1)
        print(f"poses      {seq.poses_path} (path length {steps.sum():.1f} m)")
    else:
        print("poses      none")
    return 0
