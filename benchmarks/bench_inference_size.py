"""Inference size as a measured choice: accuracy and time per frame at 320x96 and 640x192.

    .venv/bin/python benchmarks/bench_inference_size.py

The shipped checkpoint (trained at 320x96) is run at each size on
- the held-back real KITTI raw frames 40-55 (kiss-icp poses; KITTI protocol at the
  image's full resolution: pipeline.experiments.real_frames), and
- held-out synthetic worlds 4000/4001 rendered at 640x192 (40 frames, ground-truth
  poses; each size's depth upsampled to 640x192 and scored with the AFNet protocol
  against the dense depth there), so both sizes see the same images and ground truth.
Time per frame is the network's (SequenceDepthEstimator.estimate, features reused across
windows) on this machine's two cores, with the CPU's fp32 matmul rate measured in the
same run. Prints a Markdown table.
"""
from __future__ import annotations

import sys
import time
from pathlib import Path


REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

SIZES = ((320, 96), (640, 192))


def fp32_peak(seconds: float = 1.0) -> float:
    """GFLOP/s of a 1024^3 float32 matmul loop (the machine's practical peak)."""
    import torch

    a, b = torch.randn(1024, 1024), torch.randn(1024, 1024)
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        a @ b
        n += 1
    return 2 * 1024 ** 3 * n / (time.perf_counter() - t0) / 1e9


def synthetic(model, size: tuple[int, int]) -> tuple[dict, float]:
    """-> (AbsRel per branch over both worlds, seconds per frame)."""
    from pipeline.data.sequence_spec import open_sequence
    from afnet.sequence import SequenceDepthEstimator
    from pipeline.evaluation.depth_metrics import (
        AFNET_PROTOCOL, depth_metrics, mean_metrics, to_image_size)
    from configs.model import BRANCHES

    rows = {b: [] for b in BRANCHES}
    frames, seconds = 0, 0.0
    for seed in (4000, 4001):
        seq = open_sequence(f"synth:{seed}:40:640x192", progress=False)
        stage = SequenceDepthEstimator.for_camera(model, seq, 2, seq.gt_poses, size=size)
        for t in range(len(seq)):
            t0 = time.perf_counter()
            d = stage.estimate(t)
            seconds += time.perf_counter() - t0
            frames += 1
            gt = seq.dense_depth(t, 2)
            for b in rows:
                rows[b].append(depth_metrics(to_image_size(d.depth(b), (640, 192)), gt, AFNET_PROTOCOL))
    return {b: mean_metrics(m)["abs_rel"] for b, m in rows.items()}, seconds / frames


def main() -> int:
    import torch

    from afnet.checkpoint import load_checkpoint
    from pipeline.experiments.real_frames import DEFAULT_DRIVE, score_real

    torch.set_num_threads(2)
    peak = fp32_peak()
    model, _ = load_checkpoint(REPO / "checkpoints" / "afnet_cpu.pt")
    lines = [f"fp32 matmul peak measured in this run: {peak:.0f} GFLOP/s", "",
             "| size | real fused AbsRel / a1 | real single | real multi | synthetic fused | synthetic single "
             "| synthetic multi | s / frame (synthetic) | frames/s |", "|---|---|---|---|---|---|---|---|---|"]
    for size in SIZES:
        real = score_real(model, DEFAULT_DRIVE, 40, 56, size=size) if DEFAULT_DRIVE.is_dir() else None
        syn, spf = synthetic(model, size)
        cells = ([f"{real['fuse']['raw']['abs_rel']:.3f} / {real['fuse']['raw']['a1']:.3f}",
                  f"{real['single']['raw']['abs_rel']:.3f}", f"{real['multi']['raw']['abs_rel']:.3f}"]
                 if real else ["-", "-", "-"])
        lines.append(f"| {size[0]}x{size[1]} | " + " | ".join(cells) + f" | {syn['fuse']:.4f} | {syn['single']:.4f} "
                     f"| {syn['multi']:.4f} | {spf:.3f} | {1 / spf:.1f} |")
        print(lines[-1], flush=True)
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
