"""A batch of mapping runs: sequentially (`afmap table`) against the same runs on local Ray.

    .venv/bin/python benchmarks/bench_batch.py --runs 4 --frames 40 --workers 2

The runs: `--runs` synthetic sequences (seeds 4500.., `--frames` frames at
`--size`, generated once into cache/synth), ground-truth poses, the shipped
checkpoint, recording off. Each path in a fresh process:

  sequential   afmap table --sequences ... --poses gt
  ray          afmap batch --sequences ... --poses gt --workers N   (a local Ray)

Prints the wall time of each and their ratio, the peak RSS of the sequential
process, of the Ray driver and of each Ray worker process (from OUT/batch.json),
whether the two tables are equal (slam_table.csv, digit for digit), and Ray's
overhead per task: the local Ray's start, queue time (submission to start, a
new worker process included), the imports a fresh worker pays (torch, open3d),
and the model load of a worker's first run against a later one (kept model).
Then a no-op task's round trip on a cold and on a warm worker.
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

PEAK_WRAPPER = ("import resource, sys; from pipeline.cli import main; rc = main(sys.argv[1:]); "
                "print('PEAK_RSS_KB', resource.getrusage(resource.RUSAGE_SELF).ru_maxrss, "
                "file=sys.stderr); sys.exit(rc)")


def _afmap(args: list[str]) -> tuple[float, float]:
    """Wall seconds and the process's peak RSS (MB) of `afmap ARGS` in a fresh process."""
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-c", PEAK_WRAPPER, *args], cwd=REPO,
                          capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        sys.exit(f"afmap {' '.join(args)} failed:\n{proc.stderr[-3000:]}")
    kb = [ln for ln in proc.stderr.splitlines() if ln.startswith("PEAK_RSS_KB")]
    return wall, int(kb[-1].split()[1]) / 1024


def _noop_round_trips(n: int = 20) -> tuple[float, float]:
    """Seconds of a no-op task: the first (a worker process starts), then warm (median)."""
    import ray

    from pipeline.mapping.ray_workers import RayOptions, ray_session

    def noop():
        return os.getpid()

    with ray_session(RayOptions(workers=1)) as (_, _start):
        task = ray.remote(noop).options(num_cpus=1)
        t0 = time.perf_counter()
        ray.get(task.remote())
        cold = time.perf_counter() - t0
        warm = []
        for _ in range(n):
            t0 = time.perf_counter()
            ray.get(task.remote())
            warm.append(time.perf_counter() - t0)
    return cold, statistics.median(warm)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--runs", type=int, default=4)
    ap.add_argument("--frames", type=int, default=40)
    ap.add_argument("--size", default="416x128")
    ap.add_argument("--seed", type=int, default=4500)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--threads", type=int, default=0,
                    help="depth.threads of every run (0: torch's default, so the sequential "
                         "run uses every core and a Ray worker its --cpus-per-run; 1 on both "
                         "gives tables equal digit for digit)")
    ap.add_argument("--out", default=str(REPO / "runs" / "bench_batch"))
    args = ap.parse_args()

    from pipeline.data.sequence_spec import open_sequence

    specs = [f"synth:{args.seed + i}:{args.frames}:{args.size}" for i in range(args.runs)]
    for s in specs:  # generated before either path is timed
        open_sequence(s, progress=False)
    out = Path(args.out)
    shutil.rmtree(out, ignore_errors=True)
    out.mkdir(parents=True)
    (out / "run.yaml").write_text(f"depth:\n  threads: {args.threads}\n")
    common = ["--sequences", *specs, "--poses", "gt", "--quiet",  # recording off by default
              "--config", str(out / "run.yaml")]
    loads = [os.getloadavg()[0]]
    seq_wall, seq_rss = _afmap(["table", *common, "--out", str(out / "sequential")])
    loads.append(os.getloadavg()[0])
    ray_wall, ray_rss = _afmap(["batch", *common, "--out", str(out / "ray"),
                                "--workers", str(args.workers)])
    loads.append(os.getloadavg()[0])
    same = ((out / "sequential" / "slam_table.csv").read_text()
            == (out / "ray" / "slam_table.csv").read_text())
    batch = json.loads((out / "ray" / "batch.json").read_text())
    runs = batch["runs"]
    workers: dict = {}
    for r in runs:
        w = workers.setdefault(r["worker"]["pid"], {"runs": 0, "rss": 0.0})
        w["runs"] += 1
        w["rss"] = max(w["rss"], r["worker"]["peak_rss_mb"])
    first = [r for r in runs if not r["worker"]["model_cached"]]
    kept = [r for r in runs if r["worker"]["model_cached"]]

    def mean(rows, part):
        return statistics.mean(r["times_s"][part] for r in rows) if rows else float("nan")

    cold, warm = _noop_round_trips()
    print(f"# {args.runs} runs of {args.frames} frames at {args.size}, gt poses, shipped "
          f"checkpoint, depth.threads {args.threads}; {os.cpu_count()} CPUs, 1-min load "
          f"average {loads[0]:.1f} before, {loads[1]:.1f} between, {loads[2]:.1f} after\n")
    print("| path | wall s | peak RSS MB |\n|---|---|---|")
    print(f"| sequential (afmap table) | {seq_wall:.1f} | {seq_rss:.0f} |")
    print(f"| local Ray, {args.workers} workers (afmap batch) | {ray_wall:.1f} | "
          f"driver {ray_rss:.0f} |")
    print(f"\nwall time ratio sequential / Ray: {seq_wall / ray_wall:.2f}; tables equal: {same}")
    print("\n| Ray worker pid | runs | peak RSS MB |\n|---|---|---|")
    for pid, w in workers.items():
        print(f"| {pid} | {w['runs']} | {w['rss']:.0f} |")
    print(f"\nRay overhead: local Ray start {batch['ray_start_s']:.2f} s; per task: queue "
          f"{mean(runs, 'queue'):.2f} s mean, imports in a fresh worker {mean(first, 'imports'):.2f} s "
          f"(later runs {mean(kept, 'imports'):.3f} s), model load {mean(first, 'model_load'):.2f} s "
          f"on a worker's first run, {mean(kept, 'model_load'):.4f} s when kept "
          f"({len(first)} first runs, {len(kept)} kept)")
    print(f"no-op task round trip: {cold:.2f} s on a cold worker, {warm * 1000:.1f} ms warm "
          "(median of 20)")
    print("\nper run (s):\n\n| run | " + " | ".join(runs[0]["times_s"]) + " |")
    print("|---|" + "---|" * len(runs[0]["times_s"]))
    for r in runs:
        print(f"| {Path(r['run_dir']).name} | "
              + " | ".join(f"{v:.2f}" for v in r["times_s"].values()) + " |")


if __name__ == "__main__":
    main()
