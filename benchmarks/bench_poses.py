"""Frames per second of every pose source, at KITTI resolution, on this machine's cores.

- orb-stereo and orb-mono on the real KITTI excerpt (sequence 06, frames 0-50, 1226 x 370);
- kiss-icp, orb-stereo and orb-mono on a synthetic street at 1241 x 376 with 64-beam scans
  (about 129k points each), generated once into --cache (a re-run reuses it).

Each source runs the whole sequence `--repeats` times through `PoseSource.estimate`
(image / scan reading included, as in a mapping run); the best run is reported (the
least disturbed by the neighbours on shared cores), with the median beside it, the CPU
seconds per frame, the load average and the trajectory's ATE (so a fast wrong answer
shows).

With `--scenes`, instead: orb-stereo's drift (end point, % of the path), path length
and lost frames on KITTI 06 and on the synthetic highway and traffic scenes
(configs/synth_highway.yaml, synth_traffic.yaml) of held-out seeds, generated once
into --cache.

Usage:
    nice .venv/bin/python benchmarks/bench_poses.py
    nice .venv/bin/python benchmarks/bench_poses.py --frames 60 --repeats 1 --no-synth
    nice .venv/bin/python benchmarks/bench_poses.py --scenes --seeds 901 902
"""
from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from afmap_core.kitti import KittiSequence  # noqa: E402
from slam_adapters.metrics import ate  # noqa: E402
from slam_adapters.registry import get_pose_source  # noqa: E402
from slam_adapters.trajectory import PoseStatus  # noqa: E402

KITTI_06 = ROOT.parent / "shared" / "data" / "kitti_odometry" / "sequences" / "06"
SOURCES_VISUAL = [("orb-stereo", {}), ("orb-mono", {"scale_policy": "ground-height"}),
                  ("orb-mono", {"scale_policy": "sim3-to-gt"})]


def synthetic_street(cache: Path, frames: int) -> KittiSequence:
    from configs.synth import SynthConfig
    from pipeline.data.synth import generate_sequence

    cfg = SynthConfig(seed=3, frames=frames, cameras=(0, 1), dense_depth=False,
                      dynamic_masks=False)
    return generate_sequence(cfg, cache, f"street_{frames}", progress=True)


def bench(seq: KittiSequence, spec: str, opts: dict, repeats: int) -> dict:
    walls, cpus, traj = [], [], None
    for _ in range(repeats):
        src = get_pose_source(spec, **opts)
        t, c = time.perf_counter(), time.process_time()
        traj = src.estimate(seq, progress=False)
        walls.append(time.perf_counter() - t)
        cpus.append(time.process_time() - c)
    n = len(seq)
    return {"fps": n / min(walls), "fps_median": n / statistics.median(walls),
            "cpu_ms": 1000 * min(cpus) / n, "ate": ate(traj, seq.gt_poses).rmse,
            "path": traj.path_length, "lost": traj.count(PoseStatus.LOST)}


def row(name: str, seq: KittiSequence, spec: str, opts: dict, r: dict) -> str:
    w, h = seq.image_size(0) if 0 in seq.cameras else (0, 0)
    label = spec + ("" if not opts else f" ({', '.join(str(v) for v in opts.values())})")
    return (f"| {label:<28} | {name:<22} | {w}x{h} | {len(seq):>4} | {r['fps']:6.1f} | "
            f"{r['fps_median']:6.1f} | {r['cpu_ms']:6.1f} | {r['ate']:.3f} m "
            f"({100 * r['ate'] / max(r['path'], 1e-9):.2f} %) | {r['lost']} |")


def scene(cache: Path, kind: str, seed: int) -> KittiSequence:
    from configs.loading import load
    from configs.synth import SynthConfig
    from pipeline.data.synth import generate_sequence

    cfg = load(SynthConfig, ROOT / "configs" / f"synth_{kind}.yaml", {"seed": seed})
    return generate_sequence(cfg, cache, f"{kind}_{seed}", progress=True)


def drift_row(name: str, seq: KittiSequence, opts: dict) -> str:
    from slam_adapters.metrics import drift, kitti_segment_errors

    src = get_pose_source("orb-stereo", **opts)
    t = time.perf_counter()
    traj = src.estimate(seq, progress=False)
    wall = time.perf_counter() - t
    d = drift(traj, seq.gt_poses)
    try:
        seg = f"{kitti_segment_errors(traj, seq.gt_poses).translation_percent:.2f} %"
    except Exception:  # shorter than 100 m
        seg = "n/a"
    speed = d["path_length_m"] / (seq.times[-1] - seq.times[0]) * 3.6
    return (f"| {name} | {len(seq)} | {d['path_length_m']:.0f} m, {speed:.0f} km/h | "
            f"{d['translation_percent']:.2f} % | {seg} | "
            f"{100 * (traj.path_length / d['path_length_m'] - 1):+.1f} % | "
            f"{traj.count(PoseStatus.LOST)} | {len(seq) / wall:.1f} |")


def scenes(args) -> int:
    opts = {}
    if args.stereo_options:
        import yaml
        opts = yaml.safe_load(args.stereo_options)
    print("| sequence | frames | path | drift | segments | path length | lost | frames/s |\n"
          "|---|---|---|---|---|---|---|---|")
    if KITTI_06.is_dir():
        print(drift_row("KITTI 06 (0-50)", KittiSequence(KITTI_06), opts), flush=True)
    for seed in args.seeds:
        for kind in ("highway", "traffic"):
            seq = scene(args.cache, kind, seed)
            print(drift_row(f"synthetic {kind}, seed {seed}", seq, opts), flush=True)
    return 0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--cache", type=Path, default=ROOT / "runs" / "bench_poses",
                    help="where the synthetic street is generated (default runs/bench_poses)")
    ap.add_argument("--frames", type=int, default=80, help="frames of the synthetic street")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--no-synth", action="store_true", help="only the real KITTI excerpt")
    ap.add_argument("--scenes", action="store_true",
                    help="orb-stereo drift on 06 and the highway / traffic scenes instead")
    ap.add_argument("--seeds", type=int, nargs="+", default=[901, 902],
                    help="held-out seeds of the scenes (default 901 902)")
    ap.add_argument("--stereo-options", metavar="YAML",
                    help="orb-stereo options as inline YAML, e.g. '{max_depth_m: 40}'")
    args = ap.parse_args()
    if args.scenes:
        return scenes(args)
    print(f"cores: {os.cpu_count()}, load average at start: "
          f"{' '.join(f'{v:.2f}' for v in os.getloadavg())}")
    rows = []
    header = ("| source | sequence | size | frames | frames/s (best) | frames/s (median) | "
              "CPU ms/frame | ATE | lost |\n|---|---|---|---|---|---|---|---|---|")
    if KITTI_06.is_dir():
        seq = KittiSequence(KITTI_06)
        for spec, opts in SOURCES_VISUAL:
            rows.append(row("KITTI 06 (0-50)", seq, spec, opts, bench(seq, spec, opts,
                                                                       args.repeats)))
            print(rows[-1], flush=True)
    else:
        print(f"skipping the KITTI excerpt: {KITTI_06} is absent")
    if not args.no_synth:
        seq = synthetic_street(args.cache, args.frames)
        kiss = [("kiss-icp", {"ground": g}) for g in ("split", "keep")]  # the default; the library's way
        for spec, opts in kiss + SOURCES_VISUAL:
            rows.append(row("synthetic seed 3", seq, spec, opts,
                            bench(seq, spec, opts, args.repeats)))
            print(rows[-1], flush=True)
    print(f"load average at end: {' '.join(f'{v:.2f}' for v in os.getloadavg())}")
    print()
    print(header)
    print("\n".join(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
