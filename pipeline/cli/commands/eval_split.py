"""`afmap eval`: AFNet depth over a KITTI evaluation split, the KITTI table per drive and overall."""
from __future__ import annotations

from typing import Annotated, Literal, Optional

import typer

from afmap_core.errors import ConfigError
from configs.model import BRANCHES, check_inference_size
from configs.synth import parse_size
from pipeline.cli import options
from pipeline.cli.common import METRIC_HEADER, metric_columns, run_config
from pipeline.cli.options import POSE_OPTIONS_HELP

DESCRIPTION = """\
Run AFNet on every frame of a KITTI evaluation split, each frame with its neighbours in its
drive as sources (as 'afmap depth' chooses them), and score it per drive and overall: the
paper's protocol (AFNet: 1..60 m, its crop) beside the standard KITTI one (1e-3..80 m, Garg
crop or --crop eigen; raw and median-scaled). AbsRel, SqRel, RMSE, RMSElog, delta 1-3.

\b
The split file, one frame a line (a split may mix drives and days):
  2011_09_26 0002 val 69                              the released AFNet format
  2011_09_26/2011_09_26_drive_0002_sync 0000000069 l  Monodepth's (l: camera 2, r: 3)
  2011_09_26/2011_09_26_drive_0002_sync/image_02/data/0000000069.png   image paths
\b
The data root (KITTI raw beside KITTI's depth-annotated release):
  DIR/rawdata/<date>/calib_*.txt, DIR/rawdata/<date>/<date>_drive_NNNN_sync/image_02/data/
  DIR/train|val/<date>_drive_NNNN_sync/proj_depth/groundtruth/image_02/NNNNNNNNNN.png

Every line is checked before any work: a missing day, drive, frame or annotated depth map is
an error naming the split line and the missing file. Poses: a pose source run on each drive
(gt: the drive's OXTS; file:DIR: DIR/<drive>.txt). OUT/ keeps each frame's scores as it goes,
so running the same command again resumes; OUT/metrics.json, metrics.csv, frames.csv and
report.md hold the tables.
"""

EPILOG = """\
\b
Examples:
  afmap eval --split kitti_eigen_test.txt --data-root /data/kitti --poses gt --out runs/eigen
  afmap eval --split my_split.txt --data-root /data/kitti --gt lidar --poses kiss-icp \
--out runs/split --save-depth
"""

Out = options.out("output folder (frames/, poses/, metrics.*, report.md, manifest.json)")
Split = Annotated[str, typer.Option("--split", metavar="FILE", help="the split file")]
DataRoot = Annotated[str, typer.Option(
    "--data-root", metavar="DIR", help="folder holding rawdata/ and train/, val/")]
GroundTruth = Annotated[Literal["annotated", "lidar"], typer.Option(
    "--gt", help="ground truth: KITTI's annotated depth (the paper's) or the projected LiDAR")]
Size = Annotated[Optional[str], typer.Option(
    "--size", metavar="WxH",
    help="inference size, multiples of 32 (default: the model's; the released one 1216x352)")]
Branch = Annotated[Literal[tuple(BRANCHES)], typer.Option(  # type: ignore[valid-type]
    "--branch", help="which depth is scored")]
Crop = Annotated[Literal["garg", "eigen"], typer.Option(
    "--crop", help="crop of the standard KITTI protocol")]
SaveDepth = Annotated[bool, typer.Option(
    "--save-depth", help="also write OUT/depth/<drive>/<frame>.png (16-bit, metres x 256)")]
Fit = Annotated[Literal["resize", "crop"], typer.Option(
    "--fit", help="how an image meets --size: resized as a whole (resize), or its bottom-centre "
                  "box of that size cut out (crop: the released evaluation's 352x1216 of KITTI's "
                  "375x1242 frames; depth and scores cover that box)")]
Batch = Annotated[int, typer.Option(
    "--batch", metavar="N", min=1,
    help="windows a network call (each frame still encoded once): larger batches run faster "
         "on a GPU; the depth is the same to float rounding")]
ChannelsLast = Annotated[bool, typer.Option(
    "--channels-last", help="2D convolutions in channels_last memory format (faster on most "
                            "GPUs and with oneDNN on the CPU)")]


def register(app: typer.Typer) -> None:
    app.command("eval", help=DESCRIPTION, epilog=EPILOG + "\n" + POSE_OPTIONS_HELP,
                short_help="AFNet depth over a KITTI split: the depth table per drive and "
                           "overall, paper and standard protocols")(options.deferred(command))


def command(split: Split, data_root: DataRoot, out: Out, gt: GroundTruth = "annotated",
            poses: options.Poses = None, poses_config: options.PosesConfig = None,
            config: options.Config = None, checkpoint: options.Checkpoint = None,
            fusion: options.FusionOption = None, size: Size = None, branch: Branch = "fuse",
            crop: Crop = "garg", save_depth: SaveDepth = False,
            precision: options.Precision = None, fit: Fit = "resize",
            channels_last: ChannelsLast = False, batch: Batch = 1,
            settings: options.Settings = [],  # noqa: B006
            print_config: options.PrintConfig = False, quiet: options.Quiet = False) -> int:
    # No --camera: each split line names its camera.
    cfg = run_config(config=config, settings=settings, poses_config=poses_config, poses=poses,
                     checkpoint=checkpoint, fusion=fusion, precision=precision)
    if print_config:
        return options.print_config(cfg)
    if cfg.first_frame or cfg.last_frame is not None:
        raise ConfigError("afmap eval takes its frames from the split; first_frame / "
                          "last_frame do not apply")
    if getattr(getattr(cfg, "adapt", None), "enabled", False):
        raise ConfigError("afmap eval scores the checkpoint as it is; adapt.enabled does not "
                          "apply")

    from afmap_core.kitti_splits import read_split, resolve_split

    # Every split line against the data root first: a missing day, drive, frame or ground
    # truth is one error before the network is loaded.
    resolve_split(read_split(split), data_root, gt)

    import torch

    from afmap_core.device import describe_device, resolve_device
    from afnet.checkpoint import load_depth_model
    from afnet.model import use_channels_last
    from afnet.precision import inference_precision
    from pipeline.experiments.split_eval import SplitEvaluation
    from pipeline.reports.split_eval import write_eval_report

    if cfg.depth.threads:
        torch.set_num_threads(cfg.depth.threads)
    device = resolve_device(cfg.depth.device)
    inference_precision(device, cfg.depth.precision)  # fp16 on the CPU: an error before any work
    model = load_depth_model(cfg.depth, device)
    if channels_last:
        use_channels_last(model)
    if not quiet:
        print(f"network on {describe_device(device)}, {cfg.depth.precision}"
              f"{', channels_last' if channels_last else ''}"
              f"{f', {batch} windows a call' if batch > 1 else ''}")
    wh = (model.config.width, model.config.height) if size is None \
        else check_inference_size(parse_size(size), model.config.size_multiple)
    protocol = "kitti" if crop == "garg" else "kitti-eigen"
    evaluation = SplitEvaluation(cfg, split, data_root, model, out, wh, gt=gt, branch=branch,
                                 protocol=protocol, save_depth=save_depth,
                                 progress=not quiet, precision=cfg.depth.precision, fit=fit,
                                 batch=batch)
    s = evaluation.run()
    report = write_eval_report(s.out_dir, s.metrics)
    print_summary(s, report)
    return 0


def print_summary(s, report) -> None:
    print(f"{s.frames} frames of {s.drives} drives ({s.resumed} resumed); network "
          f"{s.seconds.get('network', 0.0):.1f} s, poses {s.seconds.get('poses', 0.0):.1f} s")
    o = s.metrics["overall"]
    print(f"  {'overall':26s} {'frames':>6s} {METRIC_HEADER}")
    for label, key in (("paper (AFNet) protocol", "afnet"), ("standard KITTI", "kitti"),
                       ("standard, median-scaled", "kitti_median")):
        v = o[key]
        if not v["frames"]:
            print(f"  {label:26s} {0:6d}  no valid ground truth")
            continue
        print(f"  {label:26s} {v['frames']:6d} {metric_columns(v)}")
    print(f"  per drive: {s.out_dir / 'metrics.json'}, metrics.csv; table: {report}")
