"""Issue 40's CUDA checks in one command, for a session that is lent a GPU (the device tool).

The device image has torch with CUDA, numpy, OpenCV, PyYAML, typer and tqdm, but not
pydantic (our configs) nor open3d (the generator, the TSDF): so the kit carries
pydantic's wheels and a synthetic sequence made here, and the checks are those that need
neither open3d nor the network's training data:

- inference: benchmarks/bench_gpu.py's rows, the released architecture (ConvNeXt-T, 96
  planes, rule fusion) at 352x1216: window, reuse and batched reuse, fp32 / autocast
  fp16 / bf16, frames/s and peak GPU memory (the issue's target: 30 frames/s with
  autocast on one H100);
- agreement: the shipped checkpoint's depth over the kit's sequence (ground-truth poses,
  camera 2, `SequenceDepthEstimator`) on the GPU in fp32 against the CPU's fp32, and under
  autocast fp16 / bf16 against the GPU's fp32: median and max |difference| in metres
  (the issue's bound: autocast within 1e-2 m median of fp32); the released architecture
  (random weights) at 352x1216 the same way;
- sequence: the depth stage of a run over the kit's sequence (images read and resized,
  each frame encoded once), shipped checkpoint and released architecture, one window a
  call and four (`estimate_batch`, afmap eval --batch 4), frames/s;
- training: the released architecture at 352x1216, batch 3 (the release's), AdamW, one
  step = forward, loss, backward, step; fp32 and autocast bf16; s/step, peak GPU memory.

Writes OUT/gpu_checks.json and OUT/RESULTS_gpu.md (copy it to benchmarks/, the card named).

Here, once (a checkout with .venv; writes .gpu_kit/, ignored by git):

    .venv/bin/python benchmarks/gpu_checks.py --make-kit

On the device, one `run` with carry [".gpu_kit"]. The tracked files travel too and must
stay under 64 MiB: checkpoints/stages/*.pt (62 MB, issue 37's stage weights) go aside
first and come back after (`mkdir -p /tmp/stages && mv checkpoints/stages/*.pt /tmp/stages/`,
then `mv /tmp/stages/*.pt checkpoints/stages/`). The command:

    python3 -m pip install -q --no-index --no-deps --target /tmp/site .gpu_kit/wheels/*.whl \
      && PYTHONPATH=/tmp/site:. PYTHONUNBUFFERED=1 python3 benchmarks/gpu_checks.py --out $OUT

`--device cpu --small` runs every check here at a small size (tests/test_gpu_checks.py).
Rehearsed so under the device image's versions (CPython 3.12.1, torch 2.11.0, numpy 2.5.2,
nothing of ours installed but the kit's wheels, the stage weights aside): every check, 15 s.
"""
from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

import numpy as np
import torch

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

KIT = REPO / ".gpu_kit"
#: The wheels the device image lacks (its python is 3.12), at this checkout's versions.
WHEELS = ("pydantic", "pydantic_core", "annotated-types", "typing-inspection")
#: The kit's sequence: 12 frames of a held-out seed at KITTI's size, camera 2 only.
KIT_SEQUENCE = dict(seed=4242, frames=12, width=1241, height=376, cameras=(2,), lidar=False)
#: The released evaluation's size (H, W).
RELEASED = (352, 1216)


# ---------------------------------------------------------------- the kit (here)
def make_kit(kit: Path = KIT) -> None:
    """.gpu_kit/wheels (pydantic and its needs for CPython 3.12) and .gpu_kit/sequence."""
    from configs.synth import SynthConfig
    from pipeline.data.synth import generate_sequence
    from pipeline.training.device_stage import download_wheels

    pins = download_wheels(WHEELS, kit / "wheels")
    seq = generate_sequence(SynthConfig(**KIT_SEQUENCE), kit / "sequence", "00")
    size = sum(p.stat().st_size for p in kit.rglob("*") if p.is_file())
    print(f"kit: {kit} ({size / 2**20:.1f} MiB): {', '.join(pins)}; {seq.path}")


# ---------------------------------------------------------------- the checks
def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def _peak_mib(device: torch.device) -> float:
    return torch.cuda.max_memory_allocated(device) / 2**20 if device.type == "cuda" else float("nan")


def _reset_peak(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.reset_peak_memory_stats(device)


def _models(device: torch.device, size: tuple[int, int]):
    """{label: (model on device, inference size (W, H))}: the shipped checkpoint at its own
    size, the released architecture (random weights, seed 0) at `size` (H, W)."""
    from afnet.checkpoint import load_depth_model
    from afnet.model import AFNet
    from configs.model import load_preset
    from configs.run import DepthStageConfig

    shipped = load_depth_model(DepthStageConfig(), device)
    torch.manual_seed(0)
    released = AFNet(load_preset("official")).eval().to(device)
    return {"shipped checkpoint": (shipped, (shipped.config.width, shipped.config.height)),
            "released architecture": (released, (size[1], size[0]))}


def _depths(model, seq, size, frames: int, precision: str, batch: int = 1) -> np.ndarray:
    """(frames, h, w) fused depth of the sequence's first frames (ground-truth poses)."""
    from afnet.sequence import SequenceDepthEstimator

    est = SequenceDepthEstimator.for_camera(model, seq, 2, seq.gt_poses,
                                            frames=list(range(frames)), size=size,
                                            precision=precision)
    out = []
    for i in range(0, frames, batch):
        out += [r.d_fuse for r in est.estimate_batch(list(range(i, min(i + batch, frames))))]
    return np.stack(out)


def agreement(device: torch.device, models: dict, seq, frames: int) -> list[dict]:
    """The GPU's fp32 against the CPU's, and autocast against fp32, in metres; models:
    `_models`'."""
    rows = []
    cpu = torch.device("cpu")
    for label, (model, wh) in models.items():
        ref = _depths(model, seq, wh, frames, "fp32")
        if device.type != "cpu":
            on_cpu = _depths(model.to(cpu), seq, wh, frames, "fp32")
            model.to(device)
            rows.append(_difference(label, "fp32 (this device) vs fp32 (CPU)", ref, on_cpu))
        for precision in ("fp16", "bf16"):
            if precision == "fp16" and device.type == "cpu":
                continue  # autocast fp16 is CUDA's (afnet.precision refuses it on the CPU)
            d = _depths(model, seq, wh, frames, precision)
            rows.append(_difference(label, f"autocast {precision} vs fp32", d, ref))
    return rows


def _difference(label: str, what: str, a: np.ndarray, b: np.ndarray) -> dict:
    diff = np.abs(a.astype(np.float64) - b.astype(np.float64))
    return {"model": label, "compared": what, "size": f"{a.shape[2]}x{a.shape[1]}",
            "frames": int(a.shape[0]), "median_m": float(np.median(diff)),
            "max_m": float(diff.max()), "median_rel": float(np.median(diff / np.abs(b)))}


def sequence_rate(device: torch.device, models: dict, seq, frames: int,
                  warmup: bool = True) -> list[dict]:
    """frames/s of the depth stage over the sequence (reading and resizing included);
    models: `_models`'."""
    rows = []
    for label, (model, wh) in models.items():
        for precision in ("fp32", "fp16" if device.type == "cuda" else "bf16"):
            for batch in (1, 4):
                if warmup:
                    _depths(model, seq, wh, min(frames, 4), precision, batch)
                _sync(device)
                _reset_peak(device)
                t0 = time.perf_counter()
                _depths(model, seq, wh, frames, precision, batch)
                _sync(device)
                s = time.perf_counter() - t0
                rows.append({"model": label, "precision": precision, "batch": batch,
                             "size": f"{wh[0]}x{wh[1]}", "frames": frames,
                             "frames_per_s": frames / s, "peak_mib": _peak_mib(device)})
    return rows


def training_rate(device: torch.device, size, steps: int, batch: int = 3,
                  warmup: bool = True) -> list[dict]:
    """s/step of the released architecture (forward, loss, backward, AdamW), after one step
    untimed (warmup)."""
    from afnet.loss import afnet_loss
    from afnet.model import AFNet
    from afnet.synthetic import synthetic_window
    from configs.model import load_preset

    H, W = size
    images, K, E = (t.to(device) for t in synthetic_window(H, W))
    images, K, E = (x.expand(batch, *x.shape[1:]).contiguous() for x in (images, K, E))
    gt = torch.rand(batch, 1, H, W, device=device) * 50 + 2
    rows = []
    for precision in ("fp32", "bf16"):
        torch.manual_seed(0)
        model = AFNet(load_preset("official")).to(device).train()
        opt = torch.optim.AdamW(model.parameters(), lr=1e-4)

        def step():
            with torch.autocast(device.type, torch.bfloat16, enabled=precision == "bf16"):
                r = model(images, K, E)
            loss = afnet_loss(r, gt)
            opt.zero_grad(set_to_none=True)
            loss.total.backward()
            opt.step()
            return float(loss.total.detach())

        first = step() if warmup else None
        _sync(device)
        _reset_peak(device)
        t0 = time.perf_counter()
        for _ in range(steps):
            last = step()
        first = last if first is None else first
        _sync(device)
        s = (time.perf_counter() - t0) / steps
        rows.append({"precision": precision, "batch": batch, "size": f"{W}x{H}",
                     "s_per_step": s, "steps_per_s": 1 / s, "peak_mib": _peak_mib(device),
                     "loss_first": first, "loss_last": last})
    return rows


# ---------------------------------------------------------------- report
#: RESULTS_gpu.md's sections: (check, title, column heads, one row's cells).
SECTIONS = (
    ("inference", "Inference, released architecture (bench_gpu)",
     ("path", "precision", "size", "frames/s", "ms/frame", "peak MiB"),
     lambda r: (r["path"], r["precision"], r["size"], f"failed: {r['error']}", "", "")
     if "error" in r else (r["path"], r["precision"], r["size"], f"{r['frames_per_s']:.1f}",
                           f"{r['ms_per_frame']:.1f}", f"{r['peak_mib']:.0f}")),
    ("agreement", "Agreement (fused depth over the kit's sequence)",
     ("model", "compared", "size", "frames", "median m", "max m", "median rel"),
     lambda r: (r["model"], r["compared"], r["size"], r["frames"], f"{r['median_m']:.2e}",
                f"{r['max_m']:.2e}", f"{r['median_rel']:.2e}")),
    ("sequence", "Depth stage over the sequence (images read, each frame encoded once)",
     ("model", "precision", "windows a call", "size", "frames/s", "peak MiB"),
     lambda r: (r["model"], r["precision"], r["batch"], r["size"], f"{r['frames_per_s']:.1f}",
                f"{r['peak_mib']:.0f}")),
    ("training", "Training steps, released architecture",
     ("precision", "batch", "size", "s/step", "steps/s", "peak MiB", "loss first -> last"),
     lambda r: (r["precision"], r["batch"], r["size"], f"{r['s_per_step']:.3f}",
                f"{r['steps_per_s']:.2f}", f"{r['peak_mib']:.0f}",
                f"{r['loss_first']:.3f} -> {r['loss_last']:.3f}")),
)


def report(result: dict) -> str:
    """RESULTS_gpu.md's text of the checks' result."""
    lines = [f"# GPU figures: {result['device']}", "",
             f"`{result['command']}` (benchmarks/gpu_checks.py; torch {result['torch']}, "
             f"{result['when']})."]
    for check, title, heads, cells in SECTIONS:
        lines += ["", f"## {title}", "", "| " + " | ".join(heads) + " |",
                  "|" + "---|" * len(heads)]
        lines += ["| " + " | ".join(str(c) for c in cells(r)) + " |" for r in result[check]]
    return "\n".join(lines) + "\n"


def run_checks(device: torch.device, sequence: Path, small: bool = False) -> dict:
    from afmap_core.device import describe_device
    from afmap_core.kitti import KittiSequence
    from benchmarks.bench_gpu import bench

    size = (64, 128) if small else RELEASED
    frames = 3 if small else 12
    iters, warmup = (1, 0) if small else (30, 5)
    seq = KittiSequence(sequence)
    models = _models(device, size)
    precisions = ("fp32", "autocast-bf16") if device.type == "cpu" else \
        ("fp32", "autocast-fp16", "autocast-bf16")
    result = {"device": describe_device(device), "torch": torch.__version__,
              "python": platform.python_version(), "command": " ".join(sys.argv),
              "when": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), "small": small}
    for name, check in (
            ("inference", lambda: bench(device, iters, warmup, size=size, precisions=precisions)),
            ("agreement", lambda: agreement(device, models, seq, frames)),
            ("sequence", lambda: sequence_rate(device, models, seq, frames, warmup=not small)),
            ("training", lambda: training_rate(device, size, 1 if small else 10,
                                               warmup=not small))):
        t0 = time.perf_counter()
        result[name] = check()
        print(f"{name}: {time.perf_counter() - t0:.1f} s", flush=True)
    return result


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--make-kit", action="store_true", help="write .gpu_kit/ here and stop")
    ap.add_argument("--out", default="runs/gpu_checks", help="where the JSON and RESULTS_gpu.md go")
    ap.add_argument("--device", default="cuda", help="cuda (default), cuda:N, or cpu")
    ap.add_argument("--sequence", default=str(KIT / "sequence" / "sequences" / "00"))
    ap.add_argument("--small", action="store_true", help="64x128, 3 frames, 1 iteration")
    args = ap.parse_args(argv)
    if args.make_kit:
        make_kit()
        return 0
    if args.device.startswith("cuda") and not torch.cuda.is_available():
        print(f"gpu_checks: needs CUDA (torch {torch.__version__} sees no GPU here); "
              "--device cpu --small runs the checks on the CPU")
        return 0
    if args.device.startswith("cuda"):
        torch.backends.cuda.matmul.allow_tf32 = False
        torch.backends.cudnn.allow_tf32 = False
        torch.backends.cudnn.benchmark = True
    result = run_checks(torch.device(args.device), Path(args.sequence), args.small)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "gpu_checks.json").write_text(json.dumps(result, indent=2, default=float) + "\n")
    text = report(result)
    (out / "RESULTS_gpu.md").write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
