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


def test_noise_bench_afnet_pose_beside_its_module_off(seq_no_lidar, tmp_path, monkeypatch):
    # An AFNet-Pose checkpoint gets both rows: as loaded, and the same weights with the module
    # off (the input poses as they are). A module that always takes its own (here identity)
    # poses differs from the module off where the input poses are right; an untrained one
    # keeps the input poses, so the two rows are the same depth.
    import torch

    from afnet.model import AFNet
    from afnet.pose_correction import PoseChoice, PoseCorrection
    from configs.model import ModelConfig
    from pipeline.experiments.noise_bench import run_noise_bench
    from pipeline.reports.noise_bench import write_noise_report
    from tests.conftest import TINY_MODEL

    cfg = ModelConfig.model_validate({**TINY_MODEL, "exchange": "into_multi",
                                      "pose_correction": True})
    torch.manual_seed(0)
    model = AFNet(cfg).eval()
    settings = ("0", "0.05")
    untrained = run_noise_bench(model, [seq_no_lidar], 2, settings, every=3, progress=False)
    assert untrained.pose_off is not None and model.use_pose_correction
    for s in settings:
        for b in ("fuse", "single", "multi"):
            assert untrained.overall[s][b]["abs_rel"] == pytest.approx(
                untrained.pose_off.overall[s][b]["abs_rel"], abs=1e-7)
    assert untrained.pose_correction_gain()["0"]["multi"] == pytest.approx(0.0, abs=1e-6)

    def take_predicted(self, f_ref, f_src, images01, d_single, K, T_input):
        T_pred, euler, t = self.predict(f_ref, f_src)
        taken = torch.ones(T_pred.shape[:2], dtype=torch.bool)
        return T_pred, PoseChoice(taken, taken.float(), taken.float(), euler, t)

    monkeypatch.setattr(PoseCorrection, "forward", take_predicted)
    forced = run_noise_bench(model, [seq_no_lidar], 2, settings, every=3, progress=False)
    on, off = forced.overall["0"]["multi"]["abs_rel"], forced.pose_off.overall["0"]["multi"]["abs_rel"]
    assert off == pytest.approx(untrained.overall["0"]["multi"]["abs_rel"], abs=1e-7)
    # The tiny random network's multi-view branch barely reacts to its poses (as in the
    # test above, where delta 0.05 only has to differ from 0): the identity poses the forced
    # module takes are another depth, bit for bit, than the module off.
    assert on != off
    assert forced.pose_correction_gain()["0"]["multi"] == pytest.approx(on / off - 1)
    no_compare = run_noise_bench(model, [seq_no_lidar], 2, settings, every=3, progress=False,
                                 compare_pose_correction=False)
    assert no_compare.pose_off is None
    text = write_noise_report(tmp_path / "nb", forced, "x.pt", "afnet", ["test"]).read_text()
    assert "pose correction module off" in text and "AFNet-Pose against AFNet" in text
    assert f"{100 * (on / off - 1):+.1f} %" in text
    data = json.loads((tmp_path / "nb" / "noise_bench.json").read_text())
    assert data["pose_correction_off"]["overall"]["0"]["multi"]["abs_rel"] == pytest.approx(off)
    csv = (tmp_path / "nb" / "noise_bench.csv").read_text()
    assert "multi (pose correction off)" in csv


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


def test_slam_table_row_of_afnet_pose(tmp_path):
    # With an AFNet-Pose checkpoint every cell's run says how many of its sources took the
    # module's pose: the table gets that row, its CSV and JSON the same figures.
    from pipeline.experiments.slam_table import Cell, SlamTable
    from pipeline.reports.slam_table import write_table_report

    def metrics(share, abs_rel):
        depth = {b: {"abs_rel": abs_rel, "frames": 5} for b in ("fuse", "single", "multi")}
        return {"depth": depth, "pose_source": "gt", "pose_correction": {
            "frames": 5, "sources": 10, "predicted_taken": int(10 * share),
            "predicted_share": share}}

    table = SlamTable(["00"], ["gt", "orb-mono"])
    for s, share in (("gt", 0.1), ("orb-mono", 0.7)):
        (tmp_path / s).mkdir()
        table.cells[("00", s)] = Cell(tmp_path / s, metrics(share, 0.2))
    base = RunConfig.model_validate({"record": {"enabled": False}})
    text = write_table_report(tmp_path, table, [], base, ["test"]).read_text()
    assert "|  | AFNet-Pose: sources on its pose | 0.100 | 0.700 |" in text
    assert "00,pose_correction_share,0.1,0.7" in (tmp_path / "slam_table.csv").read_text()
    data = json.loads((tmp_path / "slam_table.json").read_text())
    assert data["cells"]["00|orb-mono"]["pose_correction"]["predicted_share"] == 0.7
    # Without the module (or switched off) there is no such row.
    for c in table.cells.values():
        del c.metrics["pose_correction"]
    assert "AFNet-Pose" not in write_table_report(tmp_path, table, [], base, ["t"]).read_text()
