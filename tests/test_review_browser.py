"""Reviewing a run in the browser: the web viewer and report.html, drawn by a real Chromium.

A small demo-like run (a synthetic sequence, 6 frames at 320x96, the shipped
checkpoint, ground-truth poses) is made once into runs/review_test/run (kept
after the test, so the screenshots can be looked at: runs/ is git-ignored;
AFMAP_REVIEW_OUT puts it elsewhere). A headless Chromium (Debian's package,
software GL through SwiftShader, driven by Playwright) opens rerun's web viewer
on the run's recording (`afmap view --web`'s code path) and the run's
report.html, waits until each has drawn, and saves the screenshots under the
run folder (screenshots/viewer.png, screenshots/report.png).

"Not blank" is measured on the screenshots: the viewer's own interface is grey
and white, so what the data adds is colour: the depth maps (Turbo) and the map
points. The test asks for a share of saturated pixels in the region of the 3D
view and in that of the 2D views (thresholds well below what a drawn page shows,
well above what the empty interface shows; numbers in the asserts). The
blueprint's views are checked by name in the .rrd (rerun's reader): the
viewer draws them on a canvas, so the page has no text to search.

Skips with the reason where no Chromium (or Playwright) can be found. The browser
helpers are benchmarks/browser_checks.py's (benchmarks/bench_viewer.py times the same open).
"""
from __future__ import annotations

import os
import shutil
from pathlib import Path

import numpy as np
import pytest
from conftest import REPO

from benchmarks.browser_checks import (FRAME_BOX, MAP_BOX, BrowserMissing, find_browser,
                                       open_page, pixel_stats, viewer_ready, wait_drawn)

#: Minutes-scale module: left out of the fast tier (`make test-fast`).
pytestmark = pytest.mark.slow

SEQUENCE = "synth:4321:6:320x96"
#: gt against orb-mono needs a sequence monocular ORB can initialise on: 640x192 (half KITTI)
#: and 40 frames. The short ones have too little parallax: the generator's car brakes to a
#: stop in the middle of the sequence, so 20 frames cover about 2 m, and orb-mono rightly
#: holds (LOST at every frame of synth:11:20:320x96, synth:4500:20:416x128 and
#: synth:4321:20:640x192; TRACKED at all 40 of this one, measured 2026-12-16).
MONO_SEQUENCE = "synth:4000:40:640x192"
MONO_FRAMES = 40


def require_browser():
    """(playwright's sync_playwright, chromium path), or skip naming what is missing."""
    try:
        return find_browser()
    except BrowserMissing as exc:
        pytest.skip(str(exc))


# ------------------------------------------------------------------ the run
def _map(cfg, seq, run_dir: Path) -> None:
    """Run (or resume, or reuse) the mapping run; a folder left by another code version,
    config or checkpoint is that run's, so it is made again from scratch."""
    from afmap_core.errors import DataError
    from pipeline.mapping.mapping_run import MappingRun

    try:
        MappingRun(cfg, seq, run_dir, progress=False).run()
    except DataError as exc:
        if "holds another run" not in str(exc):
            raise
        shutil.rmtree(run_dir)
        MappingRun(cfg, seq, run_dir, progress=False).run()


def _out_root() -> Path:
    return Path(os.environ.get("AFMAP_REVIEW_OUT", REPO / "runs" / "review_test"))


@pytest.fixture(scope="module")
def review_run() -> Path:
    """A complete small run with its recording, report.md and report.html."""
    from configs.run import RunConfig
    from pipeline.data.sequence_spec import open_sequence
    from pipeline.reports.report_html import write_run_report

    root = _out_root()
    run_dir = root / "run"
    seq = open_sequence(SEQUENCE, cache_dir=root / "cache", progress=False)
    _map(RunConfig(poses="gt"), seq, run_dir)
    write_run_report(run_dir)
    return run_dir


@pytest.fixture(scope="module")
def second_run(review_run) -> Path:
    """The same sequence under another pose source (orb-stereo); its depth is the ground
    truth's, so the run costs no network time: it is here for the side-by-side view."""
    from configs.loading import load
    from configs.run import RunConfig
    from pipeline.data.sequence_spec import open_sequence

    root = _out_root()
    seq = open_sequence(SEQUENCE, cache_dir=root / "cache", progress=False)
    cfg = load(RunConfig, None, {"poses": "orb-stereo", "depth.source": "ground-truth"})
    _map(cfg, seq, root / "run_orb-stereo")
    return root / "run_orb-stereo"


@pytest.fixture(scope="module")
def gt_and_mono_runs() -> tuple[Path, Path]:
    """gt and orb-mono (its default scale policy) runs of MONO_SEQUENCE, fused from the
    ground-truth depth (no network time): what a reviewer compares."""
    from configs.loading import load
    from configs.run import RunConfig
    from pipeline.data.sequence_spec import open_sequence

    root = _out_root()
    seq = open_sequence(MONO_SEQUENCE, cache_dir=root / "cache", progress=False)
    runs = []
    for source in ("gt", "orb-mono"):
        cfg = load(RunConfig, None, {"poses": source, "depth.source": "ground-truth"})
        _map(cfg, seq, root / "mono_pair" / f"run_{source}")
        runs.append(root / "mono_pair" / f"run_{source}")
    return runs[0], runs[1]


# ------------------------------------------------------------------ tests
def test_blueprint_views_and_pose_status_in_the_recording(review_run):
    from rerun.chunk import RrdReader

    from pipeline.mapping import recording_layout as RL
    from slam_adapters.trajectory import read_status
    from pipeline.mapping import recording_checks as RC

    rrd = review_run / "run.rrd"
    assert RC.check_recording(rrd, range(6), RL.entities_per_frame("gt", depth_error=True,
                                                                  abs_rel=True)) == []
    names = RC.read_blueprint_view_names(rrd)
    assert set(RL.VIEW_NAMES) <= names, set(RL.VIEW_NAMES) - names
    # The status plot reads as poses.status.txt: PoseStatus values, frame by frame.
    want = read_status(review_run / "poses.status.txt", 6)
    got = {}
    for chunk in RrdReader(rrd).stream():
        if chunk.entity_path.strip("/") == RL.POSE_STATUS_CODE and not chunk.is_static:
            b = chunk.to_record_batch()
            for f, v in zip(b.column("frame").to_pylist(), b.column("Scalars:scalars").to_pylist()):
                got[f] = v[0]
    assert [got[f] for f in range(6)] == [float(s) for s in want]
    assert RL.status_code("recovered") == 1 and RL.status_code("lost") == 3
    assert RL.status_code(2) == 2 and RL.status_code("TRACKED") == 0
    with pytest.raises(ValueError, match="pose status 'nonsense' is none of 0 TRACKED"):
        RL.status_code("nonsense")


def test_side_by_side_comparison_of_two_runs(review_run, second_run, tmp_path):
    from pipeline.mapping.viewer import find_recordings, recordings_to_open
    from pipeline.mapping.recording_reader import read_final_geometry
    from pipeline.mapping import recording_checks as RC

    runs = find_recordings([review_run, second_run])
    assert [r.label for r in runs] == ["run", "run_orb-stereo"]
    rrds = recordings_to_open(runs, compare=True, tmp=tmp_path)
    assert rrds[:-1] == [r.rrd for r in runs]
    names = RC.read_blueprint_view_names(rrds[-1])
    assert {"All runs: trajectories and maps", "run: map and trajectory",
            "run_orb-stereo: map and trajectory"} <= names
    entities = RC.read_recording_index(rrds[-1]).static
    for label, source in (("run", "gt"), ("run_orb-stereo", "orb-stereo")):
        assert f"runs/{label}/trajectory/{source}" in entities
        assert f"runs/{label}/map" in entities
    assert "ground_truth" in entities
    # What the comparison is made of: each run's last trajectory, ground truth and map.
    geo = read_final_geometry(runs[0].rrd)
    assert geo.trajectories["gt"].shape == (6, 3) and geo.ground_truth.shape == (6, 3)
    assert geo.map_points is not None and len(geo.map_points) > 1000
    assert geo.map_colours is not None and geo.map_colours.shape == geo.map_points.shape


def test_web_viewer_draws_the_run(review_run):
    sync_playwright, exe = require_browser()
    from pipeline.mapping.viewer import serve_web

    shots = review_run / "screenshots"
    shots.mkdir(exist_ok=True)
    with serve_web([review_run / "run.rrd"], log_dir=review_run) as viewer, \
            sync_playwright() as p:
        with open_page(p, exe) as page:
            page.goto(viewer.url, timeout=120_000)
            stats, seconds = wait_drawn(page, shots / "viewer.png", viewer_ready)
    print(f"viewer drawn after {seconds:.1f} s: {stats}")
    # A drawn viewer: > 1 % saturated pixels over the 3D map, > 10 % over the 2D views
    # (the depth maps fill them); the empty interface has ~0 % in both.
    assert pixel_stats(shots / "viewer.png", MAP_BOX)["colourful"] > 0.01
    assert pixel_stats(shots / "viewer.png", FRAME_BOX)["colourful"] > 0.10
    assert stats["std"] > 10 and stats["colours"] > 200


def test_report_html_draws(review_run):
    sync_playwright, exe = require_browser()
    html = review_run / "report.html"
    text = html.read_text()
    assert "<table>" in text and "data:image/png;base64," in text and "run.rrd" in text
    shots = review_run / "screenshots"
    shots.mkdir(exist_ok=True)
    with sync_playwright() as p:
        with open_page(p, exe) as page:
            page.goto(html.as_uri(), timeout=60_000)
            page.wait_for_load_state("load")
            n_img = page.evaluate("Array.from(document.images).filter("
                                  "i => i.complete && i.naturalWidth > 0).length")
            page.screenshot(path=str(shots / "report.png"), full_page=True)
    assert n_img >= 2                           # the top view and the frames, decoded
    stats = pixel_stats(shots / "report.png")
    # The page is mostly white text and tables; its figures (Turbo depth, Inferno error)
    # bring > 2 % saturated pixels.
    assert stats["colourful"] > 0.02 and stats["std"] > 20, stats


def test_report_html_of_a_table_folder(review_run, second_run, tmp_path):
    """A table's report folder: report.md with a plot, runs/*/ -> one section per run,
    the plot embedded, the command that opens every run side by side."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from pipeline.mapping.viewer import find_recordings
    from pipeline.reports.report_html import write_report_html

    (tmp_path / "runs").mkdir()
    for run in (review_run, second_run):
        (tmp_path / "runs" / run.name).symlink_to(run, target_is_directory=True)
    fig, ax = plt.subplots()
    ax.plot([0, 1], [0, 1])
    fig.savefig(tmp_path / "plot.png")
    plt.close(fig)
    (tmp_path / "report.md").write_text("# Depth under SLAM poses\n\n| a | b |\n|---|---|\n"
                                        "| 1 | 2 |\n\n![plot](plot.png)\n")
    html = write_report_html(tmp_path / "report.md").read_text()
    assert "<h1>Depth under SLAM poses</h1>" in html and "<table>" in html
    assert 'src="plot.png"' not in html and html.count("data:image/png;base64,") >= 5
    assert "Run run</h2>" in html and "Run run_orb-stereo</h2>" in html
    assert "afmap view" in html and 'href="runs/run/run.rrd"' in html
    assert [r.label for r in find_recordings([tmp_path])] == ["run", "run_orb-stereo"]


def test_afmap_view_compares_gt_and_orb_mono_runs(gt_and_mono_runs, tmp_path, monkeypatch, capsys):
    """`afmap view RUN_gt RUN_orbmono`, one command: one viewer gets both runs' recordings and
    the comparison recording, which holds both trajectories, both maps and the ground truth,
    the monocular run Sim(3)-aligned to it. The viewer itself is replaced by a stub that keeps
    what it was given (the comparison lives in a folder the command removes on exit)."""
    import json

    from pipeline.cli import main
    from pipeline.mapping import viewer as view
    from pipeline.mapping.recording_reader import read_final_geometry
    from slam_adapters.metrics import umeyama
    from pipeline.mapping import recording_checks as RC
    from slam_adapters.trajectory import PoseStatus, read_status

    gt_run, mono_run = gt_and_mono_runs
    status = read_status(mono_run / "poses.status.txt", MONO_FRAMES)
    assert int(np.sum(status == PoseStatus.TRACKED)) >= MONO_FRAMES // 2, status
    assert json.loads((mono_run / "metrics.json").read_text())["trajectory"]["metric"] is False

    opened: list[list[Path]] = []

    def viewer(cmd):
        kept = []
        for arg in cmd[1:]:
            shutil.copy(arg, tmp_path / f"{len(kept)}_{Path(arg).name}")
            kept.append(tmp_path / f"{len(kept)}_{Path(arg).name}")
        opened.append(kept)
        return 0

    monkeypatch.setattr(view, "viewer_executable", lambda: "rerun")
    monkeypatch.setattr(view.subprocess, "call", viewer)
    assert main(["view", str(gt_run), str(mono_run)]) == 0
    out = capsys.readouterr().out
    assert "afmap-compare" in out and "run_orb-mono" in out
    assert len(opened) == 1 and len(opened[0]) == 3          # one viewer: two runs + comparison
    compare = opened[0][2]
    assert {"All runs: trajectories and maps", "run_gt: map and trajectory",
            "run_orb-mono: map and trajectory"} <= RC.read_blueprint_view_names(compare)
    geo = {}
    for run, rrd in zip(("run_gt", "run_orb-mono"), opened[0][:2]):
        geo[run] = read_final_geometry(rrd)
        assert geo[run].map_points is not None and len(geo[run].map_points) > 1000, run
    static = RC.read_recording_index(compare).static
    for label, source in (("run_gt", "gt"), ("run_orb-mono", "orb-mono")):
        assert f"runs/{label}/trajectory/{source}" in static
        assert f"runs/{label}/map" in static and f"runs/{label}/map_tinted" in static
    assert "ground_truth" in static
    # The monocular trajectory is shown aligned: its camera centres in the comparison are
    # those of the run's recording under the Sim(3) fit to the ground truth.
    from rerun.chunk import RrdReader

    shown = {}
    for chunk in RrdReader(compare).stream():
        entity = chunk.entity_path.strip("/")
        if entity.endswith("/trajectory/orb-mono") or entity == "ground_truth":
            strips = chunk.to_record_batch().column("LineStrips3D:strips").to_pylist()[0]
            shown[entity] = np.asarray(strips[0], np.float64)
    mono = geo["run_orb-mono"].trajectories["orb-mono"]
    S = umeyama(mono, geo["run_gt"].ground_truth, with_scale=True)
    np.testing.assert_allclose(shown["runs/run_orb-mono/trajectory/orb-mono"],
                               mono @ S[:3, :3].T + S[:3, 3], atol=1e-3)
    path = np.linalg.norm(np.diff(shown["ground_truth"], axis=0), axis=1).sum()
    err = np.linalg.norm(shown["runs/run_orb-mono/trajectory/orb-mono"] - shown["ground_truth"],
                         axis=1)
    assert err.mean() < 0.1 * path, (err.mean(), path)   # aligned: on top of the ground truth
