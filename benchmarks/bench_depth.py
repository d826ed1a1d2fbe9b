"""The shipped depth stage at each inference size: what a frame costs, and what accuracy it gives.

The question it answers: per inference size, what the per-frame depth stage of the shipped
checkpoint (the sequence estimator, features reused across windows, as `afmap depth` and a
mapping run use it) costs, split into the network and the steps after it, and (--accuracy)
how accurate its depth is, which is how the inference size was chosen. The network alone
(random weights, any preset or input size, its GFLOPs, reuse against whole-window and the
release's path, against the CPU's FLOP floor) is benchmarks/bench_afnet.py's question.

Default mode: for each inference size it runs the command's engine (`pipeline.mapping.
depth_export.SequenceDepthExport`, the code `afmap depth --sequence` runs) over the first
frames of a sequence and splits each frame's time into:

- network:        AFNet on the frame's window (each frame encoded once, as in a mapping run);
- upsample+write: the depth upsampled bilinearly to the image's full resolution and
                  written as a 16-bit KITTI PNG;
- evaluation:     LiDAR projected at full resolution, the PNG read back, and the KITTI
                  protocol raw + median-scaled and the AFNet protocol scored on it.

Beside it, "net-res eval" times what scoring cost before full-resolution evaluation:
LiDAR projected at the network's size and the network's depth scored there (one
protocol). Ratios say what the full-resolution path costs on top of the network.

The sequence is the KITTI raw excerpt (1242x375, real LiDAR) when ../shared has it,
else a synthetic sequence at 1242x375. Poses come from one kiss-icp run (raw) or the
ground truth (synthetic), computed once and given to every size as a trajectory file,
so pose estimation is not in the per-frame figures. The fp32 matmul peak of the CPU
is measured in the same run (benchmarks/peak.py), before and after.

--eval-only: only the CPU time of the steps after the network (no AFNet runs).

--accuracy (issue 17; until issue 39 benchmarks/bench_inference_size.py): the inference
size as a measured choice. The checkpoint (trained at 320x96) is run at each size on
- the held-back real KITTI raw frames 40-55 (kiss-icp poses; KITTI protocol at the
  image's full resolution: pipeline.experiments.real_frames), and
- held-out synthetic worlds 4000/4001 rendered at 640x192 (40 frames, ground-truth
  poses; each size's depth upsampled to 640x192 and scored with the AFNet protocol
  against the dense depth there), so both sizes see the same images and ground truth.
Time per frame is the network's (SequenceDepthEstimator.estimate, features reused across
windows), with 2 torch threads unless --threads says otherwise, and the CPU's fp32
matmul peak measured in the same run (before the sizes). --frames does not apply (the
frames above are fixed). Prints a Markdown table, each row also as it is done.

Usage (from the repo root):
    .venv/bin/python benchmarks/bench_depth.py                      # 320x96 640x192, 12 frames
    .venv/bin/python benchmarks/bench_depth.py --sizes 320x96 640x192 1216x352 --frames 8
    .venv/bin/python benchmarks/bench_depth.py --eval-only --frames 8
    .venv/bin/python benchmarks/bench_depth.py --accuracy           # 320x96 640x192
"""
from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from afmap_core.geometry import lidar_depth, scale_intrinsics  # noqa: E402
from afnet.checkpoint import load_checkpoint, load_depth_model  # noqa: E402
from afnet.sequence import SequenceDepthEstimator  # noqa: E402
from benchmarks.peak import matmul_peak_gflops  # noqa: E402
from configs.loading import load  # noqa: E402
from configs.model import BRANCHES  # noqa: E402
from configs.run import RunConfig  # noqa: E402
from configs.synth import SynthConfig, parse_size  # noqa: E402
from pipeline.data.sequence_spec import open_sequence  # noqa: E402
from pipeline.evaluation.depth_metrics import (AFNET_PROTOCOL, KITTI_PROTOCOL,  # noqa: E402
                                               depth_metrics, mean_metrics, to_image_size)
from pipeline.experiments.real_frames import DEFAULT_DRIVE, score_real  # noqa: E402
from pipeline.mapping.depth_export import SequenceDepthExport  # noqa: E402

RAW = REPO.parent / "shared" / "data" / "kitti_raw" / "2011_09_26" / "2011_09_26_drive_0000_sync"


def open_bench_sequence(work: Path):
    from pipeline.data.synth import generate_sequence

    if RAW.is_dir():
        return open_sequence(str(RAW), progress=False), "kiss-icp", f"KITTI raw excerpt {RAW.name}"
    seq = generate_sequence(SynthConfig(seed=7, frames=16, width=1242, height=375), work / "synth",
                            "00", progress=False)
    return seq, "gt", "synthetic seed 7 at 1242x375 (../shared absent)"


def poses_file(seq, source: str, work: Path) -> Path:
    from slam_adapters.registry import get_pose_source

    t0 = time.perf_counter()
    traj = get_pose_source(source).estimate(seq, progress=False)
    path = work / "poses.txt"
    traj.write_kitti(path)
    print(f"poses: {source} on {len(seq)} frames in {time.perf_counter() - t0:.1f} s "
          "(once, not in the figures below)", file=sys.stderr)
    return path


def net_res_eval_seconds(seq, cam: int, size: tuple[int, int], frames: int, depth_shape) -> float:
    """Per-frame cost of the old path: LiDAR at the network's size, one protocol."""
    W, H = seq.image_size(cam)
    K = scale_intrinsics(seq.calib.K(cam), size[0] / W, size[1] / H)
    T = seq.calib.T_cam_velo(cam)
    pred = np.full(depth_shape, 10.0, np.float32)
    t0 = time.perf_counter()
    for t in range(frames):
        gt = lidar_depth(seq.scan(t), T, K, size)
        depth_metrics(pred, gt, KITTI_PROTOCOL)
    return (time.perf_counter() - t0) / frames


def eval_cpu_seconds(seq, cam: int, size: tuple[int, int], frames: int, work: Path) -> dict:
    """CPU seconds per frame (process time: single-threaded numpy, no waiting counted) of the
    full-resolution path after the network, and of the old network-size scoring."""
    from afmap_core import kitti_io
    from pipeline.evaluation.frame_scoring import FrameScorer

    W, H = seq.image_size(cam)
    K, T = seq.calib.K(cam), seq.calib.T_cam_velo(cam)
    pred = np.tile(np.linspace(5, 40, size[0], dtype=np.float32), (size[1], 1))
    scorer = FrameScorer(KITTI_PROTOCOL)
    out = {"upsample_write": 0.0, "evaluation": 0.0}
    for t in range(frames):
        c0 = time.process_time()
        full = to_image_size(pred, (W, H))
        kitti_io.write_depth_png(work / "eval.png", full)
        c1 = time.process_time()
        gt = lidar_depth(seq.scan(t), T, K, (W, H))
        scorer.score(t, "x", kitti_io.read_depth_png(work / "eval.png"), gt)
        c2 = time.process_time()
        out["upsample_write"] += c1 - c0
        out["evaluation"] += c2 - c1
    Ks = scale_intrinsics(K, size[0] / W, size[1] / H)
    c0 = time.process_time()
    for t in range(frames):
        depth_metrics(pred, lidar_depth(seq.scan(t), T, Ks, size), KITTI_PROTOCOL)
    out["net_res_eval"] = time.process_time() - c0
    return {k: v / frames for k, v in out.items()}


def bench_size(cfg: RunConfig, seq, model, size, frames: int, work: Path) -> dict:
    out = work / f"out_{size[0]}x{size[1]}"
    export = SequenceDepthExport(cfg.model_copy(update={"last_frame": frames - 1}), seq, model,
                                 out, size, progress=False)
    cpu0, wall0 = time.process_time(), time.perf_counter()
    summary = export.run()
    cpu, wall = time.process_time() - cpu0, time.perf_counter() - wall0
    s = summary.seconds
    n = summary.frames
    # The first frame also encodes its sources; per frame is the mean over the frames.
    res = {"size": size, "frames": n, "network": s["network"] / n,
           "upsample_write": s["upsample_write"] / n, "evaluation": s["evaluation"] / n,
           "abs_rel": summary.metrics["kitti"]["abs_rel"] if summary.metrics else float("nan"),
           # CPU seconds this process got per frame, and cores it used on average: on shared
           # cores the wall times above include waiting for them.
           "cpu_per_frame": cpu / n, "cores_used": cpu / wall}
    res["cpu"] = eval_cpu_seconds(seq, cfg.depth.camera, size, n, work)
    res["net_res_eval"] = net_res_eval_seconds(seq, cfg.depth.camera, size, n,
                                               (size[1], size[0]))
    return res


def report(results: list[dict], peaks: list[float], command: str, what: str) -> str:
    lines = [f"Command: `{command}`", "",
             f"Sequence: {what}. Threads: {torch.get_num_threads()}, torch {torch.__version__}; "
             f"measured fp32 sgemm peak {max(peaks):.0f} GFLOP/s (before {peaks[0]:.0f}, after "
             f"{peaks[1]:.0f}).", "",
             "| inference size | frames | network s/frame | upsample+write s/frame | "
             "full-res eval s/frame | net-res eval s/frame | full-res extra / network | "
             "frames/s (all) | frames/s (no eval) | CPU s/frame (all) | cores used | "
             "AbsRel (KITTI, raw) |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    base = results[0]["network"]
    for r in results:
        extra = r["upsample_write"] + r["evaluation"]
        total = r["network"] + extra
        lines.append(
            f"| {r['size'][0]}x{r['size'][1]} | {r['frames']} | {r['network']:.3f} | "
            f"{r['upsample_write']:.3f} | {r['evaluation']:.3f} | {r['net_res_eval']:.3f} | "
            f"{extra / r['network']:.2f} | {1 / total:.2f} | "
            f"{1 / (r['network'] + r['upsample_write']):.2f} | {r['cpu_per_frame']:.3f} | "
            f"{r['cores_used']:.2f} | {r['abs_rel']:.4f} |")
    lines.append("")
    for r in results[1:]:
        lines.append(f"- network time {r['size'][0]}x{r['size'][1]} / "
                     f"{results[0]['size'][0]}x{results[0]['size'][1]}: "
                     f"{r['network'] / base:.2f}x for {r['size'][0] * r['size'][1] / (results[0]['size'][0] * results[0]['size'][1]):.0f}x the pixels")
    for r in results:
        c = r["cpu"]
        lines.append(f"- {r['size'][0]}x{r['size'][1]} CPU time (process time, no waiting): "
                     f"upsample+write {c['upsample_write']:.3f} s, full-res eval "
                     f"{c['evaluation']:.3f} s, net-res eval {c['net_res_eval']:.3f} s per frame")
    for r in results:
        lines.append(f"- {r['size'][0]}x{r['size'][1]}: full-resolution evaluation "
                     f"{r['evaluation']:.3f} s vs {r['net_res_eval']:.3f} s at network size "
                     f"({r['evaluation'] / max(r['net_res_eval'], 1e-9):.1f}x)")
    return "\n".join(lines)


SHIPPED_CHECKPOINT = REPO / "checkpoints" / "afnet_cpu.pt"


def synthetic_accuracy(model, size: tuple[int, int]) -> tuple[dict, float]:
    """--accuracy on the held-out synthetic worlds 4000/4001 (40 frames at 640x192, ground-truth
    poses) -> (AbsRel per branch over both worlds, network seconds per frame)."""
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


def accuracy(sizes: list[tuple[int, int]], checkpoint: Path) -> str:
    """--accuracy: the table of accuracy (real held-back frames, synthetic worlds) and network
    time per frame at each size; each row is also printed as it is done."""
    peak = matmul_peak_gflops()
    model, _ = load_checkpoint(checkpoint)
    lines = [f"fp32 matmul peak measured in this run: {peak:.0f} GFLOP/s", "",
             "| size | real fused AbsRel / a1 | real single | real multi | synthetic fused | synthetic single "
             "| synthetic multi | s / frame (synthetic) | frames/s |", "|---|---|---|---|---|---|---|---|---|"]
    for size in sizes:
        real = score_real(model, DEFAULT_DRIVE, 40, 56, size=size) if DEFAULT_DRIVE.is_dir() else None
        syn, spf = synthetic_accuracy(model, size)
        cells = ([f"{real['fuse']['raw']['abs_rel']:.3f} / {real['fuse']['raw']['a1']:.3f}",
                  f"{real['single']['raw']['abs_rel']:.3f}", f"{real['multi']['raw']['abs_rel']:.3f}"]
                 if real else ["-", "-", "-"])
        lines.append(f"| {size[0]}x{size[1]} | " + " | ".join(cells) + f" | {syn['fuse']:.4f} | {syn['single']:.4f} "
                     f"| {syn['multi']:.4f} | {spf:.3f} | {1 / spf:.1f} |")
        print(lines[-1], flush=True)
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], epilog=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sizes", nargs="+", default=["320x96", "640x192"],
                        help="inference sizes WxH, multiples of 32 (default 320x96 640x192)")
    parser.add_argument("--frames", type=int, default=12,
                        help="frames timed per size (default 12; not with --accuracy)")
    parser.add_argument("--checkpoint", default=None, help="default: the shipped checkpoint")
    parser.add_argument("--threads", type=int, default=0,
                        help="torch threads (0: torch's default, 2 with --accuracy)")
    mode = parser.add_mutually_exclusive_group()
    mode.add_argument("--eval-only", action="store_true",
                      help="only the CPU time of the steps after the network (no AFNet runs)")
    mode.add_argument("--accuracy", action="store_true",
                      help="accuracy (held-back real frames, held-out synthetic worlds) and network "
                           "time per frame at each size (was bench_inference_size.py)")
    args = parser.parse_args(argv)
    if args.accuracy:
        torch.set_num_threads(args.threads or 2)
        print(accuracy([parse_size(text) for text in args.sizes],
                       Path(args.checkpoint) if args.checkpoint else SHIPPED_CHECKPOINT))
        return
    if args.eval_only:
        with tempfile.TemporaryDirectory() as tmp:
            seq, _, what = open_bench_sequence(Path(tmp))
            print(f"Sequence: {what}")
            for text in args.sizes:
                c = eval_cpu_seconds(seq, 2, parse_size(text),
                                     min(args.frames, len(seq)), Path(tmp))
                print(f"{text}: CPU s/frame upsample+write {c['upsample_write']:.4f}, full-res "
                      f"eval {c['evaluation']:.4f}, net-res eval {c['net_res_eval']:.4f}")
        return
    if args.threads:
        torch.set_num_threads(args.threads)
    peaks = [matmul_peak_gflops()]
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        seq, source, what = open_bench_sequence(work)
        cfg = load(RunConfig, None, {"depth.device": "cpu", **(
            {"depth.checkpoint": args.checkpoint} if args.checkpoint else {})})
        cfg = cfg.model_copy(update={"poses": f"file:{poses_file(seq, source, work)}"})
        model = load_depth_model(cfg.depth, torch.device("cpu"))
        results = []
        for text in args.sizes:
            size = parse_size(text)
            t0 = time.perf_counter()
            results.append(bench_size(cfg, seq, model, size, min(args.frames, len(seq)), work))
            print(f"{text}: {time.perf_counter() - t0:.1f} s", file=sys.stderr)
    peaks.append(matmul_peak_gflops())
    command = " ".join([".venv/bin/python", "benchmarks/bench_depth.py",
                        *(sys.argv[1:] if argv is None else argv)])
    print(report(results, peaks, command, what))


if __name__ == "__main__":
    main()
