"""A training run's history: one row per validation, kept in the training checkpoint and
written as metrics.csv and curves.png.

A row is plain floats: step, the running training loss, each loss term (`loss_<term>`)
and per validation set the AbsRel and delta < 1.25 (`abs_rel_<name>`, `a1_<name>`); no
tensors cross this boundary. `record` appends one and rewrites both files (atomically).
"""
from __future__ import annotations

import csv
import math
from pathlib import Path

from afmap_core.atomic import atomic_path
from configs.model import BRANCHES

METRICS_CSV = "metrics.csv"
CURVES_PNG = "curves.png"


def validation_row(step: int, running: float, terms: dict[str, float], val: dict[str, dict]) -> dict:
    """The history row of a validation at `step`: running loss, loss terms (floats) and
    `val`'s {name: {"abs_rel", "a1", ...}} figures."""
    row = {"step": step, "loss": running, **{f"loss_{k}": v for k, v in terms.items()}}
    for name, m in val.items():
        row[f"abs_rel_{name}"] = m["abs_rel"]
        row[f"a1_{name}"] = m["a1"]
    return row


def record(history: list[dict], out_dir: Path, step: int, running: float, terms: dict[str, float],
           val: dict[str, dict]) -> dict:
    """Append the row of a validation to `history` and write `out_dir`/metrics.csv (every
    row, the union of their columns) and curves.png -> the row."""
    row = validation_row(step, running, terms, val)
    history.append(row)
    out_dir.mkdir(parents=True, exist_ok=True)
    write_metrics_csv(history, out_dir / METRICS_CSV)
    plot_curves(history, out_dir / CURVES_PNG)
    return row


def write_metrics_csv(history: list[dict], path: Path) -> None:
    keys = list(dict.fromkeys(k for r in history for k in r))
    with atomic_path(path) as tmp:
        with open(tmp, "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=keys)
            w.writeheader()
            w.writerows(history)


def _curve_names(history: list[dict]) -> list[str]:
    """The validation names plotted: the branches (of the synthetic validation), else every
    name the rows have (e.g. the matching stage's read-outs, or real_<branch> alone)."""
    have = list(dict.fromkeys(k.removeprefix("abs_rel_") for r in history for k in r
                              if k.startswith("abs_rel_")))
    return [n for n in BRANCHES if n in have] or have


def plot_curves(history: list[dict], path: Path) -> None:
    """Training loss (running, log scale) and the validation AbsRel by step: of each branch,
    or of whatever the validations scored when no branch was (_curve_names)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    steps = [r["step"] for r in history]
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.5))
    axes[0].plot(steps, [r["loss"] for r in history])
    axes[0].set(xlabel="step", ylabel="training loss (running)", yscale="log")
    for name in _curve_names(history):
        key = f"abs_rel_{name}"
        axes[1].plot(steps, [r.get(key, math.nan) for r in history], label=name)
    axes[1].set(xlabel="step", ylabel="validation AbsRel")
    if axes[1].lines:
        axes[1].legend()
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=80)
    plt.close(fig)
