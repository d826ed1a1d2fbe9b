"""What `--adapt` did, shown to a reviewer (issue 38): the Adaptation section of a run's
report.md and report.html (pipeline/reports/adaptation_section.py), and the recording's
views of adaptation/* (pipeline/mapping/recording_layout.py). The run folders are written by hand
from metrics.json's `adaptation` block as AdaptationReport.as_dict writes it, so no network
is trained here."""
from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest
import rerun.blueprint as rrb
from rerun.chunk import RrdReader

from pipeline.mapping import recording as R
from pipeline.mapping import recording_layout as RL
from pipeline.reports.adaptation_section import compared_depth, declined, loss_summary
from pipeline.reports.report_html import write_report_html, write_run_report

LOSSES = [0.8123, 0.6, 0.41, 0.2987, 0.3311]


def _metrics(adapted: bool = True, **adaptation) -> dict:
    """A run's metrics.json dict, with an `adaptation` block where `adapted`; `adaptation`
    overrides the block's fields."""
    block = {"steps": len(LOSSES), "seconds": 150.0, "losses": LOSSES, "resumed": False,
             "weights": "run/adapted.pt", "stereo": True, "stopped": "steps",
             "seconds_per_step": 30.0, "compared_frames": [3, 7],
             "protocol": "afnet (at the network's size)",
             "before": {"fuse": _branch(0.2468, 1.357, 4.321, 0.654),
                        "single": _branch(0.3012, 2.0, 5.0, 0.5)},
             "after": {"fuse": _branch(0.1975, 1.111, 3.789, 0.765),
                       "single": _branch(0.2901, 1.9, 4.9, 0.52)}}
    block.update(adaptation)
    m = {"protocol": "afnet", "ground_truth": "lidar", "camera": 2, "frames": 10,
         "pose_source": "gt", "pose_status": {"tracked": 10},
         "depth": {"fuse": {**_branch(0.21, 1.2, 4.0, 0.7), "rmse_log": 0.3, "frames": 10}}}
    if adapted:
        m["adaptation"] = block
    return m


def _branch(abs_rel, sq_rel, rmse, a1) -> dict:
    return {"abs_rel": abs_rel, "sq_rel": sq_rel, "rmse": rmse, "rmse_log": 0.3, "log10": 0.1,
            "a1": a1, "a2": 0.9, "a3": 0.95, "frames": 2, "frames_without_gt": 0}


def _run_folder(path: Path, metrics: dict) -> Path:
    path.mkdir(parents=True, exist_ok=True)
    (path / "metrics.json").write_text(json.dumps(metrics))
    (path / "manifest.json").write_text(json.dumps({"identity": {"sequence": "synth:21"}}))
    return path


def _text(html_page: str) -> str:
    """The page without its embedded images (their base64 could hold any digits)."""
    return re.sub(r"data:image/png;base64,[A-Za-z0-9+/=]+", "PNG", html_page)


def _depth(value: float) -> np.ndarray:
    d = np.full((16, 40), value, np.float32)
    d[0] = 0.0                                    # an invalid row, as the network's may have
    return d


def _recording(path: Path, adapt: bool = True, **kwargs) -> Path:
    """A recording holding only the adaptation: the loss and frames 3 and 7 (unadapted
    10 m / 12 m, adapted 15 m / 18 m)."""
    with R.RunRecording(path, recording_id="adapt-report", **kwargs) as rec:
        if adapt:
            rec.log_adaptation(LOSSES, {3: (_depth(10.0), _depth(15.0)),
                                        7: (_depth(12.0), _depth(18.0))})
    return path


# ------------------------------------------------------------------ report.md / report.html
def test_report_md_shows_steps_minutes_loss_and_before_after(tmp_path):
    run = _run_folder(tmp_path / "run", _metrics())
    write_run_report(run)
    md = (run / "report.md").read_text()
    section = md[md.index("## Adaptation"):]
    assert "Adapted 5 steps in 2.5 min" in section and "stereo partner" in section
    assert "declined" not in section
    # The loss: first, last, min and the step of the min.
    assert "| photometric | 0.8123 | 0.3311 | 0.2987 | 3 |" in section
    # Each branch's figures before and after, and AbsRel's change (0.2468 -> 0.1975: -20.0 %).
    assert "| fuse | 0.2468 | 0.1975 | 1.3570 | 1.1110 | 4.3210 | 3.7890 | 0.6540 | 0.7650 | " \
           "-20.0 % | 2 |" in section
    assert "| single | 0.3012 | 0.2901 |" in section
    assert "Compared frames 3, 7" in section


def test_report_html_of_the_run_has_the_section_once_with_its_loss_plot(tmp_path):
    run = _run_folder(tmp_path / "run", _metrics())
    page = write_run_report(run).read_text()
    text = _text(page)
    assert "<h2>Adaptation</h2>" in text and "<h3>Adaptation</h3>" in text
    # The numbers come from report.md once: the run's section keeps only the figures.
    assert text.count("0.2468") == 1 and text.count("Adapted 5 steps") == 1
    assert 'alt="adaptation loss over the steps" src="data:image/png;base64,' in page
    # No recording: no depth images, and the page says where they would have been.
    assert "compared frames, unadapted against adapted" not in text
    assert "did not record" in text


def test_a_declined_adaptation_says_why_and_has_no_loss(tmp_path):
    run = _run_folder(tmp_path / "run", _metrics(
        steps=0, seconds=0.0, losses=[], weights=None, stopped="no window with parallax",
        seconds_per_step=None))
    page = _text(write_run_report(run).read_text())
    md = (run / "report.md").read_text()
    for text in (md, page):
        assert "Adaptation declined (no window with parallax)" in text
        assert "kept its weights, 0 steps" in text
        assert "photometric" not in text
    assert "adaptation loss over the steps" not in page


def test_max_minutes_is_a_bound_not_a_decline(tmp_path):
    block = _metrics(stopped="max_minutes", seconds=600.0)["adaptation"]
    assert declined(block) is None
    assert declined({**block, "stopped": "no window with parallax"}) == "no window with parallax"
    run = _run_folder(tmp_path / "run", _metrics(stopped="max_minutes", seconds=600.0))
    write_run_report(run)
    assert "Adapted 5 steps in 10.0 min (its time bound (max_minutes) ran out" \
        in (run / "report.md").read_text()


def test_resumed_weights_are_said_so(tmp_path):
    run = _run_folder(tmp_path / "run", _metrics(resumed=True))
    write_run_report(run)
    assert "read back from adapted.pt" in (run / "report.md").read_text()


def test_without_ground_truth_no_table_but_the_frames(tmp_path):
    run = _run_folder(tmp_path / "run", _metrics(before=None, after=None))
    write_run_report(run)
    md = (run / "report.md").read_text()
    assert "Compared frames 3, 7: no depth ground truth" in md
    assert "AbsRel before" not in md


def test_no_adaptation_no_section(tmp_path):
    run = _run_folder(tmp_path / "run", _metrics(adapted=False))
    page = write_run_report(run).read_text()
    assert "Adaptation" not in (run / "report.md").read_text()
    assert "Adaptation" not in page and "adaptation" not in _text(page)


def test_a_report_over_runs_shows_each_runs_adaptation_and_its_depth(tmp_path):
    """afmap table's layout (runs/*/ under the report): the report.md is not the run's, so
    the run's section carries the text too, and the depth images from its recording."""
    report = tmp_path / "table"
    adapted = _run_folder(report / "runs" / "adapted", _metrics())
    _recording(adapted / "run.rrd")
    _run_folder(report / "runs" / "plain", _metrics(adapted=False))
    (report / "report.md").write_text("# SLAM-pose table\n\nA table.\n")
    page = write_report_html(report / "report.md").read_text()
    text = _text(page)
    assert text.count("<h3>Adaptation</h3>") == 1            # the plain run has none
    assert "Adapted 5 steps in 2.5 min" in text and "0.1975" in text
    assert 'alt="compared frames, unadapted against adapted" src="data:image/png;base64,' in page
    assert "did not record" not in text


def test_compared_depth_reads_the_recording_back(tmp_path):
    depth = compared_depth(_recording(tmp_path / "run.rrd"))
    assert sorted(depth) == [3, 7]
    # Stored as 16-bit PNG of metres x 256: 10, 12, 15, 18 m are exact.
    for frame, (before, after) in ((3, (10.0, 15.0)), (7, (12.0, 18.0))):
        np.testing.assert_array_equal(depth[frame][0], _depth(before))
        np.testing.assert_array_equal(depth[frame][1], _depth(after))


def test_loss_summary():
    assert loss_summary(LOSSES) == {"first": 0.8123, "last": 0.3311, "min": 0.2987, "min_step": 3}
    assert loss_summary([]) is None and loss_summary(None) is None


# ------------------------------------------------------------------ the recording's blueprint
def _views(node) -> list:
    """Every view of a blueprint (or container), depth first."""
    if isinstance(node, rrb.Blueprint):
        node = node.root_container
    if isinstance(node, rrb.View):
        return [node]
    return [v for child in node.contents for v in _views(child)]


def test_the_blueprint_of_a_run_that_adapted_views_adaptation():
    views = {v.name: v for v in _views(RL.make_blueprint(adaptation=True))}
    loss = views[RL.VIEW_ADAPT_LOSS]
    assert isinstance(loss, rrb.TimeSeriesView) and str(loss.origin) == f"/{RL.ADAPT_LOSS}"
    for name, entity in ((RL.VIEW_ADAPT_BEFORE, RL.ADAPT_BEFORE), (RL.VIEW_ADAPT_AFTER, RL.ADAPT_AFTER)):
        assert isinstance(views[name], rrb.Spatial2DView) and str(views[name].origin) == f"/{entity}"
    # Unadapted and adapted side by side: one row, in that order.
    row = RL.adaptation_views()
    assert isinstance(row, rrb.Horizontal)
    assert [v.name for v in _views(row)] == list(RL.ADAPTATION_VIEW_NAMES)
    # Every other view is still there; without adaptation, none of these.
    assert set(RL.VIEW_NAMES) <= set(views)
    plain = {v.name for v in _views(RL.make_blueprint())}
    assert plain == set(RL.VIEW_NAMES) and not plain & set(RL.ADAPTATION_VIEW_NAMES)


def _blueprint_origins(rrd: Path) -> list[dict[str, str]]:
    """Per blueprint the file carries: view name -> space origin. The reader lists the
    blueprint stores in no fixed order (a CI run under xdist read the first one sent last),
    so the tests look for the blueprint that has a view rather than at a position."""
    reader = RrdReader(rrd)
    out = []
    for store in reader.blueprints():
        origins: dict[str, str] = {}
        out.append(origins)
        for chunk in reader.stream(store=store):
            batch = chunk.to_record_batch()
            if "ViewBlueprint:display_name" not in batch.schema.names:
                continue
            for name, origin in zip(batch.column("ViewBlueprint:display_name").to_pylist(),
                                    batch.column("ViewBlueprint:space_origin").to_pylist()):
                if name and origin:
                    origins[name[0]] = origin[0]
    return out


def _last_blueprint_origins(rrd: Path) -> dict[str, str]:
    """The views of the blueprint with the most views (the adaptation's, where one was
    sent: it adds a row to the default layout); {} without a blueprint."""
    return max(_blueprint_origins(rrd), key=len, default={})


def test_the_recording_of_a_run_that_adapted_opens_with_its_views(tmp_path):
    origins = _last_blueprint_origins(_recording(tmp_path / "adapted.rrd"))
    assert origins[RL.VIEW_ADAPT_LOSS].strip("/") == RL.ADAPT_LOSS
    assert origins[RL.VIEW_ADAPT_BEFORE].strip("/") == RL.ADAPT_BEFORE
    assert origins[RL.VIEW_ADAPT_AFTER].strip("/") == RL.ADAPT_AFTER
    assert set(RL.VIEW_NAMES) <= set(origins)


@pytest.mark.parametrize("case", ["no adaptation", "nothing to show", "own blueprint"])
def test_no_adaptation_views_otherwise(tmp_path, case):
    path = tmp_path / "run.rrd"
    if case == "no adaptation":
        _recording(path, adapt=False)
    elif case == "nothing to show":
        with R.RunRecording(path, recording_id="adapt-report") as rec:
            rec.log_adaptation([], {})
    else:  # a recording given its own layout keeps it
        with R.RunRecording(path, recording_id="adapt-report",
                            blueprint=rrb.Blueprint(rrb.TextDocumentView(name="mine"))) as rec:
            rec.log_adaptation(LOSSES, {3: (_depth(10.0), _depth(15.0))})
    origins = _last_blueprint_origins(path)
    assert origins and not set(origins) & set(RL.ADAPTATION_VIEW_NAMES)
