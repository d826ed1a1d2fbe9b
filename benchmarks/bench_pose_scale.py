"""AFNet-Pose under poses of the wrong scale (issue 37): orb-mono's trajectory of a held-out
synthetic world, aligned to the ground truth by Sim(3) and then made 20 % too long (every
camera centre scaled about the first, a file pose source), against the ground-truth-pose
run; fused / single / multi AbsRel (AFNet protocol, the world's dense depth, the network's
size) with the checkpoint's pose correction module on and off.

    .venv/bin/python benchmarks/bench_pose_scale.py --checkpoint X [--scale 1.2]
        [--sequences synth:4000:40:640x192 synth:4001:40:640x192] [--json OUT]

The bound: with the module on, fused AbsRel under the scaled poses within 5 % of the
ground-truth-pose run's. Without the module a multi-view branch that follows the poses
reads its depth about 20 % too far.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))


def scaled_trajectory(T_w_cam0: np.ndarray, gt: np.ndarray, scale: float) -> np.ndarray:
    """(N, 4, 4): `T_w_cam0` aligned to `gt` by Sim(3), then its camera centres moved
    `scale` times as far from the first (rotations kept)."""
    from slam_adapters.metrics import align_poses

    aligned, _ = align_poses(T_w_cam0, gt, "sim3")
    out = aligned.copy()
    out[:, :3, 3] = aligned[0, :3, 3] + scale * (aligned[:, :3, 3] - aligned[0, :3, 3])
    return out


def score(model, seq, poses: np.ndarray) -> dict:
    """Mean AbsRel per branch of every frame of camera 2 under `poses` (T_w_cam0)."""
    from afmap_core.geometry import resize_image
    from afnet.sequence import SequenceDepthEstimator
    from configs.model import BRANCHES
    from pipeline.evaluation.depth_metrics import AFNET_PROTOCOL, depth_metrics, mean_metrics
    from pipeline.evaluation.ground_truth import ground_truth_depth

    size = (model.config.width, model.config.height)
    stage = SequenceDepthEstimator.for_camera(model, seq, 2, poses)
    rows = {b: [] for b in BRANCHES}
    taken = []
    for t in range(len(seq)):
        _, K = resize_image(seq.image(t, 2), seq.calib.K(2), size)
        gt = ground_truth_depth(seq, "dense", t, 2, K, size)
        d = stage.estimate(t)
        for b in BRANCHES:
            rows[b].append(depth_metrics(d.depth(b), gt, AFNET_PROTOCOL))
        if d.pose is not None:
            taken.extend(bool(p) for p in d.pose.predicted)
    out = {b: mean_metrics(rows[b])["abs_rel"] for b in BRANCHES}
    out["predicted_share"] = float(np.mean(taken)) if taken else None
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--checkpoint", required=True)
    ap.add_argument("--scale", type=float, default=1.2)
    ap.add_argument("--sequences", nargs="+",
                    default=["synth:4000:40:640x192", "synth:4001:40:640x192"])
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    import torch

    from afnet.checkpoint import load_checkpoint
    from pipeline.data.sequence_spec import open_sequence
    from slam_adapters import get_pose_source

    torch.set_num_threads(2)
    model, _ = load_checkpoint(args.checkpoint)
    model.eval()
    print(f"checkpoint {args.checkpoint}: pose correction module "
          f"{'present' if model.has_pose_correction else 'absent'}; scale {args.scale}")
    results = {}
    t0 = time.perf_counter()
    for spec in args.sequences:
        seq = open_sequence(spec, progress=False)
        orb = get_pose_source("orb-mono").estimate(seq, progress=False).poses
        poses = {"gt": seq.gt_poses, f"orb-mono x{args.scale:g}":
                 scaled_trajectory(orb, seq.gt_poses, args.scale)}
        for name, P in poses.items():
            for module in ("on", "off") if model.has_pose_correction else ("absent",):
                if module == "off":
                    with model.pose_correction_off():
                        r = score(model, seq, P)
                else:
                    r = score(model, seq, P)
                results[f"{spec} | {name} | module {module}"] = r
                print(f"{spec:24s} {name:16s} module {module:6s} fused {r['fuse']:.4f} "
                      f"single {r['single']:.4f} multi {r['multi']:.4f} "
                      f"predicted pose taken {r['predicted_share']}", flush=True)
    for spec in args.sequences:
        for module in ("on", "off") if model.has_pose_correction else ("absent",):
            g = results[f"{spec} | gt | module {module}"]["fuse"]
            s = results[f"{spec} | orb-mono x{args.scale:g} | module {module}"]["fuse"]
            print(f"{spec}: module {module}: scaled / gt fused = {s / g:.3f} "
                  f"({'within' if abs(s / g - 1) <= 0.05 else 'outside'} 5 %)")
    print(f"{time.perf_counter() - t0:.0f} s")
    if args.json:
        args.json.write_text(json.dumps(results, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
