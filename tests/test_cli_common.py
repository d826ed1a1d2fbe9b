"""What the `afmap` commands share (pipeline/cli/common.py), and the viewer's library
(pipeline/mapping/viewer.py): no command module imports another, the summaries print as
they did, afmap table and afmap batch take the same options, and afmap view's names are the
library's."""
from __future__ import annotations

import ast
import inspect
import io
import json
import typing
from contextlib import redirect_stdout
from pathlib import Path
from types import SimpleNamespace as NS

import pytest

from pipeline.cli import common
from pipeline.cli.commands import batch, depth, eval_split, table, view

REPO = Path(__file__).resolve().parents[1]


def test_no_command_module_imports_another():
    commands = REPO / "pipeline" / "cli" / "commands"
    names = {p.stem for p in commands.glob("*.py")} - {"__init__"}
    bad = []
    for path in sorted(commands.glob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.ImportFrom):
                module = node.module or ""
                if node.level or module == "pipeline.cli.commands":
                    bad += [f"{path.name}: {module} {a.name}" for a in node.names
                            if a.name in names or node.level]
                elif module.startswith("pipeline.cli.commands."):
                    bad.append(f"{path.name}: {module}")
            elif isinstance(node, ast.Import):
                bad += [f"{path.name}: {a.name}" for a in node.names
                        if a.name.startswith("pipeline.cli.commands.")]
    assert not bad, "share it from pipeline/cli/common.py instead:\n" + "\n".join(bad)


def _printed(fn, *args) -> str:
    buf = io.StringIO()
    with redirect_stdout(buf):
        fn(*args)
    return buf.getvalue()


def _metric(frames: int, plus: float = 0.0) -> dict:
    return {"frames": frames, "abs_rel": 0.1234 + plus, "sq_rel": 0.5678, "rmse": 3.21,
            "rmse_log": 0.2345, "a1": 0.876, "a2": 0.954, "a3": 0.981}


PATHS = {"map": "out/r/map.ply", "mesh": "out/r/mesh.ply", "recording": "out/r/run.rrd",
         "metrics": "out/r/metrics.json"}


def _run_summary(metrics: dict, paths: dict = PATHS):
    return NS(out_dir=Path("out/r"), frames=8, resumed_frames=3,
              timings={"poses": 1.25, "depth": 10.0}, map_points=1234, mesh_triangles=99,
              paths=paths, metrics=metrics)


def test_the_run_summary_prints_as_before():
    adapted = {"steps": 12, "seconds": 33.4, "before": {"fuse": _metric(3)},
               "after": {"fuse": _metric(3, -0.02)}, "compared_frames": [1, 5, 9]}
    text = _printed(common.print_run_summary, _run_summary(
        {"depth": {"fuse": _metric(8), "single": _metric(0), "multi": _metric(8, 0.1)},
         "trajectory": {"ate": {"rmse": 0.4567}}, "adaptation": adapted}))
    assert text == (
        "frames 8 (3 resumed)\n"
        "timings poses 1.2 s, depth 10.0 s\n"
        "AbsRel fuse   0.1234  (RMSE 3.210 m, a1 0.876, 8 frames)\n"
        "AbsRel multi  0.2234  (RMSE 3.210 m, a1 0.876, 8 frames)\n"
        "ATE 0.457 m\n"
        "adapted  12 steps (33 s); fused AbsRel on frames [1, 5, 9]: 0.1234 -> 0.1034\n"
        "map      out/r/map.ply (1234 points)\n"
        "mesh     out/r/mesh.ply (99 triangles)\n"
        "recording out/r/run.rrd\n"
        "metrics  out/r/metrics.json\n")
    text = _printed(common.print_run_summary, _run_summary(
        {"adaptation": {"steps": 0, "stopped": "parallax 0.3 m < 0.7 m"}}, {}))
    assert text == (
        "frames 8 (3 resumed)\n"
        "timings poses 1.2 s, depth 10.0 s\n"
        "adapted  not at all: parallax 0.3 m < 0.7 m (adapt.min_parallax_m); the network as "
        "it was\n"
        "map      None (1234 points)\n"
        "mesh     None (99 triangles)\n"
        "recording None\n"
        "metrics  None\n")


def test_the_depth_and_eval_summaries_print_as_before():
    m = {"protocol": {"min_depth": 0.001, "max_depth": 80.0, "crop": "garg"},
         "kitti": _metric(5), "kitti_median": _metric(5, 0.01), "afnet": _metric(5, 0.02),
         "model_depth_range_m": [1.0, 80.0],
         "scale_ratio": {"median": 1.0312, "std_over_median": 0.0456}}
    s = NS(mode="images (single-view)", frames=0, out_dir=Path("o"), note="a note",
           seconds={"network": 2.5, "upsample_write": 1.0, "evaluation": 0.5, "poses": 3.25},
           adaptation={"steps": 12, "resumed": True, "before": {"fuse": _metric(0)},
                       "after": {"fuse": _metric(0)}}, metrics=m)
    assert _printed(depth.print_summary, s) == (
        "images (single-view): 0 frames, depth PNGs in o/depth\n"
        "  a note\n"
        "  network 2500 ms/frame; upsample + write 1000 ms/frame; evaluation 500 ms/frame; "
        "poses 3.2 s\n"
        "  adapted  12 steps (read back from adapted.pt)\n"
        "  KITTI protocol (0.001..80 m, garg crop) over 5 frames; model depth range 1..80 m\n"
        "                    AbsRel   SqRel    RMSE RMSElog     a1     a2     a3\n"
        "  raw               0.1234  0.5678   3.210  0.2345  0.876  0.954  0.981\n"
        "  median-scaled     0.1334  0.5678   3.210  0.2345  0.876  0.954  0.981\n"
        "  AFNet protocol    0.1434  0.5678   3.210  0.2345  0.876  0.954  0.981\n"
        "  median scale ratio 1.031 (std of ratio / median 0.046)\n"
        "  metrics in o/metrics.json and metrics.csv\n")
    overall = {"afnet": _metric(10), "kitti": _metric(0), "kitti_median": _metric(10, 0.03)}
    s = NS(frames=10, drives=2, resumed=4, seconds={"network": 5.5},
           metrics={"overall": overall}, out_dir=Path("e"))
    assert _printed(eval_split.print_summary, s, Path("e/report.md")) == (
        "10 frames of 2 drives (4 resumed); network 5.5 s, poses 0.0 s\n"
        "  overall                    frames  AbsRel   SqRel    RMSE RMSElog     a1     a2     a3\n"
        "  paper (AFNet) protocol         10  0.1234  0.5678   3.210  0.2345  0.876  0.954  0.981\n"
        "  standard KITTI                  0  no valid ground truth\n"
        "  standard, median-scaled        10  0.1534  0.5678   3.210  0.2345  0.876  0.954  0.981\n"
        "  per drive: e/metrics.json, metrics.csv; table: e/report.md\n")


def test_table_and_batch_take_the_same_options_but_ray():
    table_params = inspect.signature(table.command).parameters
    batch_params = inspect.signature(batch.command).parameters
    assert table.command is common.run_table
    assert "ray" in table_params and list(batch_params) == [p for p in table_params if p != "ray"]
    table_types = typing.get_type_hints(table.command, include_extras=True)
    batch_types = typing.get_type_hints(batch.command, include_extras=True)
    for name, p in batch_params.items():
        assert batch_types[name] == table_types[name] and p.default == table_params[name].default


def test_afmap_view_finds_recordings_with_the_library(tmp_path):
    """afmap view's command is a thin caller of pipeline.mapping.viewer, which finds the runs'
    recordings (the command module holds no viewer logic and forwards no names)."""
    from pipeline.mapping import viewer

    assert not hasattr(view, "find_recordings") and not hasattr(view, "viewer_executable")
    for demo in ("a", "b"):
        (tmp_path / demo / "run").mkdir(parents=True)
        (tmp_path / demo / "run" / "run.rrd").write_bytes(b"")
    runs = viewer.find_recordings([tmp_path / "a", tmp_path / "b", tmp_path / "a" / "run"])
    assert [r.label for r in runs] == ["a/run", "b/run"]        # the same run once
    failed = tmp_path / "failed"
    failed.mkdir()
    (failed / "manifest.json").write_text(json.dumps(
        {"complete": False, "processes": [{"status": "failed", "error": "boom"}]}))
    with pytest.raises(Exception, match="the run failed .manifest.json: failed: boom."):
        viewer.find_recordings([failed])


def _tiny_recording(path: Path, source: str, shift: float) -> None:
    """A recording holding what the comparison reads: a trajectory, the ground truth, a map."""
    import numpy as np
    import rerun as rr

    from pipeline.mapping import recording_layout as RL

    path.parent.mkdir(parents=True, exist_ok=True)
    rec = rr.RecordingStream(application_id="afmap-test")
    rec.save(path)
    centres = np.stack([np.arange(5.0), np.zeros(5), np.arange(5.0)], axis=1).astype(np.float32)
    rec.log(f"{RL.TRAJECTORY_ROOT}/{source}", rr.LineStrips3D([centres + shift]), static=True)
    rec.log(RL.GROUND_TRUTH_TRAJECTORY, rr.LineStrips3D([centres]), static=True)
    rec.log(RL.MAP, rr.Points3D(np.random.default_rng(0).random((50, 3), np.float32)), static=True)
    rec.flush()
    rec.disconnect()


def test_afmap_view_opens_the_runs_and_their_comparison(tmp_path, monkeypatch, capsys):
    """`afmap view A B`: one native viewer gets both recordings and the comparison (the viewer
    is a stub that keeps what it was given: the comparison's folder goes on exit)."""
    from pipeline.cli import main
    from pipeline.mapping import recording_checks as RC

    for name, source in (("r_gt", "gt"), ("r_kiss", "kiss-icp")):
        _tiny_recording(tmp_path / name / "run.rrd", source, 0.0 if source == "gt" else 0.5)
    given: list[list[str]] = []

    def viewer(cmd):
        given.append(list(cmd))
        kept = tmp_path / "compare_kept.rrd"
        kept.write_bytes(Path(cmd[-1]).read_bytes())
        return 0

    from pipeline.mapping import viewer as library

    monkeypatch.setattr(library, "viewer_executable", lambda: "rerun")
    monkeypatch.setattr(library.subprocess, "call", viewer)
    assert main(["view", str(tmp_path / "r_gt"), str(tmp_path / "r_kiss")]) == 0
    out = capsys.readouterr().out
    assert out == (f"r_gt: {tmp_path / 'r_gt' / 'run.rrd'}\n"
                   f"r_kiss: {tmp_path / 'r_kiss' / 'run.rrd'}\n"
                   "side by side: the recording 'afmap-compare' in the viewer's recordings list\n")
    [cmd] = given
    assert cmd[:3] == ["rerun", str(tmp_path / "r_gt" / "run.rrd"),
                       str(tmp_path / "r_kiss" / "run.rrd")]
    assert len(cmd) == 4 and cmd[3].endswith("compare.rrd") and not Path(cmd[3]).exists()
    static = RC.read_recording_index(tmp_path / "compare_kept.rrd").static
    assert {"ground_truth", "runs/r_gt/trajectory/gt", "runs/r_kiss/trajectory/kiss-icp",
            "runs/r_gt/map", "runs/r_kiss/map_tinted"} <= set(static)
    assert {"All runs: trajectories and maps", "r_gt: map and trajectory",
            "r_kiss: map and trajectory"} <= RC.read_blueprint_view_names(tmp_path / "compare_kept.rrd")
