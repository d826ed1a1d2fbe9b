"""kill -9 at ten random points of a small run, rerun, compare with an uninterrupted run.

    nice -n 19 .venv/bin/python benchmarks/kill_resume.py [--points 10] [--seed 22]

The harness (here; tests/test_kill_resume.py runs two points of it in CI): a
subprocess `afmap run` on synth:11:8:160x48 with a tiny untrained AFNet sends
itself SIGKILL at a point of the poses, depth, fusion, recording or export stage;
the same run is started again; the folder must then equal the uninterrupted
run's (depth, confidences, poses, metrics byte for byte, the same map and mesh
points, a complete recording) with no partial file left. Prints one Markdown
row per point and the total time.

A killed process is `afmap run` in a subprocess that sends itself SIGKILL at a
chosen point: just before the k-th atomic move of a file of some stage (so its
temporary file is left behind, as by a kill mid-write), or at the k-th call of a
stage function (fusion, recording). The rerun must leave no partial file and
give the same depth files, poses, metrics, map and mesh as an uninterrupted run
(exactly, on the CPU with a fixed thread count: docs/conventions.md), and a
complete recording.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

FRAMES = 8

#: Kill points: (stage, kind, target, k range). kind "replace": SIGKILL before the k-th
#: os.replace onto a path containing target; "call": before the k-th call of target.
POINTS = [
    ("poses", "replace", "poses.txt", (1, 1)),
    ("poses", "replace", "poses.status.txt", (1, 1)),
    ("depth", "replace", "/depth/", (1, 3 * FRAMES)),
    ("depth", "replace", "/confidence/", (1, FRAMES)),
    ("fusion", "call", "pipeline.mapping.tsdf:TsdfMap.integrate", (1, FRAMES)),
    ("recording", "call", "pipeline.mapping.recording:RunRecording.log_frame", (1, FRAMES)),
    ("recording", "replace", "run.rrd", (1, 1)),
    ("export", "replace", "metrics.json", (1, 1)),
    ("export", "replace", "map.ply", (1, 1)),
    ("export", "replace", "mesh.ply", (1, 1)),
]

KILLER = r"""
import importlib, os, signal, sys
kind, target, k = sys.argv[1], sys.argv[2], int(sys.argv[3])
count = [0]
def hit():
    count[0] += 1
    if count[0] == k:
        os.kill(os.getpid(), signal.SIGKILL)
if kind == "replace":
    real = os.replace
    def replace(src, dst, *a, **kw):
        if target in str(dst):
            hit()
        return real(src, dst, *a, **kw)
    os.replace = replace
else:
    mod, attr = target.split(":")
    cls_name, meth = attr.split(".")
    cls = getattr(importlib.import_module(mod), cls_name)
    real_m = getattr(cls, meth)
    def wrapped(*a, **kw):
        hit()
        return real_m(*a, **kw)
    setattr(cls, meth, wrapped)
from pipeline.cli import main
sys.exit(main(sys.argv[4:]))
"""


def settings(ckpt: Path) -> dict:
    return {"depth.checkpoint": str(ckpt), "depth.threads": 1, "record.map_every": 4}


def draw_points(n: int, seed: int) -> list[tuple[str, str, str, int]]:
    """n kill points: stages in turn (poses, depth, fusion, recording, export), k at random."""
    rng = np.random.default_rng(seed)
    stages = ["poses", "depth", "fusion", "recording", "export"]
    out = []
    for i in range(n):
        options = [p for p in POINTS if p[0] == stages[i % len(stages)]]
        stage, kind, target, (lo, hi) = options[rng.integers(len(options))]
        out.append((stage, kind, target, int(rng.integers(lo, hi + 1))))
    return out


def killed_run(seq_path: Path, out: Path, ckpt: Path, point) -> subprocess.CompletedProcess:
    _stage, kind, target, k = point
    args = ["run", "--sequence", str(seq_path), "--out", str(out), "--quiet", "--set",
            *[f"{a}={b}" for a, b in settings(ckpt).items()]]
    return subprocess.run([sys.executable, "-c", KILLER, kind, target, str(k), *args],
                          cwd=REPO, env={**os.environ, "PYTHONPATH": str(REPO)},
                          capture_output=True, text=True, timeout=600)


def compare(ref: Path, out: Path) -> list[str]:
    """What differs between two run folders (empty: the same run)."""
    import open3d as o3d

    from pipeline.mapping.recording_layout import entities_per_frame
    from pipeline.mapping.recording_checks import check_recording

    problems = []
    left = sorted(str(p.relative_to(out)) for p in out.rglob("*")
                  if p.is_file() and (p.name.startswith(".") and p.name != ".afmap.lock"
                                      or "partial" in p.name or "incomplete" in p.name))
    if left:
        problems.append(f"partial files left: {left}")
    for rel in ["poses.txt", "poses.status.txt", "metrics.json",
                *[str(p.relative_to(ref)) for p in (ref / "depth").rglob("*.png")],
                *[str(p.relative_to(ref)) for p in (ref / "confidence").rglob("*.npz")]]:
        if not (out / rel).is_file() or (out / rel).read_bytes() != (ref / rel).read_bytes():
            problems.append(f"{rel} differs")
    for name in ("map.ply", "mesh.ply"):
        read = o3d.t.io.read_point_cloud if name == "map.ply" else o3d.t.io.read_triangle_mesh
        a, b = (read(str(d / name)) for d in (ref, out))
        pa = (a.point if name == "map.ply" else a.vertex).positions.numpy()
        pb = (b.point if name == "map.ply" else b.vertex).positions.numpy()
        if pa.shape != pb.shape or not np.array_equal(np.unique(pa, axis=0), np.unique(pb, axis=0)):
            problems.append(f"{name} differs ({pa.shape} vs {pb.shape})")
    required = entities_per_frame("gt", depth_error=True, lidar=True, abs_rel=True)
    problems += [f"run.rrd: {p}" for p in check_recording(out / "run.rrd", list(range(FRAMES)),
                                                           required)]
    m = json.loads((out / "manifest.json").read_text())
    if not m["complete"] or m["processes"][0]["status"] != "killed":
        problems.append(f"manifest: complete {m['complete']}, statuses "
                        f"{[p['status'] for p in m['processes']]}")
    return problems


def kill_and_resume(seq, ckpt: Path, ref: Path, out: Path, point) -> list[str]:
    """Kill a run at `point`, run it again in this process; what differs from `ref`."""
    from configs.loading import load
    from configs.run import RunConfig
    from pipeline.mapping.mapping_run import MappingRun

    r = killed_run(seq.path, out, ckpt, point)
    if r.returncode != -9:
        return [f"{point}: the process was not killed (exit {r.returncode}): {r.stderr[-500:]}"]
    cfg = load(RunConfig, None, settings(ckpt))
    MappingRun(cfg, seq, out, progress=False).run()
    return [f"{point}: {p}" for p in compare(ref, out)]


def uninterrupted_run(root: Path):
    """The sequence synth:11:FRAMES:160x48, a tiny untrained AFNet (configs.model's
    tiny_model_options, seed 0) and the run of both that nothing interrupts, under `root`.
    -> (sequence, checkpoint path, run folder)."""
    import torch

    from afnet.checkpoint import save_checkpoint
    from afnet.model import AFNet
    from configs.loading import load
    from configs.model import ModelConfig, tiny_model_options
    from configs.run import RunConfig
    from pipeline.data.sequence_spec import open_sequence
    from pipeline.mapping.mapping_run import MappingRun

    seq = open_sequence(f"synth:11:{FRAMES}:160x48", cache_dir=root / "cache", progress=False)
    torch.manual_seed(0)
    ckpt = root / "tiny.pt"
    save_checkpoint(AFNet(ModelConfig.model_validate(tiny_model_options())), ckpt)
    ref = root / "ref"
    MappingRun(load(RunConfig, None, settings(ckpt)), seq, ref, progress=False).run()
    return seq, ckpt, ref


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=10)
    ap.add_argument("--seed", type=int, default=22)
    args = ap.parse_args()

    t_all = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="afmap-kill-") as tmp:
        root = Path(tmp)
        seq, ckpt, ref = uninterrupted_run(root)
        print("| # | stage | kill before | k | result | seconds |")
        print("|---:|---|---|---:|---|---:|")
        bad = 0
        for i, point in enumerate(draw_points(args.points, args.seed)):
            t0 = time.perf_counter()
            problems = kill_and_resume(seq, ckpt, ref, root / f"run{i}", point)
            bad += bool(problems)
            stage, kind, target, k = point
            what = f"{'move onto' if kind == 'replace' else 'call of'} {target}"
            result = "same as uninterrupted, no partial file" if not problems else \
                "; ".join(problems)[:300]
            print(f"| {i + 1} | {stage} | {what} | {k} | {result} | "
                  f"{time.perf_counter() - t0:.1f} |", flush=True)
    print(f"\n{args.points - bad}/{args.points} points equal; total {time.perf_counter() - t_all:.0f} s")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
