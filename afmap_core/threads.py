"""How many CPU threads this process may use: one budget for the libraries that make their own.

torch and OpenMP read `OMP_NUM_THREADS`; open3d's ray casting (Embree), kiss-icp (TBB) and
the synthetic renderer's shading threads do not, and take every core. Where a process is
one of several on a machine (pytest-xdist's workers, a Ray task of one CPU, the world
generator's processes), each given its share in `OMP_NUM_THREADS`, those threads would
oversubscribe the cores: the same work in more CPU time (2 generations side by side on
2 cores ran 11 % longer with 2 threads each than with 1). They all take `cpu_threads()`.
None of their results depend on the count (the renderer's chunks and the ray hits are the
same for any; kiss-icp's sums may differ in the last bits, as between two of its runs).
"""
from __future__ import annotations

import os

#: The variable that holds the budget: OpenMP's, which torch already follows.
BUDGET_VARIABLE = "OMP_NUM_THREADS"


def cpu_threads() -> int:
    """The threads this process may use: `OMP_NUM_THREADS` when it is a positive whole number
    (read at each call), else the cores it may run on (its affinity mask, as `taskset` or a
    container sets it; `os.cpu_count()` where the platform has none)."""
    value = os.environ.get(BUDGET_VARIABLE, "").strip()
    if value.isdigit() and int(value) > 0:
        return int(value)
    return usable_cores()


def usable_cores() -> int:
    """The cores this process may run on."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):  # no affinity masks on this platform
        return os.cpu_count() or 1


def set_cpu_threads(threads: int) -> None:
    """Give this process (and the processes it starts from now on) `threads` threads: for a
    pool's initializer, before the work that reads `cpu_threads()`."""
    os.environ[BUDGET_VARIABLE] = str(max(1, int(threads)))
