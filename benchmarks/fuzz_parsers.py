"""Fuzz every parser of benchmarks/fuzz_targets.py with many examples, once, and time it.

    nice -n 19 .venv/bin/python benchmarks/fuzz_parsers.py --examples 100000 [--only NAME ...]

Runs the same strategies and checks as the CI test, tests/test_fuzz_parsers.py (an
input may parse, or raise an AfmapError; anything else is a failure), with random (not
derandomised) examples and no shrinking, and prints one Markdown table row per parser:
examples run, unexpected exceptions, seconds. --budget-s stops a parser early
(recorded as fewer examples) on a machine that cannot fit the full count.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def run_parser(name: str, examples: int, budget_s: float | None
               ) -> tuple[int, list[str], float, float]:
    """(examples run, unexpected exceptions, wall seconds, CPU seconds of this process)."""
    from hypothesis import HealthCheck, Phase, given, settings

    from afmap_core.errors import AfmapError
    from benchmarks.fuzz_targets import PARSERS

    strategy, check = PARSERS[name]
    count, failures = [0], []
    t0 = time.perf_counter()
    c0 = time.process_time()

    class Budget(Exception):
        pass

    @settings(max_examples=examples, deadline=None, database=None, phases=[Phase.generate],
              suppress_health_check=list(HealthCheck))
    @given(strategy)
    def fuzz(x):
        if budget_s is not None and time.perf_counter() - t0 > budget_s:
            raise Budget
        count[0] += 1
        try:
            check(x)
        except AfmapError:
            pass
        except Exception as exc:  # noqa: BLE001 - what the benchmark counts
            failures.append(f"{type(exc).__name__}: {str(exc)[:120]} <- {x!r:.120}")

    try:
        fuzz()
    except Budget:
        pass
    return count[0], failures, time.perf_counter() - t0, time.process_time() - c0


def main() -> int:
    from benchmarks.fuzz_targets import PARSERS

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--examples", type=int, default=100_000, help="examples per parser")
    ap.add_argument("--only", nargs="*", default=None, help="parser names (default: all)")
    ap.add_argument("--budget-s", type=float, default=None, help="seconds per parser at most")
    args = ap.parse_args()
    names = args.only or sorted(PARSERS)
    print("| parser | examples | unexpected exceptions | wall s | CPU s |")
    print("|---|---:|---:|---:|---:|")
    bad = 0
    for name in names:
        n, failures, secs, cpu = run_parser(name, args.examples, args.budget_s)
        bad += len(failures)
        print(f"| {name} | {n} | {len(failures)} | {secs:.1f} | {cpu:.1f} |", flush=True)
        for f in sorted(set(failures))[:5]:
            print(f"    {f}", file=sys.stderr)
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
