"""The trainer's wall-clock budget (optim.max_minutes) and the minutes schedule."""
from __future__ import annotations

import pytest
import torch

from configs.train import OptimConfig, TrainConfig
from pipeline.training.budget import MinutesOneCycle, one_cycle_lr
from tests.test_training import TINY_MODEL


def _cfg(tmp_path, cache, **optim) -> TrainConfig:
    return TrainConfig.model_validate({
        "model": TINY_MODEL,
        "data": {"synthetic": {"train_seeds": [11], "val_seeds": [12], "frames": 5,
                               "cache_dir": str(cache)}},
        "optim": {"batch_size": 2, "steps": 4, "max_lr": 1e-3, **optim},
        "val_every": 100, "checkpoint_every": 100, "out_dir": str(tmp_path / "run"), "threads": 1,
    })


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    return tmp_path_factory.mktemp("synth_cache")


def test_one_cycle_rate_follows_torchs_one_cycle():
    steps, max_lr, pct = 2001, 1e-3, 0.1
    opt = torch.optim.SGD([torch.zeros(1, requires_grad=True)], lr=max_lr)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=max_lr, total_steps=steps, pct_start=pct)
    for k in range(steps):
        ours = one_cycle_lr(k / (steps - 1), max_lr, pct)
        assert ours == pytest.approx(sched.get_last_lr()[0], rel=2e-2, abs=1e-7), k
        opt.step()
        if k + 1 < steps:
            sched.step()
    assert one_cycle_lr(0.0, max_lr, pct) == pytest.approx(max_lr / 25)
    assert one_cycle_lr(pct, max_lr, pct) == pytest.approx(max_lr)
    assert one_cycle_lr(1.0, max_lr, pct) == pytest.approx(max_lr / 25 / 1e4)
    assert one_cycle_lr(1.7, max_lr, pct) == one_cycle_lr(1.0, max_lr, pct)


def test_minutes_schedule_state_round_trips():
    opt = torch.optim.AdamW([torch.zeros(1, requires_grad=True)], lr=1.0)
    s = MinutesOneCycle(opt, 1e-3, 0.1)
    s.set_progress(0.42)
    other = MinutesOneCycle(torch.optim.AdamW([torch.zeros(1, requires_grad=True)]), 1e-3, 0.1)
    other.load_state_dict(s.state_dict())
    assert other.get_last_lr() == s.get_last_lr() == [one_cycle_lr(0.42, 1e-3, 0.1)]


def test_budget_counts_the_seconds_of_earlier_processes():
    import time

    from pipeline.training.budget import Budget

    b = Budget(OptimConfig(max_minutes=1.0), before_s=50.0, t0=time.time() - 5.0)
    assert 55.0 <= b.elapsed_s() < 57.0
    assert b.check(0, 59.0) is None and b.check(0, 60.0) == "max_minutes"
    m = Budget(OptimConfig(max_minutes=1.0, schedule="minutes", steps=10), 0.0, time.time())
    assert m.progress(5, 6.0) == 0.5 and m.progress(1, 45.0) == 0.75
    assert m.check(9, 30.0) is None and m.check(10, 1.0) == "schedule"


def test_minutes_schedule_needs_a_budget_and_one_stage():
    with pytest.raises(ValueError, match="max_minutes"):
        OptimConfig(schedule="minutes")
    with pytest.raises(ValueError, match="fusion_steps"):
        OptimConfig(schedule="minutes", max_minutes=1, fusion_steps=10)


@pytest.mark.slow
def test_max_minutes_stops_cleanly_saves_says_so_and_resumes(tmp_path, cache, capsys, monkeypatch):
    from pipeline.training import budget
    from pipeline.training.trainer import Trainer

    # A clock that moves 15 s each time the budget reads it (once a step, once to say so).
    clock = iter(range(15, 10**6, 15))
    monkeypatch.setattr(budget.Budget, "elapsed_s", lambda self: float(next(clock)))
    # A budget of 30 s: the run stops before its second step.
    part = Trainer(_cfg(tmp_path, cache, max_minutes=0.5), progress=True).run()
    assert not part["finished"] and part["steps_this_run"] == 1
    assert "max_minutes" in part["stopped"]
    said = capsys.readouterr().out
    assert "training stopped at step 1 of 4: max_minutes 0.5 spent" in said and "last.pt" in said
    state = torch.load(tmp_path / "run" / "last.pt", weights_only=True)
    assert state["step"] == 1
    assert not (tmp_path / "run" / "model.pt").exists()
    # The same budget again: spent already, nothing more is done.
    again = Trainer(_cfg(tmp_path, cache, max_minutes=0.5), progress=False).run()
    assert again["steps_this_run"] == 0 and not again["finished"]
    # A larger budget resumes the run where it stopped and finishes it.
    rest = Trainer(_cfg(tmp_path, cache, max_minutes=60), progress=False).run()
    assert rest["resumed_from_step"] == 1 and rest["steps_this_run"] == 3 and rest["finished"]
    assert rest["stopped"] is None and (tmp_path / "run" / "model.pt").exists()


@pytest.mark.slow
def test_minutes_schedule_ends_annealed_at_the_budget(tmp_path, cache, monkeypatch):
    from pipeline.training import budget
    from pipeline.training.trainer import Trainer

    # A clock that moves 15 s each time the budget reads it (once a step): 60 s are four
    # steps, whatever this machine's speed.
    clock = iter(range(15, 10**6, 15))
    monkeypatch.setattr(budget.Budget, "elapsed_s", lambda self: float(next(clock)))
    cfg = _cfg(tmp_path, cache, steps=100000, max_minutes=1.0, schedule="minutes")
    trainer = Trainer(cfg, progress=False)
    seen = []
    set_progress = budget.MinutesOneCycle.set_progress
    monkeypatch.setattr(budget.MinutesOneCycle, "set_progress",
                        lambda self, p: (seen.append(p), set_progress(self, p)))
    summary = trainer.run()
    assert summary["finished"] and "minutes schedule" in summary["stopped"]
    assert summary["steps"] == summary["steps_this_run"] == 3
    # The rate followed the clock: steps at a quarter, half and three quarters of the budget.
    assert seen[-3:] == [0.25, 0.5, 0.75]
    assert trainer.optimizer.param_groups[0]["lr"] == pytest.approx(one_cycle_lr(0.75, 1e-3, 0.1))
    assert (tmp_path / "run" / "model.pt").exists()
    rows = (tmp_path / "run" / "metrics.csv").read_text().splitlines()
    assert len(rows) == 2 and rows[1].startswith(f"{summary['steps']},")  # validated at its end
