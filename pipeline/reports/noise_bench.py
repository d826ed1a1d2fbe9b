"""The pose-noise benchmark's report folder: report.md, noise_bench.{csv,json}, AbsRel against
delta, and report.html (pipeline.experiments.noise_bench computes the result)."""
from __future__ import annotations

from pathlib import Path

from afmap_core.atomic import write_text
from configs.model import BRANCHES
from pipeline.reports.report_files import (markdown_table, provenance, save_figure, write_csv,
                                           write_json)
from pipeline.reports.report_html import write_report_html


def pose_correction_section(result) -> list[str]:
    """AFNet-Pose against the same weights with the module off: the AFNet row's table and
    the relative AbsRel change per setting (markdown blocks; none without the module)."""
    if result.pose_off is None:
        return []
    off = result.pose_off
    header = ["depth"] + [f"AbsRel {s}" for s in off.settings] + ["R-Rel"]
    rows = [[b] + [off.overall[s][b]["abs_rel"] for s in off.settings] + [off.r_rel(b)]
            for b in BRANCHES]
    gain = result.pose_correction_gain()
    change = [[b] + [f"{100 * gain[s][b]:+.1f} %" for s in result.settings]
              + [f"{100 * (result.r_rel(b) / off.r_rel(b) - 1):+.1f} %"] for b in BRANCHES]
    return ["AFNet (the same weights, pose correction module off: the input poses as they are):",
            markdown_table(header, rows),
            "AFNet-Pose against AFNet (relative AbsRel change; negative: the module helps):",
            markdown_table(["depth"] + list(result.settings) + ["R-Rel"], change)]


def write_noise_report(out: Path, result, checkpoint: str, protocol: str, command) -> Path:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    header = ["depth"] + [f"AbsRel {s}" for s in result.settings] + ["R-Rel"]
    rows = [[b] + [result.overall[s][b]["abs_rel"] for s in result.settings] + [result.r_rel(b)]
            for b in BRANCHES]
    if result.pose_off is not None:  # AFNet-Pose: the module-off rows below its own
        off = result.pose_off
        rows = rows + [[f"{b} (pose correction off)"] + [off.overall[s][b]["abs_rel"]
                                                          for s in off.settings] + [off.r_rel(b)]
                       for b in BRANCHES]
    write_csv(out / "noise_bench.csv", header, rows)
    write_json(out / "noise_bench.json", result.as_dict())
    fig, ax = plt.subplots(figsize=(5, 3.5))
    deltas = [s for s in result.settings if s != "ID"]
    for b in BRANCHES:
        ax.plot([float(s) for s in deltas], [result.overall[s][b]["abs_rel"] for s in deltas],
                marker="o", label=b)
        if "ID" in result.settings:
            ax.axhline(result.overall["ID"][b]["abs_rel"], ls=":", lw=1,
                       color=ax.lines[-1].get_color())
    ax.set(xlabel="pose noise delta", ylabel="AbsRel", title="AbsRel against pose noise "
           "(dotted: ID)")
    ax.legend()
    save_figure(fig, out / "abs_rel_vs_delta.png")
    plt.close(fig)
    per_seq = []
    for name, v in result.per_sequence.items():
        per_seq.append(f"### {name}\n\n" + markdown_table(
            header, [[b] + [v[s][b]["abs_rel"] for s in result.settings] + [result.r_rel(b, v)]
                     for b in BRANCHES]))
    frames = result.overall[result.settings[0]]["fuse"]["frames"]
    text = "\n\n".join([
        "# Pose-noise benchmark", "",
        f"AbsRel over {frames} frames of {len(result.sequences)} sequences, ground-truth poses "
        "perturbed as in the paper (Euler angles and translation of each relative pose times "
        "1 + delta for half the samples, 1 - delta for the other half; ID: identity poses and "
        "the reference image as every source). R-Rel = mean + std of AbsRel over the settings.",
        *(["AFNet-Pose (the checkpoint's pose correction module on):"] if result.pose_off else []),
        markdown_table(header, rows[:len(BRANCHES)]), *pose_correction_section(result),
        "![AbsRel against delta](abs_rel_vs_delta.png)",
        "## Per sequence", *per_seq, provenance(checkpoint, protocol, result.sequences, command)])
    write_text(out / "report.md", text + "\n")
    write_report_html(out / "report.md")
    return out / "report.md"
