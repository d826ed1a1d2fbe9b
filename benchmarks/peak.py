"""The CPU's fp32 matmul peak: the one probe that the benchmarks report GFLOP/s against.

`matmul_peak_gflops` times an n x n float32 sgemm (torch, the threads torch runs with)
a few times and returns the best rate, 2 n^3 / seconds in GFLOP/s. A large sgemm is the
densest work torch does on a CPU (oneDNN/MKL near the cores' FMA rate), so it stands for
what these cores can reach at all: a network's GFLOP/s over it says how far the network is
from its FLOP floor.

Why the best of N and not the mean: on shared cores the neighbours' load only ever slows a
trial down, never speeds one up, so the fastest trial is the closest estimate of what the
cores can do and the mean would measure the load instead. One untimed call first pays for
the allocation and the library's first-call set-up. Measure it in the same run as the
figures it is compared with (before and after them, keeping the larger), since the share of
the cores a run gets changes through the day.

Used by benchmarks/bench_afnet.py (the network's GFLOP/s against it) and
benchmarks/bench_depth.py (printed beside the depth stage's times). Until issue 39
bench_inference_size.py had its own probe (the mean rate of 1024^3 matmuls over one
second); the peaks in benchmarks/RESULTS_inference_size.md were measured by that one.
"""
from __future__ import annotations

import time

import torch


def matmul_peak_gflops(n: int = 2048, trials: int = 5) -> float:
    """GFLOP/s of the fastest of `trials` float32 (n x n) @ (n x n) matmuls after one warm-up."""
    a, b = torch.randn(n, n), torch.randn(n, n)
    a @ b
    best = 0.0
    for _ in range(trials):
        t = time.perf_counter()
        a @ b
        best = max(best, 2 * n**3 / (time.perf_counter() - t) / 1e9)
    return best
