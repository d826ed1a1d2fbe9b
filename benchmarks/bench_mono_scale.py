"""orb-mono's metric scale without ground truth (issue 20): `scale_policy: depth` (the
network's single-view depth against the map's, at dense flow points or the landmarks:
`--depth-option points=landmarks`) beside `ground-height`, unaligned.

    nice -n 19 .venv/bin/python benchmarks/bench_mono_scale.py [--only NAME ...] [--checkpoint PT]

For each sequence and policy: ATE after Sim(3) (what the printed figures used to be),
ATE after SE(3) (no scale fit) and the unaligned scale error (path length over the
reference's) and end-point drift (no alignment at all), lost / recovered frames, frames/s,
and the policy's final scale. References: the ground truth (KITTI odometry, synthetic);
on the KITTI raw excerpt, which has no oxts/ (no ground truth) and camera 2 only,
kiss-icp's trajectory (`ground: split`, its default; `keep`, the library's own way, 24 %
short there; `drop`, which agrees with the next within 2 %) and a camera + LiDAR reference
this script computes
(`lidar_pnp_reference`: the LiDAR depth of corners tracked over 2 frames, PnP-RANSAC,
chained) since the two disagree.

Synthetic sequences are held out: highway / traffic seeds 905-908 (configs/synth_*.yaml,
made by `bench_poses.py --scenes` under runs/bench_poses/) and the streets of seeds 4300,
4301 (cache/synth, as `afmap table --sequences synth:4300:100` makes them); the depth
policy's rules were chosen on highway / traffic seeds 901, 903 and a street of seed 3.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from pipeline.evaluation.lidar_reference import lidar_pnp_reference  # noqa: E402
from slam_adapters.metrics import ate, drift, scale_error  # noqa: E402
from slam_adapters.registry import get_pose_source  # noqa: E402
from slam_adapters.trajectory import PoseStatus  # noqa: E402

SHARED = ROOT.parent / "shared" / "data"
RAW = SHARED / "kitti_raw" / "2011_09_26" / "2011_09_26_drive_0000_sync"


def sequences(only: list[str] | None, seeds=(905, 906, 907, 908)):
    from pipeline.data.sequence_spec import open_sequence

    items = [("KITTI 06 (0-50)", SHARED / "kitti_odometry" / "sequences" / "06"),
             ("KITTI 00 (0-5)", SHARED / "kitti_odometry" / "sequences" / "00"),
             ("KITTI raw 0000 (cam 2)", RAW)]
    for kind in ("highway", "traffic"):
        items += [(f"synthetic {kind} {s}", ROOT / "runs" / "bench_poses" / "sequences"
                   / f"{kind}_{s}") for s in seeds]
    items += [(f"synthetic street {s}", ROOT / "cache" / "synth" / f"seed{s}_1241x376_f100_all"
               / "sequences" / "00") for s in (4300, 4301)]
    for name, path in items:
        if only and not any(o in name for o in only):
            continue
        if not path.is_dir():
            print(f"skipped {name}: {path} is missing", file=sys.stderr)
            continue
        yield name, open_sequence(str(path), progress=False)


def score(traj, ref: np.ndarray) -> dict:
    return {"sim3": ate(traj, ref, align="sim3").rmse, "se3": ate(traj, ref, align="se3").rmse,
            "scale": scale_error(traj.poses, ref)["percent"],
            "drift": drift(traj.poses, ref)["translation_percent"],
            "path": float(np.linalg.norm(np.diff(ref[:, :3, 3], axis=0), axis=1).sum())}


POLICIES = [("ground-height", {"scale_policy": "ground-height"}),
            ("depth", {"scale_policy": "depth"})]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--only", nargs="+", help="sequences whose name contains one of these")
    ap.add_argument("--threads", type=int, default=1,
                    help="depth_scale.threads (torch threads of the network; default 1)")
    ap.add_argument("--checkpoint", default=None,
                    help="the depth policy's network (depth_scale.checkpoint; default the shipped one)")
    ap.add_argument("--depth-option", nargs="+", default=[], metavar="KEY=VALUE",
                    help="further depth_scale options, e.g. min_corner_ratio=0")
    ap.add_argument("--mono-option", nargs="+", default=[], metavar="KEY=VALUE",
                    help="further orb-mono options, e.g. min_corner_ratio=0.1")
    ap.add_argument("--policies", nargs="+", default=[p for p, _ in POLICIES],
                    choices=[p for p, _ in POLICIES])
    ap.add_argument("--synthetic-seeds", nargs="+", type=int, default=[905, 906, 907, 908],
                    help="highway / traffic seeds (default the held-out 905-908; the policies' "
                         "options were chosen on 901 and 903)")
    args = ap.parse_args()
    print("| sequence | reference | policy | reference path | ATE Sim(3) | ATE SE(3), no scale | "
          "scale error | end drift, unaligned | lost / recovered | frames/s | scale (m/unit), "
          "keyframe estimates |\n|---|---|---|---|---|---|---|---|---|---|---|")
    for name, seq in sequences(args.only, args.synthetic_seeds):
        refs = []
        if seq.gt_poses is not None:
            refs.append(("ground truth", seq.gt_poses))
        else:
            for ground, label in (("split", "kiss-icp (split, the default)"),
                                  ("keep", "kiss-icp, road kept"),
                                  ("drop", "kiss-icp, road dropped")):
                kiss = get_pose_source("kiss-icp", ground=ground).estimate(seq, progress=False)
                refs.append((label, kiss.poses))
            refs.append(("camera+LiDAR PnP", lidar_pnp_reference(seq)))
        for label, opts in POLICIES:
            if label not in args.policies:
                continue
            if label == "depth":
                ds = {"threads": args.threads}
                if args.checkpoint:
                    ds["checkpoint"] = args.checkpoint
                for kv in args.depth_option:
                    k, v = kv.split("=", 1)
                    ds[k] = yaml.safe_load(v)
                opts = {**opts, "depth_scale": ds}
            for kv in args.mono_option:
                k, v = kv.split("=", 1)
                opts = {**opts, k: yaml.safe_load(v)}
            t = time.perf_counter()
            try:
                traj = get_pose_source("orb-mono", **opts).estimate(seq, progress=False)
            except Exception as exc:  # e.g. too short to initialise
                print(f"| {name} | | {label} | failed: {exc} |||||||", flush=True)
                continue
            fps = len(seq) / (time.perf_counter() - t)
            info = traj.info
            n_est = info.get("scale_estimates", info.get("height_estimates"))
            sc = info.get("scale")
            for ref_name, ref in refs:
                try:
                    r = score(traj, ref)
                except Exception as exc:
                    print(f"| {name} | {ref_name} | {label} | failed: {exc} |||||||", flush=True)
                    continue
                print(f"| {name} | {ref_name} | {label} | {r['path']:.1f} m | {r['sim3']:.3f} m | "
                      f"{r['se3']:.3f} m | {r['scale']:+.1f} % | {r['drift']:.1f} % | "
                      f"{traj.count(PoseStatus.LOST)} / {traj.count(PoseStatus.RECOVERED)} | "
                      f"{fps:.1f} | {'-' if sc is None else f'{sc:.3f}'}, {n_est} |", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
