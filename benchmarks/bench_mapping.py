"""End-to-end speed per stage and peak memory of the mapping run.

    .venv/bin/python benchmarks/bench_mapping.py --lengths 50 300 --poses orb-stereo

For each length N: a synthetic sequence of N frames at 1241x376 (all cameras and
the LiDAR, generated once into cache/), then `afmap run` in a fresh process with
the shipped checkpoint. Prints frames/s of each stage (from the run's
manifest), the whole pipeline's frames/s, and the run process's peak RSS; the
ratio of peak RSS between the longest and the shortest run, and the TSDF map's
blocks and allocation at the end of each run. The map's memory grows with the
streets it covers (open3d's hash map starts at tsdf.block_count and doubles when
full; the run's manifest records both); the rest should stay flat with length.
"""
from __future__ import annotations

import argparse
import json
import resource
import shutil
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))


# Runs `afmap ...` in this fresh process and reports the process's own peak RSS.
PEAK_WRAPPER = ("import resource, sys; from pipeline.cli import main; rc = main(sys.argv[1:]); "
                "print('PEAK_RSS_KB', resource.getrusage(resource.RUSAGE_SELF).ru_maxrss, "
                "file=sys.stderr); sys.exit(rc)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--lengths", type=int, nargs="+", default=[50, 300])
    ap.add_argument("--poses", default="orb-stereo")
    ap.add_argument("--seed", type=int, default=4400)
    ap.add_argument("--size", default="1241x376")
    ap.add_argument("--out", default=str(REPO / "runs" / "bench_mapping"))
    ap.add_argument("--set", nargs="*", default=[], help="run config overrides key=value")
    args = ap.parse_args()

    from configs.synth import SynthConfig, parse_size
    from pipeline.data.synth import generate_sequence

    w, h = parse_size(args.size)
    out = Path(args.out)
    rows, stages = [], []
    for n in args.lengths:
        seq = generate_sequence(SynthConfig(seed=args.seed, frames=n, width=w, height=h),
                                REPO / "cache" / "synth" / f"bench{args.seed}_{w}x{h}_f{n}", "00")
        run_dir = out / f"run_{n}"
        shutil.rmtree(run_dir, ignore_errors=True)
        t0 = time.perf_counter()
        cmd = [sys.executable, "-c", PEAK_WRAPPER, "run", "--sequence", str(seq.path),
               "--poses", args.poses, "--out", str(run_dir), "--quiet"]
        if args.set:
            cmd += ["--set", *args.set]
        proc = subprocess.run(cmd, cwd=REPO, check=True, capture_output=True, text=True)
        wall = time.perf_counter() - t0
        peak = int(proc.stderr.rsplit("PEAK_RSS_KB", 1)[1].split()[0])
        manifest = json.loads((run_dir / "manifest.json").read_text())
        t = manifest["timings_s"]
        rows.append((n, wall, peak / 1024, t))
        stages.append((n, manifest.get("peak_rss_mb_after_stage", {}), manifest["processes"][-1]))
    print(f"\nmapping run, {args.size} input, poses {args.poses}, shipped checkpoint")
    print("| frames | wall s | pipeline frames/s | " +
          " | ".join(f"{k} frames/s" for k in rows[0][3]) + " | peak RSS MB |")
    print("|---|---|---|" + "---|" * len(rows[0][3]) + "---|")
    for n, wall, rss, t in rows:
        print(f"| {n} | {wall:.1f} | {n / wall:.2f} | " +
              " | ".join(f"{n / v:.1f}" if v > 0 else "-" for v in t.values()) + f" | {rss:.0f} |")
    print("\npeak RSS MB when each stage ended:")
    for n, st, _ in stages:
        print(f"  {n} frames: " + ", ".join(f"{k} {v:.0f}" for k, v in st.items()))
    print("\nthe TSDF map at the end of the frames:")
    for n, _, proc in stages:
        print(f"  {n} frames: {proc.get('map_blocks')} blocks in use, "
              f"{proc.get('map_capacity_mb')} MB allocated")
    if len(rows) > 1:
        print(f"\npeak RSS ratio {rows[-1][0]} vs {rows[0][0]} frames: {rows[-1][2] / rows[0][2]:.3f}")


if __name__ == "__main__":
    main()
