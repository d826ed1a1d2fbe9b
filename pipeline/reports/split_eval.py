"""report.md of `afmap eval`: the KITTI depth table per drive and overall, the paper's
protocol beside the standard one (from the evaluation's metrics.json)."""
from __future__ import annotations

from pathlib import Path

from afmap_core.atomic import write_text

#: The table's columns: (metrics.json key, header), as the paper's Table 1 orders them.
COLUMNS = (("abs_rel", "AbsRel"), ("sq_rel", "SqRel"), ("rmse", "RMSE"),
           ("rmse_log", "RMSElog"), ("a1", "δ<1.25"), ("a2", "δ<1.25²"), ("a3", "δ<1.25³"))
PROTOCOL_ROWS = (("afnet", "paper (AFNet)"), ("kitti", "standard KITTI"),
                 ("kitti_median", "standard, median-scaled"))


def _cell(v) -> str:
    return "n/a" if v is None else f"{v:.4f}"


def report_markdown(m: dict) -> str:
    a, k = m["protocols"]["afnet"], m["protocols"]["kitti"]
    lines = [
        "# KITTI depth evaluation", "",
        f"Split `{m['split']}` ({m['frames']} frames, {len(m['drives'])} drives), data root "
        f"`{m['data_root']}`.", "",
        f"- ground truth: {m['ground_truth_description']}",
        f"- depth: AFNet's `{m['branch']}` branch, checkpoint `{m['checkpoint']}`, inference "
        f"size {m['inference_size'][0]}x{m['inference_size'][1]}, upsampled to the image's "
        "size and scored as a 16-bit PNG stores it",
        f"- poses: `{m['pose_source']}` on each drive",
        f"- paper protocol: {a['min_depth']:g}..{a['max_depth']:g} m, {a['crop']} crop; standard "
        f"protocol: {k['min_depth']:g}..{k['max_depth']:g} m, {k['crop']} crop (raw, and with "
        "per-image median scaling)",
        "- per-image metrics averaged over the frames with ground truth", "",
        "| drive | protocol | frames | " + " | ".join(h for _, h in COLUMNS) + " |",
        "| --- | --- | ---: | " + " | ".join("---:" for _ in COLUMNS) + " |",
    ]
    rows = [*m["drives"].items(), ("**overall**", m["overall"])]
    for label, s in rows:
        for key, name in PROTOCOL_ROWS:
            v = s[key]
            lines.append(f"| {label} | {name} | {v['frames']} | "
                         + " | ".join(_cell(v[c]) for c, _ in COLUMNS) + " |")
    missing = m["overall"]["kitti"]["frames_without_gt"]
    if missing:
        lines += ["", f"{missing} frames had no valid ground-truth pixel and are not averaged."]
    r = m["overall"]["scale_ratio"]
    if r.get("median") is not None:
        lines += ["", f"Median-scaling ratio (overall): median {r['median']:.3f}, std of "
                      f"ratio / median {r['std_over_median']:.3f}."]
    lines += ["", "Per drive and overall: metrics.json, metrics.csv; per frame: frames.csv.", ""]
    return "\n".join(lines)


def write_eval_report(out_dir: str | Path, metrics: dict) -> Path:
    path = Path(out_dir) / "report.md"
    write_text(path, report_markdown(metrics))
    return path
