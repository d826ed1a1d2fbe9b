"""Frames/s and peak GPU memory of the released AFNet architecture on a CUDA GPU.

The released architecture (configs/afnet_official.yaml: ConvNeXt-T, 96 hypotheses, rule
fusion) at its 352x1216, random weights (speed does not depend on them), one window of
three views a frame, two ways:

- window: `AFNet.forward` on the window (all three images encoded), as the released
  evaluation runs each frame;
- reuse:  one new frame encoded, the window decoded from cached features (what
  `afnet.sequence.SequenceDepthEstimator` does per frame of a sequence);
- reuse-bB: the same for B frames a call, their B windows decoded as one batch
  (`SequenceDepthEstimator.estimate_batch`, `afmap eval --batch B`; --batch, default 4);

each in fp32 (TF32 off) and under `torch.autocast` (fp16), with the peak GPU memory of
each. Without CUDA it says so and exits 0.

Usage:
    .venv/bin/python benchmarks/bench_gpu.py [--iters 50] [--warmup 10] [--batch 4] [--out FILE.json]
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from afnet.features import FrameFeatures  # noqa: E402
from afnet.model import AFNet  # noqa: E402
from afnet.synthetic import synthetic_window  # noqa: E402
from configs.model import load_preset  # noqa: E402


def measure(step, device: torch.device, iters: int, warmup: int, frames: int = 1) -> dict:
    """frames/s (`frames` windows a call) and peak memory of `step` on `device`."""
    for _ in range(warmup):
        step()
    cuda = device.type == "cuda"
    if cuda:
        torch.cuda.synchronize(device)
        torch.cuda.reset_peak_memory_stats(device)
    t0 = time.perf_counter()
    for _ in range(iters):
        step()
    if cuda:
        torch.cuda.synchronize(device)
    seconds = time.perf_counter() - t0
    peak = torch.cuda.max_memory_allocated(device) / 2**20 if cuda else float("nan")
    return {"frames_per_s": frames * iters / seconds,
            "ms_per_frame": 1000 * seconds / (frames * iters), "peak_mib": peak}


PRECISIONS = ("fp32", "autocast-fp16")
#: The autocast dtype of each precision name ("fp32": none).
AUTOCAST = {"autocast-fp16": torch.float16, "autocast-bf16": torch.bfloat16}


def bench(device: torch.device, iters: int, warmup: int, size=None, batch: int = 4,
          precisions: tuple[str, ...] = PRECISIONS) -> list[dict]:
    """The rows of every path and precision: path, precision, size, frames_per_s,
    ms_per_frame, peak_mib (NaN off CUDA), or error (an op the precision lacks)."""
    config = load_preset("official")
    height, width = size or (config.height, config.width)
    model = AFNet(config).eval().to(device)
    images, K, E = (t.to(device) for t in synthetic_window(height, width))
    with torch.inference_mode():
        feats = model.encode(images[0])
        views = [feats.select(i) for i in range(3)]
        # B windows of the same three views: B frames a call, each one's new frame encoded.
        images_b, K_b, E_b = (x.expand(batch, *x.shape[1:]) for x in (images, K, E))
        views_b = [FrameFeatures.cat([v] * batch) for v in views]
    steps = {"window": (lambda: model(images, K, E), 1),
             "reuse": (lambda: (model.encode(images[0, :1]),
                                model.forward_with_features(images, K, E, views)), 1),
             f"reuse-b{batch}": (lambda: (model.encode(images_b[:, 0]),
                                         model.forward_with_features(images_b, K_b, E_b, views_b)),
                                 batch)}
    rows = []
    for precision in precisions:
        for name, (step, frames) in steps.items():
            dtype = AUTOCAST.get(precision)
            row = {"path": name, "precision": precision, "size": f"{height}x{width}"}
            try:
                with torch.inference_mode(), torch.autocast(device.type, dtype or torch.float16,
                                                            enabled=dtype is not None):
                    row.update(measure(step, device, iters, warmup, frames))
            except RuntimeError as exc:  # an op without an fp16 kernel: say so, go on
                row["error"] = " ".join(str(exc).split())[:200]
            rows.append(row)
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--iters", type=int, default=50)
    ap.add_argument("--warmup", type=int, default=10)
    ap.add_argument("--batch", type=int, default=4, help="frames a call of the batched path")
    ap.add_argument("--out", help="write the rows as JSON here too")
    args = ap.parse_args(argv)
    if not torch.cuda.is_available():
        print(f"bench_gpu: needs CUDA (torch {torch.__version__} sees no GPU here); nothing "
              "measured")
        return 0
    torch.backends.cuda.matmul.allow_tf32 = False
    torch.backends.cudnn.allow_tf32 = False
    torch.backends.cudnn.benchmark = True
    device = torch.device("cuda")
    rows = bench(device, args.iters, args.warmup, batch=args.batch)
    print(f"{torch.cuda.get_device_name(device)}, torch {torch.__version__}, released "
          f"architecture (configs/afnet_official.yaml), {args.iters} frames after "
          f"{args.warmup} warm-up")
    print(f"{'path':9s} {'precision':14s} {'size':9s} {'frames/s':>9s} {'ms/frame':>9s} "
          f"{'peak MiB':>9s}")
    for r in rows:
        if "error" in r:
            print(f"{r['path']:9s} {r['precision']:14s} {r['size']:9s} failed: {r['error']}")
        else:
            print(f"{r['path']:9s} {r['precision']:14s} {r['size']:9s} {r['frames_per_s']:9.2f} "
                  f"{r['ms_per_frame']:9.1f} {r['peak_mib']:9.0f}")
    if args.out:
        Path(args.out).write_text(json.dumps(rows, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
