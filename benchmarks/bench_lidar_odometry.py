"""kiss-icp with the road's returns kept or dropped (`ground`), on the sequences with scans.

- the real KITTI raw excerpt (56 front-half scans, stop-and-go, no ground truth): path length
  against the camera + LiDAR reference (pipeline/evaluation/lidar_reference.py);
- the synthetic streets of seeds 4300 / 4301 (cache/synth, as `afmap table` makes them);
- synthetic traffic and highway scenes (configs/synth_traffic.yaml, synth_highway.yaml with
  the 64-beam scanner on), generated once into --cache: the choosing seed 901 and the
  held-out 905 / 906 by default.

Per sequence and setting: path, scale error and SE(3) ATE against the reference, the largest
pitch and roll error against the ground truth (degrees, camera axes), frames/s of
`PoseSource.estimate` (scan reading included), lost frames.

    .venv/bin/python benchmarks/bench_lidar_odometry.py [--seeds 901 905 906] [--only NAME ...]
"""
from __future__ import annotations

import argparse
import sys
import time
import warnings
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from slam_adapters.metrics import ate, scale_error  # noqa: E402
from slam_adapters.registry import get_pose_source  # noqa: E402
from slam_adapters.trajectory import PoseStatus  # noqa: E402

RAW = ROOT.parent / "shared" / "data" / "kitti_raw" / "2011_09_26" / "2011_09_26_drive_0000_sync"


def sequences(cache: Path, seeds: list[int], only: list[str] | None):
    from configs.loading import load
    from configs.synth import SynthConfig
    from pipeline.data.sequence_spec import open_sequence
    from pipeline.data.synth import generate_sequence

    items = [("KITTI raw 0000", lambda: open_sequence(str(RAW), progress=False) if RAW.is_dir() else None)]
    for s in (4300, 4301):
        path = ROOT / "cache" / "synth" / f"seed{s}_1241x376_f100_all" / "sequences" / "00"
        items.append((f"synthetic street {s}",
                      lambda p=path: open_sequence(str(p), progress=False) if p.is_dir() else None))
    for kind in ("traffic", "highway"):
        for s in seeds:
            def make(kind=kind, s=s):
                cfg = load(SynthConfig, ROOT / "configs" / f"synth_{kind}.yaml",
                           {"seed": s, "lidar": True, "cameras": [0]})
                return generate_sequence(cfg, cache, f"{kind}_{s}", progress=False)
            items.append((f"synthetic {kind} {s}", make))
    for name, make in items:
        if only and not any(o in name for o in only):
            continue
        seq = make()
        if seq is None:
            print(f"skipped {name}: not found", file=sys.stderr)
            continue
        yield name, seq


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--cache", type=Path, default=ROOT / "runs" / "bench_lidar")
    ap.add_argument("--seeds", type=int, nargs="+", default=[901, 905, 906])
    ap.add_argument("--only", nargs="+", help="sequences whose name contains one of these")
    ap.add_argument("--ground", nargs="+", default=["keep", "drop", "split"],
                    choices=["keep", "drop", "split"], help="kiss-icp ground settings to run")
    args = ap.parse_args()
    warnings.simplefilter("ignore")
    print("| sequence | ground | path | reference path | scale error | ATE SE(3) | largest pitch / roll "
          "error | frames/s | lost |\n|---|---|---|---|---|---|---|---|---|")
    for name, seq in sequences(args.cache, args.seeds, args.only):
        if seq.gt_poses is not None:
            ref = seq.gt_poses
        else:
            from pipeline.evaluation.lidar_reference import lidar_pnp_reference
            ref = lidar_pnp_reference(seq)
        ref_path = float(np.linalg.norm(np.diff(ref[:, :3, 3], axis=0), axis=1).sum())
        for mode in args.ground:
            t = time.perf_counter()
            traj = get_pose_source("kiss-icp", ground=mode).estimate(seq, progress=False)
            fps = len(seq) / (time.perf_counter() - t)
            path = float(np.linalg.norm(np.diff(traj.poses[:, :3, 3], axis=0), axis=1).sum())
            err = scale_error(traj.poses, ref)["percent"]
            a = ate(traj, ref, align="se3").rmse
            label = "camera + LiDAR PnP" if seq.gt_poses is None else "ground truth"
            pr = "-"
            if seq.gt_poses is not None:
                import cv2
                e = np.degrees(np.abs(np.array([cv2.Rodrigues(g[:3, :3].T @ p[:3, :3])[0].ravel()
                                                for g, p in zip(seq.gt_poses, traj.poses)])))
                pr = f"{e[:, 0].max():.2f} / {e[:, 2].max():.2f}"  # about x (pitch), z (roll)
            print(f"| {name} | {mode} | {path:.2f} m | {ref_path:.2f} m ({label}) | {err:+.1f} % | "
                  f"{a:.3f} m | {pr} | {fps:.1f} | {traj.count(PoseStatus.LOST)} |", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
