"""Score a checkpoint on a KITTI odometry stereo sequence against semi-global matching.

    .venv/bin/python scripts/score_stereo.py --checkpoint checkpoints/afnet_cpu.pt \\
        --sequence ../shared/data/kitti_odometry/sequences/06

The network runs on the left camera (grey camera 0) with the ground-truth poses; its depth,
upsampled to full resolution, is scored against the left-right-checked SGBM depth of the
stereo pair over 3..40 m in the Garg crop (pipeline/experiments/stereo_reference.py): the
real-drive check for a sequence with no LiDAR, per branch, with the median ratio of the
network's depth to the stereo depth per depth band.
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

    from afnet.checkpoint import load_checkpoint
    from pipeline.experiments.stereo_reference import score_stereo, table

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--checkpoint", default=str(REPO / "checkpoints" / "afnet_cpu.pt"))
    p.add_argument("--sequence", default=str(REPO.parent / "shared" / "data" / "kitti_odometry"
                                             / "sequences" / "06"))
    p.add_argument("--frames", type=int, nargs=2, default=None, metavar=("FIRST", "STOP"))
    p.add_argument("--json", help="write the figures here")
    args = p.parse_args(argv)
    torch.set_num_threads(2)
    model, _ = load_checkpoint(args.checkpoint)
    first, stop = args.frames or (0, None)
    result = score_stereo(model, args.sequence, first, stop)
    print(f"{args.checkpoint} on {args.sequence} frames {result['frames'][0]}..{result['frames'][1] - 1}, "
          f"ground-truth poses, against SGBM stereo ({result['stereo_coverage']:.0%} of the crop kept)")
    print(table(result))
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
