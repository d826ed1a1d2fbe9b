"""Where orb-mono's depth scale goes wrong on a stereo sequence: the network's depth at the
tracked landmarks against the stereo reference there.

    .venv/bin/python scripts/probe_landmark_depth.py [--checkpoint PT] [--sequence DIR]
        [--camera 2 --reference dense]

Runs orb-mono with `scale_policy: depth` and `points: landmarks` on the left camera (grey camera 0) and, at every
keyframe the policy scores, reads the left-right-checked SGBM depth of the stereo pair
(pipeline/experiments/stereo_reference.py) at the landmarks' pixels (3..40 m). With
`--reference dense` (a generated sequence written with dense depth, colour camera 2 or 3)
the reference is the true depth instead (3..80 m), and the ratios are also given per band of
true depth. Per keyframe:
the policy's scale, the map's true scale (median stereo depth over map depth), and the median
ratio of the network's depth to the stereo depth at the landmarks, sampled as the policy
samples it (bilinear at the network's resolution) and after a 3x3 / 5x5 minimum filter (what
part of the ratio comes from background depth smeared into corners on depth edges).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))


def main(argv=None) -> int:
    import cv2

    from pipeline.data.sequence_spec import open_sequence
    from pipeline.experiments.stereo_reference import STEREO_MAX_DEPTH_M, stereo_depth
    from slam_adapters import depth_scale
    from slam_adapters.registry import get_pose_source

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--checkpoint", default="checkpoints/afnet_cpu.pt")
    p.add_argument("--sequence", default=str(REPO.parent / "shared" / "data" / "kitti_odometry"
                                             / "sequences" / "06"))
    p.add_argument("--camera", type=int, default=0, help="the tracked camera (default 0)")
    p.add_argument("--reference", choices=("stereo", "dense"), default="stereo",
                   help="stereo: SGBM of cameras 0/1; dense: the sequence's true depth")
    args = p.parse_args(argv)
    seq = open_sequence(args.sequence, progress=False)
    cam = args.camera
    K, B = seq.calib.K(0), seq.calib.baseline(1, 0)
    if args.reference == "dense" and not seq.has_dense_depth(cam):
        p.error(f"{args.sequence} has no dense depth for camera {cam}")
    bands = ((3, 10), (10, 20), (20, 40), (40, 80))
    rows = []
    policy_scale = depth_scale.DepthScaler.keyframe_scale

    def recording(self, index, points_cam, xy, earlier=None):
        s, n = policy_scale(self, index, points_cam, xy, earlier)
        img = self.image_of(index)
        depth, _ = self._network(img)
        H, W = img.shape[:2]
        h, w = depth.shape
        uv = np.stack([w / W * (xy[:, 0] + 0.5) - 0.5, h / H * (xy[:, 1] + 0.5) - 0.5], axis=1)
        if args.reference == "dense":
            ref, top = seq.dense_depth(index, cam), 80.0
        else:
            ref = stereo_depth(seq.image(index, 0), seq.image(index, 1), float(K[0, 0]), B)
            top = STEREO_MAX_DEPTH_M
        px = np.clip(np.round(xy).astype(int), 0, [W - 1, H - 1])
        st = ref[px[:, 1], px[:, 0]]
        ok = (st > 3) & (st < top)
        if s is None or ok.sum() < 10:
            return s, n
        true_scale = float(np.median(st[ok] / points_cam[ok, 2]))
        ratio = {"bilinear": depth_scale.sample_bilinear(depth, uv)}
        for k in (3, 5):
            ratio[f"min {k}x{k}"] = depth_scale.sample_bilinear(cv2.erode(depth, np.ones((k, k), np.uint8)), uv)
        row = {"keyframe": index, "policy": s, "landmarks": int(ok.sum()), "true": true_scale,
               **{k: float(np.nanmedian(v[ok] / st[ok])) for k, v in ratio.items()}}
        if args.reference == "dense":
            for lo, hi in bands:
                b = ok & (st >= lo) & (st < hi)
                net = ratio["bilinear"][b] / st[b]
                row[f"net {lo}-{hi} m"] = float(np.nanmedian(net)) if b.sum() >= 5 else np.nan
                row[f"map {lo}-{hi} m"] = (float(np.median(true_scale * points_cam[b, 2] / st[b]))
                                           if b.sum() >= 5 else np.nan)
                row[f"n {lo}-{hi} m"] = int(b.sum())
            if seq.has_dynamic_masks(cam):  # landmarks on moving cars, and the map's depth there
                moving = ok & (seq.dynamic_mask(index, cam)[px[:, 1], px[:, 0]] > 0)
                row["moving"] = int(moving.sum())
                row["map, moving"] = (float(np.median(true_scale * points_cam[moving, 2] / st[moving]))
                                      if moving.sum() >= 5 else np.nan)
                still = ok & ~moving & (st < 40)
                row["map, static < 40 m"] = (float(np.median(true_scale * points_cam[still, 2]
                                                             / st[still]))
                                             if still.sum() >= 5 else np.nan)
        rows.append(row)
        return s, n

    depth_scale.DepthScaler.keyframe_scale = recording
    traj = get_pose_source("orb-mono", scale_policy="depth", camera=cam,
                           depth_scale={"checkpoint": args.checkpoint,
                                        "points": "landmarks"}).estimate(seq, progress=False)
    keys = [k for k in rows[0] if k not in ("keyframe", "policy", "landmarks", "true")]
    print(f"{args.checkpoint} on {args.sequence}: final scale {traj.info.get('scale'):.3f} m/unit")
    ref = args.reference
    heads = [k if k.startswith(("map", "n ", "moving")) else f"network / {ref}, {k}" for k in keys]
    print(f"| keyframe | policy scale | true scale ({ref}) | landmarks with {ref} | "
          + " | ".join(heads) + " |")
    print("|---|---|---|---|" + "---|" * len(keys))
    for r in rows:
        print(f"| {r['keyframe']} | {r['policy']:.3f} | {r['true']:.3f} | {r['landmarks']} | "
              + " | ".join(f"{r[k]:.3f}" for k in keys) + " |")
    print("| median | {:.3f} | {:.3f} | | ".format(np.median([r["policy"] for r in rows]),
                                                 np.median([r["true"] for r in rows]))
          + " | ".join(f"{np.nanmedian([r[k] for r in rows]):.3f}" for k in keys) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
