"""The SLAM-pose table's report folder: report.md, slam_table.{csv,json}, a top view of the
trajectories per sequence, and report.html (pipeline.experiments.slam_table makes the table)."""
from __future__ import annotations

from pathlib import Path

from afmap_core.atomic import write_text
from configs.model import BRANCHES
from pipeline.mapping.run_outputs import POSES, safe_name
from pipeline.reports.report_files import (fmt, markdown_table, provenance, save_figure, write_csv,
                                           write_json)
from pipeline.reports.report_html import write_report_html
from slam_adapters.metrics import align_poses
from slam_adapters.trajectory import read_kitti


def write_table_report(out: Path, table, seqs, base, command) -> Path:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = {"fuse": "AbsRel fused", "single": "AbsRel single-view", "multi": "AbsRel multi-view"}
    header = ["sequence", "row"] + table.sources
    rows, csv_rows, failures = [], [], []
    for label in table.sequences:
        cells = [table.cells[(label, s)] for s in table.sources]
        rows.append([label, "ATE (m)"] + [("failed" if c.error else fmt(c.ate, 3)) for c in cells])
        csv_rows.append([label, "ate_m"] + [("failed" if c.error else c.ate) for c in cells])
        for b in BRANCHES:
            rows.append(["", names[b]] + [("failed" if c.error else fmt(c.abs_rel(b))) for c in cells])
            csv_rows.append([label, f"abs_rel_{b}"] + [("failed" if c.error else c.abs_rel(b))
                                                       for c in cells])
        if any(c.pose_correction_share is not None for c in cells):  # an AFNet-Pose checkpoint
            rows.append(["", "AFNet-Pose: sources on its pose"] + [
                "failed" if c.error else fmt(c.pose_correction_share, 3) for c in cells])
            csv_rows.append([label, "pose_correction_share"] + [
                "failed" if c.error else c.pose_correction_share for c in cells])
        for s, c in zip(table.sources, cells):
            if c.error:
                failures.append(f"- **{label} / {s}** failed: {c.error}")
    write_csv(out / "slam_table.csv", ["sequence", "row"] + table.sources, csv_rows)
    write_json(out / "slam_table.json", {
        "sources": table.sources, "sequences": table.sequences,
        "cells": {f"{q}|{s}": {"run": str(c.run_dir), "error": c.error,
                               "ate_m": c.ate if not c.error else None,
                               "abs_rel": {b: c.abs_rel(b) for b in BRANCHES} if not c.error else None,
                               "pose_correction": (c.metrics or {}).get("pose_correction")}
                  for (q, s), c in table.cells.items()}})
    plots = []
    for label, seq in seqs:
        if isinstance(seq, Exception):  # a sequence that could not be opened: no plot
            continue
        fig, ax = plt.subplots(figsize=(5, 5))
        if seq.gt_poses is not None:
            ax.plot(seq.gt_poses[:, 0, 3], seq.gt_poses[:, 2, 3], "k--", lw=2, label="ground truth")
        for s in table.sources:
            c = table.cells[(label, s)]
            if c.error or s == "gt":
                continue
            tr = read_kitti(c.run_dir / POSES)
            P = tr.poses
            if seq.gt_poses is not None:
                P = align_poses(tr, seq.gt_poses, "se3" if tr.metric else "sim3")[0]
            ax.plot(P[:, 0, 3], P[:, 2, 3], label=s)
        ax.set(xlabel="x (m)", ylabel="z (m)", title=f"trajectories from above: {label}")
        ax.set_aspect("equal", adjustable="datalim")
        ax.legend(fontsize=8)
        name = f"trajectories_{safe_name(label)}.png"
        save_figure(fig, out / name)
        plt.close(fig)
        plots.append(f"![{label}]({name})")
    runs = "\n".join(f"- {q} / {s}: [`{c.run_dir.relative_to(out)}`]({c.run_dir.relative_to(out)}/metrics.json)"
                     for (q, s), c in table.cells.items())
    text = "\n\n".join([
        "# Depth under SLAM poses", "",
        "AbsRel of AFNet's fused, single-view and multi-view depth per sequence when the "
        "network is fed the poses of each source, with that source's trajectory error (ATE "
        "RMSE after SE(3) alignment, Sim(3) for monocular) above its depth rows "
        "(the paper's SLAM-pose table).",
        markdown_table(header, rows),
        ("## Failed runs\n\n" + "\n".join(failures)) if failures else "",
        "## Trajectories", *plots, "## Runs", runs,
        provenance(base.depth.checkpoint, base.evaluation.protocol, table.sequences, command)])
    write_text(out / "report.md", text + "\n")
    write_report_html(out / "report.md")
    return out / "report.md"
