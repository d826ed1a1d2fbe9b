"""Diagnostic (issue 20): where orb-mono's depth scale goes wrong, against LiDAR.

    .venv/bin/python scripts/probe_depth_scale.py [--sequence PATH] [--camera 2] [--checkpoint PT]

Runs orb-mono with `scale_policy: depth` on a sequence with velodyne scans (default the
KITTI raw excerpt in ../shared) and, for every keyframe whose scale was measured, compares
the points it was measured at with the LiDAR depth there (the nearest return within a 3x3
window, as ground truth):

- true: median of LiDAR / map depth, the map's real scale at those points (metres a unit);
- estimate / true: the policy's error at that keyframe;
- net / LiDAR: the network's depth against the LiDAR's at the points (its bias);
- map outliers: the share of points whose map depth is more than 20 % off the LiDAR's at
  the true scale (a moving object, a bad triangulation), too near / too far;
- static only: the estimate from the points within 10 % of the LiDAR's, over true. If it is
  close to estimate / true, the outliers did not move the scale and the error is the
  network's.

Figures for the shipped checkpoint: benchmarks/RESULTS_poses.md.
"""
from __future__ import annotations

import argparse
import sys
import warnings
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
RAW = REPO.parent / "shared" / "data" / "kitti_raw" / "2011_09_26" / "2011_09_26_drive_0000_sync"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sequence", default=str(RAW))
    ap.add_argument("--camera", type=int, default=2)
    ap.add_argument("--checkpoint", help="default: the shipped one")
    args = ap.parse_args()
    warnings.simplefilter("ignore")
    import cv2

    from afmap_core.geometry import lidar_depth
    from pipeline.data.sequence_spec import open_sequence
    from slam_adapters.registry import get_pose_source

    seq = open_sequence(args.sequence, progress=False)
    opts = {"scale_policy": "depth", "camera": args.camera}
    if args.checkpoint:
        opts["depth_scale"] = {"checkpoint": args.checkpoint}
    source = get_pose_source("orb-mono", **opts)
    source.estimate(seq, progress=False)
    samples = source._last.depth_scaler.samples
    W, H = seq.image_size(args.camera)
    K, T = seq.calib.K(args.camera), seq.calib.T_cam_velo(args.camera)
    print("| keyframe | points | estimate (m/unit) | true | estimate / true | net / LiDAR | "
          "map outliers near / far | static only / true |\n|---|---|---|---|---|---|---|---|")
    for s in samples:
        kind = "dense" if s.dense else "landmarks"
        L = lidar_depth(seq.scan(s.index), T, K, (W, H))
        L = cv2.erode(np.where(L > 0, L, 1e9).astype(np.float32), np.ones((3, 3), np.uint8))
        u = np.round(s.xy[:, 0]).astype(int).clip(0, W - 1)
        v = np.round(s.xy[:, 1]).astype(int).clip(0, H - 1)
        lid = L[v, u].astype(np.float64)
        ok = (lid < 1e8) & np.isfinite(s.net_depth) & np.isfinite(s.map_depth) & (s.map_depth > 0)
        if s.scale is None or ok.sum() < 20:
            print(f"| {s.index} | {kind}, {ok.sum()} with LiDAR | {s.scale} | - | - | - | - | - |")
            continue
        lid, z, net = lid[ok], s.map_depth[ok], s.net_depth[ok]
        true = float(np.median(lid / z))
        off = np.log(lid / z / true)
        static = np.abs(off) < np.log(1.1)
        print(f"| {s.index} | {kind}, {ok.sum()} with LiDAR | {s.scale:.3f} | {true:.3f} | "
              f"{s.scale / true:.3f} | {np.median(net / lid):.3f} | {np.mean(off > 0.2):.2f} / "
              f"{np.mean(off < -0.2):.2f} | {np.median(net[static] / z[static]) / true:.3f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
