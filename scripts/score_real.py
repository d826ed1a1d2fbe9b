"""Score a checkpoint on real KITTI frames with LiDAR: the frames held back from training.

    .venv/bin/python scripts/score_real.py --checkpoint checkpoints/afnet_cpu.pt \\
        --frames 40 56 --pictures checkpoints/afnet_cpu.real_frames.png

Every frame of the drive is run as in a mapping run (its window by the model's source
rule, poses from --poses, default kiss-icp); the frames [first, stop) are scored, each
branch's depth upsampled bilinearly to the image's full resolution against the LiDAR
projected at full resolution: the standard KITTI protocol (1e-3..80 m, Garg crop), raw
and with per-image median scaling, and beside it a constant per image equal to the
LiDAR median (what a network must beat). --pictures draws image | fused depth | LiDAR
for four of the scored frames.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))


def main(argv=None) -> int:
    import torch

    from pipeline.experiments.real_frames import DEFAULT_DRIVE, draw, score_real, table

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--checkpoint", default=str(REPO / "checkpoints" / "afnet_cpu.pt"))
    p.add_argument("--drive", default=str(DEFAULT_DRIVE))
    p.add_argument("--frames", type=int, nargs=2, default=[40, 56], metavar=("FIRST", "STOP"))
    p.add_argument("--poses", default="kiss-icp")
    p.add_argument("--camera", type=int, default=2)
    p.add_argument("--protocol", default="kitti", choices=["kitti", "kitti-eigen"])
    p.add_argument("--size", default=None, metavar="WxH", help="inference size (default: the model's)")
    p.add_argument("--grey", action="store_true", help="feed the colour frames converted to grey")
    p.add_argument("--json", help="write the figures here")
    p.add_argument("--pictures", help="write image | depth | LiDAR pictures here (PNG)")
    args = p.parse_args(argv)
    from afnet.checkpoint import load_checkpoint

    torch.set_num_threads(2)
    model, _ = load_checkpoint(args.checkpoint)
    from configs.synth import parse_size

    size = parse_size(args.size) if args.size else None
    result = score_real(model, args.drive, *args.frames, args.poses, args.camera, args.protocol, size, args.grey)
    print(f"{args.checkpoint} on {args.drive} frames {args.frames[0]}..{args.frames[1] - 1}, "
          f"poses {args.poses}{', grey' if args.grey else ''}, protocol {args.protocol}, size {size or (model.config.width, model.config.height)}")
    print(table(result))
    if args.pictures:
        draw(result, Path(args.pictures))
    if args.json:
        keep = {k: v for k, v in result.items() if k not in ("depth", "gt", "images")}
        Path(args.json).write_text(json.dumps(keep, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
