"""The demo's report.md: its depth metrics, trajectory error, outputs and timings."""
from __future__ import annotations

from pathlib import Path

from afmap_core.atomic import write_text


def write_demo_report(path: Path, summary) -> None:
    m = summary.metrics
    lines = ["# afmap demo", "", f"Sequence: synthetic, {summary.frames} frames. "
             f"Pose source: {m.get('pose_source')}. Protocol: {m.get('protocol')} "
             f"(ground truth: {m.get('ground_truth')}).", "",
             "| depth | AbsRel | SqRel | RMSE | RMSE log | a1 |", "|---|---|---|---|---|---|"]
    for b, v in m.get("depth", {}).items():
        lines.append(f"| {b} | {v['abs_rel']:.4f} | {v['sq_rel']:.4f} | {v['rmse']:.3f} | "
                     f"{v['rmse_log']:.4f} | {v['a1']:.3f} |")
    if m.get("trajectory"):
        t = m["trajectory"]
        lines += ["", f"Trajectory: ATE {t['ate']['rmse']:.3f} m over "
                      f"{t['drift']['path_length_m']:.1f} m."]
    lines += ["", f"Map: `{summary.paths.get('map')}` ({summary.map_points} points); mesh: "
                  f"`{summary.paths.get('mesh')}` ({summary.mesh_triangles} triangles); "
                  f"recording: `{summary.paths.get('recording')}`.",
              "", "Timings (s): " + ", ".join(f"{k} {v:.1f}" for k, v in summary.timings.items())]
    write_text(path, "\n".join(lines) + "\n")
