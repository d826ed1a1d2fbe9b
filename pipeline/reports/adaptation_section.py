"""The Adaptation section of a mapping run's report: what `--adapt` did to the network
(pipeline.mapping.adaptation_stage), from the `adaptation` block of the run's metrics.json.

The block (`AdaptationReport.as_dict`) holds the steps run, the seconds, the loss of each
step, why the steps stopped (`stopped`: "steps", "max_minutes", or the reason it declined,
e.g. "no window with parallax"), whether the weights were read back (`resumed`), the
compared frames and each branch's mean metrics before and after (None without ground
truth). report.md gets it as text and tables (`adaptation_markdown`); report.html, in the
run's section, the same and the figures (`adaptation_figures`): the loss over the steps as
a plot and the compared frames' fused depth unadapted against adapted, read from the run's
recording.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from pipeline.mapping import recording_layout as RL
from pipeline.mapping.recording_reader import read_frame_images
from pipeline.reports.report_files import markdown_table, png_data_uri

#: The Markdown heading of the section (report_html leaves out the text of a run's
#: section when the page's own report.md already has it).
HEADING = "## Adaptation"
#: Why adaptation steps stop when it did adapt; any other `stopped` is a decline.
STOPPED_ADAPTING = {"steps": "all its steps ran", "max_minutes": "its time bound (max_minutes) ran out"}
#: The metrics compared before and after: (key in the block, column name).
COMPARED_METRICS = (("abs_rel", "AbsRel"), ("sq_rel", "SqRel"), ("rmse", "RMSE"),
                    ("a1", "a1"))


def adaptation_block(metrics: dict) -> dict | None:
    """The `adaptation` block of a run's metrics.json dict, or None when it did not adapt."""
    block = metrics.get("adaptation")
    return block if isinstance(block, dict) else None


def declined(block: dict) -> str | None:
    """Why adaptation left the weights as they were (the block's `stopped`), or None when
    it adapted."""
    stopped = str(block.get("stopped") or "steps")
    return None if stopped in STOPPED_ADAPTING else stopped


def loss_summary(losses: list[float]) -> dict | None:
    """first, last and min of the losses (and the step of the min); None without a step."""
    values = [float(v) for v in losses or [] if v is not None and math.isfinite(float(v))]
    if not values:
        return None
    best = int(np.argmin(values))
    return {"first": values[0], "last": values[-1], "min": values[best], "min_step": best}


def summary_sentence(block: dict) -> str:
    """One sentence: steps, minutes, how the steps ended (or why it declined), stereo,
    whether the weights were read back."""
    minutes = float(block.get("seconds") or 0.0) / 60.0
    reason = declined(block)
    if reason is not None:
        text = f"Adaptation declined ({reason}): the network kept its weights, 0 steps."
    else:
        text = (f"Adapted {block.get('steps')} steps in {minutes:.1f} min "
                f"({STOPPED_ADAPTING[str(block.get('stopped') or 'steps')]}"
                f"{', with the stereo partner' if block.get('stereo') else ''}).")
    if block.get("resumed"):
        text += " The weights were read back from adapted.pt (an earlier run's adaptation)."
    return text


def _metric_rows(block: dict) -> list[list]:
    """One row per branch with ground truth: each compared metric before, after, and the
    relative change of AbsRel."""
    before, after = block.get("before") or {}, block.get("after") or {}
    rows = []
    for branch in before:
        b, a = before.get(branch) or {}, after.get(branch) or {}
        if not b.get("frames") or b.get("abs_rel") is None or a.get("abs_rel") is None:
            continue
        change = (a["abs_rel"] - b["abs_rel"]) / b["abs_rel"] * 100 if b["abs_rel"] else None
        row = [branch]
        for key, _ in COMPARED_METRICS:
            row += [b.get(key), a.get(key)]
        rows.append(row + ["n/a" if change is None else f"{change:+.1f} %", str(b["frames"])])
    return rows


def _metric_header() -> list[str]:
    header = ["branch"]
    for _, name in COMPARED_METRICS:
        header += [f"{name} before", f"{name} after"]
    return header + ["AbsRel change", "frames"]


def _comparison_text(block: dict) -> str:
    frames = block.get("compared_frames") or []
    if not frames:
        return "No frame was compared (adapt.compare_frames 0)."
    listed = ", ".join(str(f) for f in frames)
    if not _metric_rows(block):
        return (f"Compared frames {listed}: no depth ground truth (no LiDAR), so only their "
                "depth is shown, unadapted against adapted.")
    return (f"Compared frames {listed}, unadapted (before) against adapted (after), "
            f"protocol {block.get('protocol')}:")


def adaptation_markdown(block: dict, heading: bool = True) -> str:
    """The section as Markdown (report.md; without its heading for report.html's run
    section): the summary, the loss's first/last/min, the before/after table of the
    compared frames."""
    lines = ([HEADING, ""] if heading else []) + [summary_sentence(block)]
    loss = loss_summary(block.get("losses"))
    if loss:
        lines += ["", markdown_table(["loss", "first", "last", "min", "min at step"],
                                     [["photometric", loss["first"], loss["last"], loss["min"],
                                       str(loss["min_step"])]])]
    lines += ["", _comparison_text(block)]
    rows = _metric_rows(block)
    if rows:
        lines += ["", markdown_table(_metric_header(), rows)]
    return "\n".join(lines)


# ------------------------------------------------------------------ report.html
def _loss_figure(losses: list[float]) -> str:
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(4.5, 2.8))
    ax.plot(np.arange(len(losses)), losses, color="#e65a1e", lw=1.5)
    ax.set(xlabel="step", ylabel="photometric loss", title="adaptation loss")
    ax.grid(alpha=0.3)
    uri = png_data_uri(fig)
    plt.close(fig)
    return uri


def compared_depth(rrd: Path) -> dict[int, tuple[np.ndarray, np.ndarray]]:
    """frame -> (unadapted, adapted) fused depth, (H, W) float32 metres, as the run's
    recording holds them (`adaptation/before`, `adaptation/after`)."""
    images = read_frame_images(rrd, [RL.ADAPT_BEFORE, RL.ADAPT_AFTER])
    before, after = images[RL.ADAPT_BEFORE], images[RL.ADAPT_AFTER]
    return {f: (before[f], after[f]) for f in sorted(before) if f in after}


def _depth_figure(depth: dict[int, tuple[np.ndarray, np.ndarray]]) -> str:
    import matplotlib.pyplot as plt

    h, w = next(iter(depth.values()))[0].shape
    fig, axes = plt.subplots(len(depth), 2, squeeze=False,
                             figsize=(7.2, 3.6 * h / w * len(depth) + 0.6 * len(depth)))
    lo, hi = RL.DEPTH_COLORMAP_RANGE
    for r, (frame, pair) in enumerate(depth.items()):
        for c, (d, what) in enumerate(zip(pair, ("unadapted", "adapted"))):
            ax = axes[r][c]
            ax.set_xticks([])
            ax.set_yticks([])
            m = ax.imshow(np.ma.masked_equal(d, 0), cmap=RL.DEPTH_COLORMAP.lower(), vmin=lo, vmax=hi)
            fig.colorbar(m, ax=ax, fraction=0.03, pad=0.01)
            ax.set_title(f"frame {frame}: fused depth {what} (m)", fontsize=8)
    uri = png_data_uri(fig)
    plt.close(fig)
    return uri


def adaptation_figures(block: dict, rrd: Path) -> list[str]:
    """The section's figures for report.html, as <img> tags with PNG data: URIs: the loss
    over the steps (where a step ran) and the compared frames' fused depth unadapted
    against adapted (where the run recorded them in `rrd`)."""
    figures = []
    if loss_summary(block.get("losses")):
        figures.append(f'<img alt="adaptation loss over the steps" '
                       f'src="{_loss_figure(block["losses"])}">')
    depth = compared_depth(rrd) if block.get("compared_frames") and rrd.is_file() else {}
    if depth:
        figures.append(f'<img alt="compared frames, unadapted against adapted" '
                       f'src="{_depth_figure(depth)}">')
    return figures


__all__ = ["HEADING", "adaptation_block", "declined", "loss_summary", "summary_sentence",
           "adaptation_markdown", "compared_depth", "adaptation_figures"]
