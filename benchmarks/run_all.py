"""Every benchmark of this folder, one after another, each in its own process (`make bench`).

    nice -n 19 .venv/bin/python benchmarks/run_all.py [--only bench_depth bench_poses ...] [--list]

Each script runs with its own defaults and prints its figures, and once more per mode of
its that has a RESULTS file of its own (MODES: bench_depth --accuracy, the figures of
RESULTS_inference_size.md); the RESULTS_*.md files beside them hold the figures of the last
run that was written down (update them by hand). At the end: one line per run with its exit
status and wall time. Exit status 1 if any failed. The probes (probe_*.py) are measurements
for design questions, not benchmarks: not run here; neither is benchmarks/peak.py, the
sgemm peak probe the benchmarks import.
"""
from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
REPO = HERE.parent


#: A script's modes beyond its defaults that `make bench` also runs: script -> option lists.
MODES = {"bench_depth": [["--accuracy"]]}


def scripts() -> list[Path]:
    """The benchmark scripts: bench_*.py, the fuzz benchmark and the kill -9 harness."""
    return sorted(HERE.glob("bench_*.py")) + [HERE / "fuzz_parsers.py", HERE / "kill_resume.py"]


def runs(todo: list[Path]) -> list[tuple[Path, list[str]]]:
    """(script, options) of each run: every script with its defaults, then its MODES."""
    return [(s, options) for s in todo for options in [[], *MODES.get(s.stem, [])]]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--only", nargs="+", metavar="NAME", help="run only these (names without .py)")
    p.add_argument("--list", action="store_true", help="list the benchmarks and stop")
    args = p.parse_args(argv)
    todo = scripts()
    if args.only:
        unknown = sorted(set(args.only) - {s.stem for s in todo})
        if unknown:
            p.error(f"no benchmark named {', '.join(unknown)}; "
                    f"expected some of {', '.join(s.stem for s in todo)}")
        todo = [s for s in todo if s.stem in args.only]
    if args.list:
        print("\n".join(" ".join([s.stem, *options]) for s, options in runs(todo)))
        return 0
    results = []
    for script, options in runs(todo):
        name = " ".join([script.stem, *options])
        print(f"\n=== {name}", flush=True)
        t0 = time.perf_counter()
        code = subprocess.call([sys.executable, str(script), *options], cwd=REPO)
        results.append((name, code, time.perf_counter() - t0))
    print("\n| benchmark | exit | wall s |\n|---|---|---|")
    for name, code, wall in results:
        print(f"| {name} | {code} | {wall:.0f} |")
    return 1 if any(code for _, code, _ in results) else 0


if __name__ == "__main__":
    sys.exit(main())
