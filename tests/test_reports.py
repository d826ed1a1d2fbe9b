"""Reports: the SLAM-pose table and the pose-noise benchmark, consistent with the runs."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from configs.run import RunConfig
from configs.synth import SynthConfig


@pytest.fixture(scope="module")
def seq_no_lidar(tmp_path_factory):
    from pipeline.data.synth import generate_sequence

    cfg = SynthConfig(seed=31, frames=8, width=416, height=128, lidar=False)
    return generate_sequence(cfg, tmp_path_factory.mktemp("s31"), "00", progress=False)


def test_noise_bench_settings_r_rel_and_consistency(seq_no_lidar, tiny_checkpoint, tmp_path):
    from afnet.checkpoint import load_checkpoint
    from pipeline.experiments.noise_bench import run_noise_bench
    from pipeline.mapping.mapping_run import MappingRun
    from pipeline.reports.noise_bench import write_noise_report

    model, _ = load_checkpoint(tiny_checkpoint)
    res = run_noise_bench(model, [seq_no_lidar], 2, progress=False)
    assert res.settings == ("0", "0.01", "0.025", "0.05", "ID")
    for s in res.settings:
        assert res.overall[s]["fuse"]["frames"] == 8
    # R-Rel by hand: mean + population std of the five AbsRel values.
    v = np.array([res.overall[s]["multi"]["abs_rel"] for s in res.settings])
    assert res.r_rel("multi") == pytest.approx(v.mean() + v.std())
    # Noise changes the multi-view depth; the single-view branch cannot see poses
    # (it only changes under ID through the exchange with the multi-view branch).
    assert res.overall["0.05"]["multi"]["abs_rel"] != res.overall["0"]["multi"]["abs_rel"]
    # Setting 0 is the unperturbed network: it agrees with a mapping run on gt poses
    # (whose depth is stored at 1/256 m, hence the tolerance).
    cfg = RunConfig.model_validate({"depth": {"checkpoint": str(tiny_checkpoint)},
                                    "record": {"enabled": False}})
    run = MappingRun(cfg, seq_no_lidar, tmp_path / "run", progress=False).run()
    for b in ("fuse", "single", "multi"):
        assert run.metrics["depth"][b]["abs_rel"] == pytest.approx(
            res.overall["0"][b]["abs_rel"], abs=2e-3)
    report = write_noise_report(tmp_path / "nb", res, str(tiny_checkpoint), "afnet", ["test"])
    text = report.read_text()
    assert "R-Rel" in text and "sha256" in text and "protocol: afnet" in text
    assert (tmp_path / "nb" / "abs_rel_vs_delta.png").stat().st_size > 1000
    data = json.loads((tmp_path / "nb" / "noise_bench.json").read_text())
    assert data["r_rel"]["multi"] == pytest.approx(res.r_rel("multi"))


def test_slam_table_failed_source_and_consistency(seq_no_lidar, tiny_checkpoint, tmp_path):
    from pipeline.experiments.slam_table import run_slam_table
    from pipeline.reports.slam_table import write_table_report

    base = RunConfig.model_validate({"depth": {"checkpoint": str(tiny_checkpoint)},
                                     "record": {"enabled": False}})
    seqs = [("synth31", seq_no_lidar)]
    table = run_slam_table(seqs, ["gt", "orb-stereo", "kiss-icp"], tmp_path, base, progress=False)
    failed = table.cells[("synth31", "kiss-icp")]
    assert failed.error and "velodyne" in failed.error.lower()
    ok = table.cells[("synth31", "orb-stereo")]
    run_metrics = json.loads((ok.run_dir / "metrics.json").read_text())
    assert ok.abs_rel("fuse") == run_metrics["depth"]["fuse"]["abs_rel"]
    assert ok.ate == run_metrics["trajectory"]["ate"]["rmse"] and ok.ate < 0.5
    assert table.cells[("synth31", "gt")].ate == 0.0
    report = write_table_report(tmp_path, table, seqs, base, ["test"]).read_text()
    assert "failed" in report and "Failed runs" in report
    assert f"{ok.abs_rel('fuse'):.4f}" in report
    assert (tmp_path / "trajectories_synth31.png").is_file()
    csv = (tmp_path / "slam_table.csv").read_text().splitlines()
    assert csv[0] == "sequence,row,gt,orb-stereo,kiss-icp"
    assert any(r.startswith("synth31,abs_rel_fuse,") and r.endswith(",failed") for r in csv)
