"""`afmap info`: what a KITTI-layout sequence folder holds."""
from __future__ import annotations

import argparse

import numpy as np


def register(sub) -> None:
    p = sub.add_parser("info", help="describe a KITTI-layout sequence folder",
                       description="Print frames, cameras, image sizes, LiDAR, ground truth and "
                                   "stereo baselines of a sequence folder <root>/sequences/NN.")
    p.add_argument("sequence", help="path of a sequence folder, e.g. data/sequences/00")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from pipeline.kitti import KittiSequence

    seq = KittiSequence(args.sequence)
    print(f"sequence   {seq.path}")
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
