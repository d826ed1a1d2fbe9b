"""A training run's wall-clock budget (`optim.max_minutes`) and the one-cycle learning
rate that follows it (`optim.schedule: minutes`).

The budget counts the seconds of the training loop over every process of the run (a
resumed run starts from what its checkpoint recorded), the same seconds as the
summary's `wall_time_s`. Under torchrun every process takes rank 0's clock, so all
stop after the same step.
"""
from __future__ import annotations

import math
import time
from pathlib import Path

import torch

#: torch.optim.lr_scheduler.OneCycleLR's defaults: the rate starts at max_lr / 25 and
#: ends at that / 1e4.
DIV_FACTOR = 25.0
FINAL_DIV_FACTOR = 1e4


def one_cycle_lr(progress: float, max_lr: float, pct_start: float) -> float:
    """The one-cycle rate (cosine up, cosine down, as OneCycleLR) at `progress` in [0, 1]."""
    initial = max_lr / DIV_FACTOR
    final = initial / FINAL_DIV_FACTOR
    p = min(max(progress, 0.0), 1.0)

    def cos(start: float, end: float, t: float) -> float:
        return end + (start - end) / 2.0 * (1.0 + math.cos(math.pi * t))

    if p <= pct_start:
        return cos(initial, max_lr, p / pct_start)
    return cos(max_lr, final, (p - pct_start) / (1.0 - pct_start))


class MinutesOneCycle:
    """The one-cycle schedule driven by a progress in [0, 1] (Budget.progress) instead of
    a step count; state_dict / load_state_dict as a torch scheduler's."""

    def __init__(self, optimizer: torch.optim.Optimizer, max_lr: float, pct_start: float):
        self.optimizer, self.max_lr, self.pct_start = optimizer, max_lr, pct_start
        self.progress = 0.0
        self.set_progress(0.0)

    def set_progress(self, progress: float) -> None:
        self.progress = float(progress)
        lr = one_cycle_lr(self.progress, self.max_lr, self.pct_start)
        for group in self.optimizer.param_groups:
            group["lr"] = lr

    def get_last_lr(self) -> list[float]:
        return [g["lr"] for g in self.optimizer.param_groups]

    def state_dict(self) -> dict:
        return {"progress": self.progress}

    def load_state_dict(self, state: dict) -> None:
        self.set_progress(float(state["progress"]))


class Budget:
    """When a run stops for its clock. optim: the run's OptimConfig; before_s: training
    seconds of the processes before this one; t0: time.time() when this one's loop began."""

    def __init__(self, optim, before_s: float, t0: float, world: int = 1):
        self.optim, self.before_s, self.t0, self.world = optim, before_s, t0, world

    def elapsed_s(self) -> float:
        seconds = self.before_s + time.time() - self.t0
        if self.world > 1:  # rank 0's clock for every process
            t = torch.tensor([seconds], dtype=torch.float64)
            torch.distributed.broadcast(t, src=0)
            seconds = float(t[0])
        return seconds

    def progress(self, step: int, elapsed_s: float | None = None) -> float:
        """The minutes schedule's progress before `step`: the larger of the step's and the
        clock's fraction."""
        o = self.optim
        elapsed_s = self.elapsed_s() if elapsed_s is None else elapsed_s
        return max(step / o.steps, elapsed_s / (60.0 * o.max_minutes))

    def check(self, step: int, elapsed: float) -> str | None:
        """Before `step`, `elapsed` seconds in: None to go on, 'schedule' when the minutes
        schedule is at its end (the run is finished), 'max_minutes' when the budget is spent
        first (resumable)."""
        o = self.optim
        if o.max_minutes is None:
            return None
        if o.schedule == "minutes":
            return "schedule" if self.progress(step, elapsed) >= 1.0 else None
        return "max_minutes" if elapsed >= 60.0 * o.max_minutes else None

    def message(self, stopped: str, step: int, out_dir: Path) -> str:
        minutes = self.elapsed_s() / 60.0
        if stopped == "schedule":
            return (f"training finished at step {step}: the minutes schedule reached its end "
                    f"({minutes:.1f} of max_minutes {self.optim.max_minutes})")
        return (f"training stopped at step {step} of {self.optim.total_steps}: max_minutes "
                f"{self.optim.max_minutes} spent ({minutes:.1f} min); saved {out_dir / 'last.pt'}; "
                "rerun the same command with a larger optim.max_minutes to resume")
