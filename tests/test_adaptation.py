"""Sequence adaptation (issue 38): the network fine-tuned on the sequence's own images under
the run's poses, never on LiDAR or ground truth, and read back by a rerun."""
from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

SPEC = "synth:21:10:320x96"


@pytest.fixture(scope="module")
def seq(tmp_path_factory):
    from pipeline.data.sequence_spec import open_sequence

    return open_sequence(SPEC, cache_dir=tmp_path_factory.mktemp("cache"), progress=False)


def afmap(args, capsys):
    from pipeline.cli import main

    rc = main([str(a) for a in args])
    out = capsys.readouterr()
    return rc, out.out, out.err


def test_adapt_config_is_in_every_run_config(capsys):
    for command in ("run", "depth", "table", "batch", "demo"):
        args = [command, "--print-config"]
        if command in ("run", "depth"):
            args += ["--sequence", "x", "--out", "y"]
        if command in ("table", "batch"):
            args += ["--sequences", "x", "--out", "y"]
        rc, out, err = afmap(args + ["--set", "adapt.steps=7"], capsys)
        assert rc == 0, (command, err)
        assert "adapt:" in out and "steps: 7" in out, command


def _weights(run: Path) -> dict:
    return torch.load(run / "adapted.pt", map_location="cpu", weights_only=True)["state_dict"]


@pytest.mark.slow
def test_adaptation_reads_no_lidar_and_no_ground_truth(seq, tmp_path, capsys, tiny_checkpoint):
    """orb-stereo poses: the same adapted weights with and without the sequence's velodyne/,
    poses/, dense depth and masks."""
    full = tmp_path / "full"
    shutil.copytree(seq.root, full)
    bare = tmp_path / "bare"
    shutil.copytree(seq.root, bare)
    s = bare / "sequences" / "00"
    for sub in ("velodyne", "depth_2", "depth_3", "dynamic_2", "dynamic_3"):
        shutil.rmtree(s / sub, ignore_errors=True)
    (bare / "poses" / "00.txt").unlink()
    runs = {}
    for name, root in (("full", full), ("bare", bare)):
        out = tmp_path / f"run_{name}"
        rc, _, err = afmap(["depth", "--sequence", root / "sequences" / "00", "--poses",
                            "orb-stereo", "--camera", "2", "--checkpoint", tiny_checkpoint,
                            "--out", out, "--adapt", "--quiet", "--set", "adapt.steps=3",
                            "adapt.compare_frames=2", "adapt.min_parallax_m=0"], capsys)
        assert rc == 0, err
        runs[name] = out
    a, b = _weights(runs["full"]), _weights(runs["bare"])
    assert a.keys() == b.keys()
    for k in a:
        torch.testing.assert_close(a[k], b[k], rtol=0, atol=0, msg=k)
    # ... and they moved: adaptation did train.
    from afnet.checkpoint import load_checkpoint

    base = load_checkpoint(tiny_checkpoint)[0].state_dict()
    assert any(not torch.equal(base[k], a[k]) for k in a if a[k].is_floating_point())
    manifest = json.loads((runs["full"] / "manifest.json").read_text())
    assert manifest["adaptation"]["steps"] == 3 and manifest["adaptation"]["stereo"]
    assert len(manifest["adaptation"]["losses"]) == 3


@pytest.mark.slow
def test_a_rerun_reads_the_adapted_weights_back(seq, tmp_path, capsys, tiny_checkpoint):
    run = tmp_path / "run"
    args = ["run", "--sequence", seq.path, "--poses", "gt", "--checkpoint", tiny_checkpoint,
            "--out", run, "--adapt", "--quiet", "--set", "adapt.steps=2", "record.map_every=5",
            "tsdf.weight_threshold=0", "adapt.compare_frames=2"]
    rc, out, err = afmap(args, capsys)
    assert rc == 0, err
    m = json.loads((run / "metrics.json").read_text())["adaptation"]
    assert m["steps"] == 2 and not m["resumed"] and m["before"]["fuse"]["frames"] == 2
    assert "adapted  2 steps" in out
    weights = (run / "adapted.pt").read_bytes()
    # Interrupted after adaptation: the frames are gone, the adapted weights are kept.
    shutil.rmtree(run / "depth")
    shutil.rmtree(run / "confidence")
    rc, out, err = afmap(args, capsys)
    assert rc == 0, err
    again = json.loads((run / "metrics.json").read_text())["adaptation"]
    assert again["resumed"] and again["losses"] == m["losses"]
    assert "read back from adapted.pt" in out
    assert (run / "adapted.pt").read_bytes() == weights
    # The recording holds the loss and the frames unadapted and adapted.
    from pipeline.mapping.recording_reader import read_frame_images

    images = read_frame_images(run / "run.rrd", ["adaptation/before", "adaptation/after"])
    assert sorted(images["adaptation/after"]) == again["compared_frames"]


def test_adaptation_trains_the_chosen_layers_and_is_read_back(seq, tiny_checkpoint, tmp_path):
    """A few steps under the true poses: the chosen layers move, the backbone does not
    (layers: decoders), and the same identity again is read back, not trained again.
    (What adaptation gains is measured on the real drive: benchmarks/RESULTS_adaptation.md.)"""
    from afnet.adaptation import SequenceImages, adapt
    from afnet.checkpoint import load_checkpoint
    from configs.run import AdaptConfig

    model, _ = load_checkpoint(tiny_checkpoint)
    before = {k: v.clone() for k, v in model.state_dict().items()}
    cam = 2
    size = (model.config.width, model.config.height)
    T = np.stack([seq.calib.T_w_cam(p, cam) for p in seq.gt_poses])
    data = SequenceImages.read(len(seq), lambda i: seq.image(i, cam), seq.calib.K(cam), T, size)
    cfg = AdaptConfig(enabled=True, steps=4, lr=1e-3, batch_size=2, max_minutes=None)
    r = adapt(model, data, cfg, tmp_path, {"checkpoint": "tiny"}, progress=False)
    assert r.steps == 4 and not r.resumed and all(np.isfinite(r.losses))
    after = model.state_dict()
    moved = {k.split(".")[0] for k in after if not torch.equal(after[k], before[k])}
    assert "backbone" not in moved and {"single_branch", "multi_branch"} <= moved
    # BatchNorm kept its running statistics (eval mode while the weights moved).
    assert all(torch.equal(after[k], before[k]) for k in after if k.endswith("running_mean"))
    # The same identity again: read back, not trained again.
    model2, _ = load_checkpoint(tiny_checkpoint)
    r2 = adapt(model2, data, cfg, tmp_path, {"checkpoint": "tiny"}, progress=False)
    assert r2.resumed and r2.losses == r.losses
    for k, v in model.state_dict().items():
        torch.testing.assert_close(model2.state_dict()[k], v, rtol=0, atol=0)


def test_no_parallax_no_adaptation(seq, tiny_checkpoint, tmp_path):
    """A camera that stands still (every pose the same): no window has the parallax to fix
    depth, so the weights stay as they were and the result says why."""
    from afnet.adaptation import SequenceImages, adapt
    from afnet.checkpoint import load_checkpoint
    from configs.run import AdaptConfig

    model, _ = load_checkpoint(tiny_checkpoint)
    before = {k: v.clone() for k, v in model.state_dict().items()}
    size = (model.config.width, model.config.height)
    still = np.tile(seq.calib.T_w_cam(seq.gt_poses[0], 2), (len(seq), 1, 1))
    data = SequenceImages.read(len(seq), lambda i: seq.image(i, 2), seq.calib.K(2), still, size)
    r = adapt(model, data, AdaptConfig(enabled=True, steps=3, min_parallax_m=0.3), tmp_path,
              {"c": "tiny"}, progress=False)
    assert r.steps == 0 and r.stopped == "no window with parallax"
    for k, v in model.state_dict().items():
        torch.testing.assert_close(v, before[k], rtol=0, atol=0)
    assert not (tmp_path / "adapted.pt").exists()


def test_the_stereo_partner_does_not_decline_a_moving_window():
    """The windows' parallax is the temporal sources': on KITTI's rig (partner 0.54 m away,
    below the 0.7 m minimum) a camera moving 0.9 m a frame keeps its windows, and one that
    stands still loses them, partner or not."""
    from types import SimpleNamespace

    from afnet.adaptation import _windows

    model = SimpleNamespace(config=SimpleNamespace(num_views=3),
                            sources=SimpleNamespace(min_baseline=0.7))
    moving = np.tile(np.eye(4), (12, 1, 1))
    moving[:, 2, 3] = 0.9 * np.arange(12)
    windows = _windows(moving, model, min_parallax=0.7)
    assert len(windows) == 12 and all(len(w) == 3 and w[0] == t for t, w in enumerate(windows))
    assert all(min(abs(s - w[0]) for s in w[1:]) >= 1 for w in windows)
    still = np.tile(np.eye(4), (12, 1, 1))
    assert _windows(still, model, min_parallax=0.7) == []
    crawling = np.tile(np.eye(4), (12, 1, 1))
    crawling[:, 2, 3] = 0.05 * np.arange(12)  # 0.55 m over the sequence: no source 0.7 m away
    assert _windows(crawling, model, min_parallax=0.7) == []
