"""kill -9 at ten random points of a small run, rerun, compare with an uninterrupted run.

    nice -n 19 .venv/bin/python benchmarks/kill_resume.py [--points 10] [--seed 22]

The harness is tests/test_kill_resume.py's (which runs two points in CI): a
subprocess `afmap run` on synth:11:8:160x48 with a tiny untrained AFNet sends
itself SIGKILL at a point of the poses, depth, fusion, recording or export stage;
the same run is started again; the folder must then equal the uninterrupted
run's (depth, confidences, poses, metrics byte for byte, the same map and mesh
points, a complete recording) with no partial file left. Prints one Markdown
row per point and the total time.
"""
from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=10)
    ap.add_argument("--seed", type=int, default=22)
    args = ap.parse_args()

    import torch

    from afnet.checkpoint import save_checkpoint
    from afnet.model import AFNet
    from configs.loading import load
    from configs.model import ModelConfig
    from configs.run import RunConfig
    from pipeline.data.sequence_spec import open_sequence
    from pipeline.mapping.mapping_run import MappingRun
    from tests.conftest import TINY_MODEL
    from tests.test_kill_resume import FRAMES, draw_points, kill_and_resume, settings

    t_all = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="afmap-kill-") as tmp:
        root = Path(tmp)
        seq = open_sequence(f"synth:11:{FRAMES}:160x48", cache_dir=root / "cache", progress=False)
        torch.manual_seed(0)
        ckpt = root / "tiny.pt"
        save_checkpoint(AFNet(ModelConfig.model_validate(TINY_MODEL)), ckpt)
        ref = root / "ref"
        MappingRun(load(RunConfig, None, settings(ckpt)), seq, ref, progress=False).run()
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
