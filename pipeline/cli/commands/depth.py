"""`afmap depth`: AFNet depth per frame as KITTI depth PNGs, scored against LiDAR where there is some."""
from __future__ import annotations

from typing import Annotated, Literal, Optional

import typer

from afmap_core.errors import ConfigError
from configs.model import BRANCHES, check_inference_size
from configs.synth import parse_size
from pipeline.cli import options
from pipeline.cli.common import METRIC_HEADER, adaptation_line, metric_columns, run_config
from pipeline.cli.options import POSE_OPTIONS_HELP
from pipeline.data.sequence_spec import open_sequence

DESCRIPTION = """\
Run AFNet on every frame and write one KITTI depth PNG per frame at the input image's full
resolution (16-bit, metres x 256, 0 = no depth; the network's depth upsampled bilinearly).

\b
Two inputs:
  --sequence SEQ [--poses SOURCE]   a sequence (KITTI odometry <root>/sequences/NN, a KITTI raw
                                    drive <date>/<date>_drive_NNNN_sync, or synth:SEED:FRAMES:WxH)
                                    with a pose source as in 'afmap run'; multi-view, no fusion
                                    into a map. Writes OUT/poses.txt too.
  --images DIR --intrinsics FILE    a folder of unordered images (.png/.jpg, one size) and their
                                    intrinsics (a 3x3 K, or a KITTI line 'P2: 12 numbers'):
                                    single-view depth, since the images have no poses.

Where the sequence has LiDAR, OUT/metrics.json and metrics.csv score the written depth per
frame and on average against the LiDAR projected at full resolution: the standard KITTI
protocol (1e-3..80 m, Garg crop, or --crop eigen) raw and with per-image median scaling (with
the scale ratios), and the AFNet protocol (1..60 m, its crop). OUT/manifest.json says what made
the files. Inputs are checked before anything is written.
"""

EPILOG = """\
\b
Examples:
  afmap depth --sequence ../shared/data/kitti_raw/2011_09_26/2011_09_26_drive_0000_sync \
--poses kiss-icp --camera 2 --out runs/raw_depth
  afmap depth --sequence ../shared/data/kitti_odometry/sequences/06 --poses gt --camera 0 \
--out runs/06_depth
  afmap depth --images photos/ --intrinsics photos/K.txt --out runs/photos_depth --size 640x192
"""


Out = options.out("output folder (depth/, metrics.*, manifest.json)")
Images = Annotated[Optional[str], typer.Option(
    "--images", metavar="DIR", help="folder of unordered images (single-view); instead of "
                                    "--sequence")]
Intrinsics = Annotated[Optional[str], typer.Option(
    "--intrinsics", metavar="FILE",
    help="with --images: 3x3 K (3 lines of 3 numbers, or 9 numbers) or a KITTI calib file / "
         "'P2: ...' line (--camera picks the line among several)")]
Size = Annotated[Optional[str], typer.Option(
    "--size", metavar="WxH",
    help="inference size, multiples of 32 (default: the model's, 320x96 for the shipped one; "
         "640x192 is finer and about 4x slower)")]
Branch = Annotated[Literal[tuple(BRANCHES)], typer.Option(  # type: ignore[valid-type]
    "--branch", help="--sequence: which depth is written and scored")]
Crop = Annotated[Literal["garg", "eigen"], typer.Option(
    "--crop", help="crop of the KITTI protocol")]


def register(app: typer.Typer) -> None:
    app.command("depth", help=DESCRIPTION, epilog=EPILOG + "\n" + POSE_OPTIONS_HELP,
                short_help="AFNet depth per frame as KITTI depth PNGs at full resolution, "
                           "scored against LiDAR")(options.deferred(command))


def command(out: Out, sequence: options.SequenceOrNone = None, images: Images = None,
            intrinsics: Intrinsics = None, poses: options.Poses = None,
            poses_config: options.PosesConfig = None, config: options.Config = None,
            checkpoint: options.Checkpoint = None, fusion: options.FusionOption = None,
            camera: options.Camera = None, size: Size = None, branch: Branch = "fuse",
            crop: Crop = "garg", settings: options.Settings = [],  # noqa: B006
            print_config: options.PrintConfig = False, quiet: options.Quiet = False,
            adapt: options.Adapt = False, precision: options.Precision = None) -> int:
    if bool(sequence) == bool(images):
        raise ConfigError("give one input: --sequence SEQ, or --images DIR with --intrinsics")
    cfg = run_config(config=config, settings=settings, poses_config=poses_config, poses=poses,
                     checkpoint=checkpoint, fusion=fusion, camera=camera, adapt=adapt,
                     precision=precision)
    if print_config:
        return options.print_config(cfg)
    if images and not intrinsics:
        raise ConfigError("--images needs --intrinsics FILE (a 3x3 K or a KITTI 'P2: ...' line)")
    if sequence and intrinsics:
        raise ConfigError("--intrinsics goes with --images; a sequence has its own calibration")
    if images and cfg.adapt.enabled:
        raise ConfigError("--adapt needs a sequence with poses: unordered images (--images) "
                          "have no neighbours to rebuild each other from")
    if images and (poses or poses_config or any(s.startswith("poses") for s in settings)):
        raise ConfigError("--images is single-view: unordered images have no poses, so "
                          "--poses / pose options do not apply")

    import torch

    from afmap_core.device import resolve_device
    from pipeline.mapping.depth_export import ImageFolderDepthExport, SequenceDepthExport
    from afnet.checkpoint import load_depth_model
    from afnet.precision import inference_precision

    if cfg.depth.threads:
        torch.set_num_threads(cfg.depth.threads)
    device = resolve_device(cfg.depth.device)
    inference_precision(device, cfg.depth.precision)  # fp16 on the CPU: an error before any work
    model = load_depth_model(cfg.depth, device)
    wh = (model.config.width, model.config.height) if size is None \
        else check_inference_size(parse_size(size), model.config.size_multiple)
    progress = not quiet
    if images:
        export = ImageFolderDepthExport(images, intrinsics, model, out, wh, camera=camera,
                                        checkpoint=cfg.depth.checkpoint, progress=progress,
                                        precision=cfg.depth.precision)
    else:
        seq = open_sequence(sequence, progress=progress)
        protocol = "kitti" if crop == "garg" else "kitti-eigen"
        export = SequenceDepthExport(cfg, seq, model, out, wh, branch, protocol, progress)
    print_summary(export.run())
    return 0


def print_summary(s) -> None:
    per = s.seconds.get("network", 0.0) / max(s.frames, 1)
    print(f"{s.mode}: {s.frames} frames, depth PNGs in {s.out_dir / 'depth'}")
    if s.note:
        print(f"  {s.note}")
    print(f"  network {per * 1000:.0f} ms/frame; upsample + write "
          f"{s.seconds.get('upsample_write', 0.0) / max(s.frames, 1) * 1000:.0f} ms/frame; "
          f"evaluation {s.seconds.get('evaluation', 0.0) / max(s.frames, 1) * 1000:.0f} ms/frame"
          + (f"; poses {s.seconds['poses']:.1f} s" if "poses" in s.seconds else ""))
    if s.adaptation:
        print("  " + adaptation_line(s.adaptation))
    m = s.metrics
    if m is None:
        print("  no LiDAR: no metrics")
        return
    p = m["protocol"]
    print(f"  KITTI protocol ({p['min_depth']:g}..{p['max_depth']:g} m, {p['crop']} crop) over "
          f"{m['kitti']['frames']} frames; model depth range {m['model_depth_range_m'][0]:g}.."
          f"{m['model_depth_range_m'][1]:g} m")
    print(f"  {'':16s} {METRIC_HEADER}")
    for label, key in (("raw", "kitti"), ("median-scaled", "kitti_median"),
                       ("AFNet protocol", "afnet")):
        print(f"  {label:16s} {metric_columns(m[key])}")
    r = m["scale_ratio"]
    print(f"  median scale ratio {r['median']:.3f} (std of ratio / median {r['std_over_median']:.3f})")
    print(f"  metrics in {s.out_dir / 'metrics.json'} and metrics.csv")
