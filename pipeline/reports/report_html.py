"""`report.html` beside every `report.md`: one self-contained page to review in a browser.

`write_report_html(report_md)` turns the Markdown report (its tables, its
figures) into HTML with every PNG embedded (data: URIs, so the one file can be
mailed or attached to a CI run), and adds a section per mapping run found with
the report: the run folder itself, `runs/*/` (afmap table) or `run/` (afmap
demo). A run's section has the trajectory top view (estimated, ground truth,
the final map's points, from above: x right, z forward), a few frames as
image | fused depth | depth error (the viewer's colour maps and ranges:
pipeline/mapping/recording_layout.py DEPTH_COLORMAP_RANGE, ERROR_COLORMAP_RANGE), and links to
its recording and metrics with the command that opens the recording (`afmap view`).

A run without a recording (record.enabled=false) gets its top view from
poses.txt and its frames from depth/fuse/ alone.

A run that adapted (`--adapt`, metrics.json's `adaptation`) gets an Adaptation part
(pipeline/reports/adaptation_section.py): steps, minutes, why it declined where it did, the
loss over the steps, the compared frames' metrics before and after, and their fused depth
unadapted against adapted from the recording. A run's own report.md has its text and
tables too.

`write_run_report(run_dir)` writes a run's own report.md (from its
metrics.json and manifest.json) and its report.html; `afmap run` calls it.
"""
from __future__ import annotations

import base64
import html
import json
import re
from pathlib import Path

import numpy as np

from afmap_core import kitti_io
from afmap_core.atomic import write_text
from pipeline.mapping import recording_layout as RL
from pipeline.mapping.recording_layout import (DEPTH_COLORMAP, DEPTH_COLORMAP_RANGE, ERROR_COLORMAP,
                                               ERROR_COLORMAP_RANGE)
from pipeline.mapping.recording_reader import read_final_geometry, read_frame_images
from pipeline.mapping.run_outputs import MANIFEST, MAP, MESH, METRICS, POSES, RECORDING
from pipeline.reports.adaptation_section import (HEADING as ADAPTATION_HEADING,
                                                 adaptation_block, adaptation_figures,
                                                 adaptation_markdown)
from pipeline.reports.report_files import png_data_uri
from slam_adapters.trajectory import read_kitti

#: Frames shown per run (first, middle, last, ...), and runs given a section.
FRAMES_PER_RUN = 3
MAX_RUNS = 16

_CSS = """
body { font-family: system-ui, sans-serif; margin: 2em auto; max-width: 1200px; color: #222;
       padding: 0 1em; }
table { border-collapse: collapse; margin: 1em 0; }
th, td { border: 1px solid #ccc; padding: 0.3em 0.6em; text-align: right; }
th { background: #f0f0f0; }
td:first-child, th:first-child { text-align: left; }
img { max-width: 100%; }
code { background: #f4f4f4; padding: 0 0.2em; }
section.run { border-top: 2px solid #ddd; margin-top: 2em; }
.figures { display: flex; flex-wrap: wrap; gap: 1em; align-items: flex-start; }
"""


# ------------------------------------------------------------------ Markdown to HTML
def markdown_to_html(text: str) -> str:
    from markdown_it import MarkdownIt

    return MarkdownIt("commonmark", {"html": False}).enable("table").render(text)


def _embed_images(body: str, folder: Path) -> str:
    """Local <img src="x.png"> -> data: URIs (the page is then one file)."""

    def repl(m: re.Match) -> str:
        src = html.unescape(m.group(2))
        path = folder / src
        if re.match(r"^[a-z]+:", src) or not path.is_file():
            return m.group(0)
        mime = "image/png" if path.suffix.lower() == ".png" else "image/jpeg"
        data = base64.b64encode(path.read_bytes()).decode()
        return f'{m.group(1)}data:{mime};base64,{data}{m.group(3)}'

    return re.sub(r'(<img[^>]*\bsrc=")([^"]+)(")', repl, body)


# ------------------------------------------------------------------ runs
def find_runs(folder: Path) -> list[Path]:
    """The mapping runs of a report folder: itself, runs/*/ or run/ (those with a manifest)."""
    candidates = [folder] + sorted(folder.glob("runs/*")) + [folder / "run"]
    return [c for c in candidates if (c / MANIFEST).is_file()][:MAX_RUNS]


def _frames_from_recording(rrd: Path, count: int) -> list[dict]:
    """Up to `count` frames (evenly spread) with image, d_fuse and error from the recording
    (decoded whatever their encoding: raw, JPEG image, 16-bit PNG depth)."""
    wanted = {RL.IMAGE: "image", RL.DEPTH_FUSE: "depth", RL.DEPTH_ERROR: "error"}
    rows: dict[int, dict] = {}
    for entity, by_frame in read_frame_images(rrd, wanted).items():
        for f, img in by_frame.items():
            rows.setdefault(f, {})[wanted[entity]] = img
    usable = sorted(f for f, r in rows.items() if "image" in r and "depth" in r)
    if not usable:
        return []
    pick = sorted({usable[int(round(i))] for i in np.linspace(0, len(usable) - 1, count)})
    return [dict(rows[f], frame=f) for f in pick]


def _frames_from_depth_pngs(run_dir: Path, count: int) -> list[dict]:
    files = sorted((run_dir / "depth" / "fuse").glob("*.png"))
    if not files:
        return []
    pick = sorted({files[int(round(i))] for i in np.linspace(0, len(files) - 1, count)})
    return [{"frame": int(p.stem), "depth": kitti_io.read_depth_png(p)} for p in pick]


def _geometry(run_dir: Path):
    """(estimated centres by name, ground-truth centres, map points) of a run."""
    rrd = run_dir / RECORDING
    if rrd.is_file():
        g = read_final_geometry(rrd)
        return g.trajectories, g.ground_truth, g.map_points
    if (run_dir / POSES).is_file():
        return {"estimated": read_kitti(run_dir / POSES).poses[:, :3, 3]}, None, None
    return {}, None, None


def _top_view(run_dir: Path, label: str):
    import matplotlib.pyplot as plt

    trajs, gt, pts = _geometry(run_dir)
    if not trajs and gt is None:
        return None
    fig, ax = plt.subplots(figsize=(5, 5))
    if pts is not None and len(pts):
        step = max(1, len(pts) // 20000)
        ax.scatter(pts[::step, 0], pts[::step, 2], s=0.3, c="0.6", label="map", rasterized=True)
    if gt is not None:
        ax.plot(gt[:, 0], gt[:, 2], "--", color="#28c850", lw=2, label="ground truth")
    for name, c in trajs.items():
        ax.plot(c[:, 0], c[:, 2], color="#e65a1e", lw=1.5, label=name)
    ax.set(xlabel="x (m)", ylabel="z (m)", title=f"{label}: from above")
    ax.set_aspect("equal", adjustable="datalim")
    ax.legend(fontsize=8, markerscale=10)
    uri = png_data_uri(fig)
    plt.close(fig)
    return uri


def _frames_figure(frames: list[dict]):
    import matplotlib.pyplot as plt

    cols = [c for c in ("image", "depth", "error") if any(c in f for f in frames)]
    titles = {"image": "image", "depth": "fused depth (m)", "error": "|d_fuse - gt| (m)"}
    h, w = frames[0]["depth"].shape
    fig, axes = plt.subplots(len(frames), len(cols), squeeze=False,
                             figsize=(3.6 * len(cols), 3.6 * len(cols) * h / w / len(cols)
                                      * len(frames) + 0.6 * len(frames)))
    for r, f in enumerate(frames):
        for c, kind in enumerate(cols):
            ax = axes[r][c]
            ax.set_xticks([])
            ax.set_yticks([])
            if kind not in f:
                continue
            if kind == "image":
                im = f["image"]
                ax.imshow(im, cmap="gray" if im.ndim == 2 else None)
            else:
                rng, cmap = ((DEPTH_COLORMAP_RANGE, DEPTH_COLORMAP) if kind == "depth"
                             else (ERROR_COLORMAP_RANGE, ERROR_COLORMAP))
                d = np.ma.masked_equal(np.asarray(f[kind], np.float32), 0)
                m = ax.imshow(d, cmap=cmap.lower(), vmin=rng[0], vmax=rng[1])
                fig.colorbar(m, ax=ax, fraction=0.03, pad=0.01)
            ax.set_title(f"frame {f['frame']}: {titles[kind]}", fontsize=8)
    uri = png_data_uri(fig)
    plt.close(fig)
    return uri


def run_section(run_dir: Path, report_folder: Path, with_adaptation_text: bool = True) -> str:
    """The HTML of one run: top view, frames, its adaptation (where it adapted), links.

    with_adaptation_text: False leaves the adaptation's text and tables out (the page's
    report.md, the run's own, already has them), keeping its figures."""
    import matplotlib
    matplotlib.use("Agg")

    label = run_dir.resolve().name
    rel = run_dir.relative_to(report_folder).as_posix() if run_dir != report_folder else "."
    parts = [f'<section class="run"><h2>Run {html.escape(label)}</h2>']
    summary = _metrics_line(run_dir)
    if summary:
        parts.append(f"<p>{html.escape(summary)}</p>")
    figures = []
    top = _top_view(run_dir, label)
    if top:
        figures.append(f'<img alt="trajectory top view of {html.escape(label)}" src="{top}">')
    rrd = run_dir / RECORDING
    frames = _frames_from_recording(rrd, FRAMES_PER_RUN) if rrd.is_file() else []
    if not frames:
        frames = _frames_from_depth_pngs(run_dir, FRAMES_PER_RUN)
    if frames:
        figures.append(f'<img alt="frames of {html.escape(label)}" src="{_frames_figure(frames)}">')
    parts.append('<div class="figures">' + "".join(figures) + "</div>")
    block = adaptation_block(_read_metrics(run_dir))
    if block is not None:
        parts.append(_adaptation_html(block, rrd, with_adaptation_text))
    links = [f'<a href="{rel}/metrics.json">metrics.json</a>'] \
        if (run_dir / METRICS).is_file() else []
    if rrd.is_file():
        links.insert(0, f'<a href="{rel}/run.rrd">recording run.rrd</a> '
                        f'({rrd.stat().st_size / 2**20:.1f} MiB; open it with '
                        f'<code>afmap view {html.escape(str(run_dir))} --web</code>)')
    if links:
        parts.append("<p>" + " · ".join(links) + "</p>")
    parts.append("</section>")
    return "\n".join(parts)


def _adaptation_html(block: dict, rrd: Path, with_text: bool) -> str:
    """A run's adaptation (pipeline.reports.adaptation_section): its text and tables unless
    told not to, the loss plot and the compared frames' depth unadapted against adapted."""
    parts = ['<div class="adaptation"><h3>Adaptation</h3>']
    if with_text:
        parts.append(markdown_to_html(adaptation_markdown(block, heading=False)))
    figures = adaptation_figures(block, rrd)
    if figures:
        parts.append('<div class="figures">' + "".join(figures) + "</div>")
    if block.get("compared_frames") and not rrd.is_file():
        parts.append("<p>The compared frames' depth images are in the recording, and this run "
                     "did not record (record.enabled).</p>")
    parts.append("</div>")
    return "\n".join(parts)


def _read_metrics(run_dir: Path) -> dict:
    """The run's metrics.json, or {} where it has none (or none that reads)."""
    try:
        m = json.loads((run_dir / METRICS).read_text())
    except (OSError, ValueError):
        return {}
    return m if isinstance(m, dict) else {}


def _metrics_line(run_dir: Path) -> str:
    m = _read_metrics(run_dir)
    if not m:
        return ""
    bits = [f"pose source {m.get('pose_source')}", f"{m.get('frames')} frames"]
    for b, v in (m.get("depth") or {}).items():
        if v.get("frames"):
            bits.append(f"AbsRel {b} {v['abs_rel']:.4f}")
    if m.get("trajectory"):
        bits.append(f"ATE {m['trajectory']['ate']['rmse']:.3f} m")
    return ", ".join(bits)


# ------------------------------------------------------------------ pages
def write_report_html(report_md: str | Path, runs: list[Path] | None = None) -> Path:
    """Write report.html beside `report_md` (see the module doc); returns its path.

    runs: the run folders to give a section (default: `find_runs` of the folder).
    """
    report_md = Path(report_md)
    folder = report_md.parent
    text = report_md.read_text()
    title = next((ln[2:].strip() for ln in text.splitlines() if ln.startswith("# ")), "afmap report")
    body = _embed_images(markdown_to_html(text), folder)
    runs = find_runs(folder) if runs is None else runs
    own_adaptation = any(ln.strip() == ADAPTATION_HEADING for ln in text.splitlines())
    sections = [run_section(r, folder, not (own_adaptation and r.resolve() == folder.resolve()))
                for r in runs]
    if len(runs) > 1 and any((r / RECORDING).is_file() for r in runs):
        dirs = " ".join(str(r) for r in runs if (r / RECORDING).is_file())
        sections.insert(0, "<p>Compare the runs side by side in one viewer: "
                           f"<code>afmap view {html.escape(dirs)} --web</code></p>")
    page = (f"<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
            f"<title>{html.escape(title)}</title><style>{_CSS}</style></head><body>\n"
            f"{body}\n{''.join(sections)}\n</body></html>\n")
    out = folder / "report.html"
    write_text(out, page)
    return out


def write_run_report(run_dir: str | Path) -> Path:
    """report.md (from metrics.json and manifest.json) and report.html of a mapping run."""
    run_dir = Path(run_dir)
    m = json.loads((run_dir / METRICS).read_text())
    try:
        manifest = json.loads((run_dir / MANIFEST).read_text())
    except (OSError, ValueError):
        manifest = {}
    seq = (manifest.get("identity") or {}).get("sequence", "?")
    lines = [f"# afmap run: {Path(seq).name if seq != '?' else run_dir.name}", "",
             f"Sequence `{seq}`, {m.get('frames')} frames. Pose source: {m.get('pose_source')}. "
             f"Protocol: {m.get('protocol')} (ground truth: {m.get('ground_truth')}). "
             f"Pose status: " + ", ".join(f"{k} {v}" for k, v in (m.get("pose_status") or {}).items())
             + ".", "",
             "| depth | AbsRel | SqRel | RMSE | RMSE log | a1 | frames |",
             "|---|---|---|---|---|---|---|"]
    for b, v in (m.get("depth") or {}).items():
        if v.get("frames"):
            lines.append(f"| {b} | {v['abs_rel']:.4f} | {v['sq_rel']:.4f} | {v['rmse']:.3f} | "
                         f"{v['rmse_log']:.4f} | {v['a1']:.3f} | {v['frames']} |")
    if m.get("trajectory"):
        t = m["trajectory"]
        lines += ["", f"Trajectory: ATE {t['ate']['rmse']:.3f} m over "
                      f"{t['drift']['path_length_m']:.1f} m."]
    block = adaptation_block(m)
    if block is not None:
        lines += ["", adaptation_markdown(block)]
    files = [f"[`{n}`]({n})" for n in (MAP, MESH, RECORDING, METRICS, MANIFEST)
             if (run_dir / n).is_file()]
    lines += ["", "Files: " + ", ".join(files) + "."]
    timings = manifest.get("timings_s") or {}
    if timings:
        lines += ["", "Timings (s): " + ", ".join(f"{k} {v:.1f}" for k, v in timings.items())]
    if manifest.get("command"):
        lines += ["", f"Command: `{' '.join(manifest['command'])}`"]
    write_text(run_dir / "report.md", "\n".join(lines) + "\n")
    return write_report_html(run_dir / "report.md")
