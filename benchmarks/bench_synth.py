"""Throughput of the synthetic sequence generator, every sensor on.

For each image size (KITTI's 1241x376 and a demo size) it generates a sequence
to a temporary folder with `generate_sequence` (cams 0-3, LiDAR, dense depth and
dynamic masks, PNG and scan writing included) and prints frames/s and the
peak resident memory. Each size runs in its own process, so peak RSS is that
size's own.

    nice .venv/bin/python benchmarks/bench_synth.py [--frames 30] [--sizes 1241x376,640x192]
        [--raycast open3d,embreex]

--raycast: the ray casters to time, each size under each (pipeline/data/synth/raycast.py;
default open3d, the reference; embreex where open3d cannot be installed).

"frames/s" is the steady rate: frames over the generation time less the
world-building and scene-building time (measured separately, the same work).
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def one(size: str, frames: int, seed: int) -> dict:
    sys.path.insert(0, str(ROOT))
    from configs.synth import SynthConfig, parse_size
    from pipeline.data.synth import Renderer, build_world, generate_sequence

    width, height = parse_size(size)
    cfg = SynthConfig(seed=seed, frames=frames, width=width, height=height)
    t0 = time.perf_counter()
    world = build_world(cfg)
    t1 = time.perf_counter()
    renderer = Renderer(world)
    renderer_caster = renderer.caster
    renderer._scene.cast(renderer._rays(0)[0][:1])
    setup = time.perf_counter() - t0
    del renderer, world
    with tempfile.TemporaryDirectory(prefix="bench_synth_") as tmp:
        c0 = time.process_time()
        t2 = time.perf_counter()
        generate_sequence(cfg, tmp, progress=False)
        total = time.perf_counter() - t2
        cpu = time.process_time() - c0
        size_mb = sum(p.stat().st_size for p in Path(tmp).rglob("*") if p.is_file()) / 2**20
    return {"size": size, "raycast": renderer_caster, "frames": frames, "world_s": round(t1 - t0, 2), "setup_s": round(setup, 2),
            "total_s": round(total, 2), "fps": round(frames / max(total - setup, 1e-9), 2),
            "fps_end_to_end": round(frames / total, 2), "cpu_s_per_frame": round(cpu / frames, 3),
            "peak_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024),
            "disk_mb_per_frame": round(size_mb / frames, 2)}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=30)
    parser.add_argument("--sizes", default="1241x376,640x192")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--raycast", default="open3d")
    parser.add_argument("--one", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.one:
        print(json.dumps(one(args.one, args.frames, args.seed)))
        return 0
    print(f"cpus {os.cpu_count()}, load average {os.getloadavg()[0]:.2f} (1 min)")
    print(f"{'size':>10} {'raycast':>8} {'frames':>6} {'frames/s':>9} {'end-to-end':>10} "
          f"{'cpu s/frame':>11} {'world s':>8} {'setup s':>8} {'peak RSS MB':>11} {'MB/frame':>8}")
    for size in args.sizes.split(","):
        for caster in args.raycast.split(","):
            out = subprocess.run([sys.executable, __file__, "--one", size, "--frames", str(args.frames),
                                  "--seed", str(args.seed)], check=True, capture_output=True, text=True,
                                 env={**os.environ, "AFMAP_RAYCAST": caster})
            r = json.loads(out.stdout.strip().splitlines()[-1])
            print(f"{r['size']:>10} {r['raycast']:>8} {r['frames']:>6} {r['fps']:>9.2f} {r['fps_end_to_end']:>10.2f} "
                  f"{r['cpu_s_per_frame']:>11.3f} {r['world_s']:>8.2f} {r['setup_s']:>8.2f} "
                  f"{r['peak_rss_mb']:>11} {r['disk_mb_per_frame']:>8.2f}")
    print(f"load average after {os.getloadavg()[0]:.2f} (1 min)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
