"""Training: a short run learns, resumes exactly, and runs under torchrun with 2 processes."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml

from afmap_core.errors import CheckpointError, ConfigError, DataError
from configs.loading import load
from configs.model import tiny_model_options
from configs.train import TrainConfig

REPO = Path(__file__).resolve().parents[1]

#: The tests' tiny AFNet (configs.model.tiny_model_options) at 192x64.
TINY_MODEL = {**tiny_model_options(), "width": 192}


def _cfg(tmp_path: Path, cache: Path, steps=4, **over) -> TrainConfig:
    data = {
        "model": TINY_MODEL,
        "data": {"synthetic": {"train_seeds": [11], "val_seeds": [12], "frames": 5,
                               "cache_dir": str(cache)}},
        "optim": {"batch_size": 2, "steps": steps, "max_lr": 1e-3},
        "val_every": 2, "checkpoint_every": 2, "out_dir": str(tmp_path / "run"), "threads": 1,
    }
    data.update(over)
    return TrainConfig.model_validate(data)


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    return tmp_path_factory.mktemp("synth_cache")


def _weights(path):
    return torch.load(path, map_location="cpu", weights_only=True)["model"]


@pytest.mark.slow
def test_resumed_run_equals_uninterrupted_run(tmp_path, cache):
    from pipeline.training.trainer import Trainer

    full = Trainer(_cfg(tmp_path / "a", cache), progress=False).run()
    assert full["finished"] and full["steps_this_run"] == 4
    part = Trainer(_cfg(tmp_path / "b", cache), progress=False, stop_after=3).run()
    assert not part["finished"]
    state = torch.load(tmp_path / "b" / "run" / "last.pt", weights_only=True)
    assert state["step"] == 3 and len(state["optimizer"]["state"]) > 0
    rest = Trainer(_cfg(tmp_path / "b", cache), progress=False).run()
    assert rest["resumed_from_step"] == 3 and rest["steps_this_run"] == 1
    # The wall time counts both processes: the first's, as its checkpoint recorded it, and
    # the second's own.
    assert part["wall_time_s"] > 0 and rest["wall_time_this_process_s"] > 0
    assert rest["wall_time_s"] == pytest.approx(state["wall_time_s"] + rest["wall_time_this_process_s"])
    assert 0 < state["wall_time_s"] <= part["wall_time_s"]  # taken at its last checkpoint
    assert rest["total_training_s"] == rest["wall_time_s"]
    a, b = _weights(tmp_path / "a" / "run" / "last.pt"), _weights(tmp_path / "b" / "run" / "last.pt")
    for k in a:
        torch.testing.assert_close(a[k], b[k], rtol=0, atol=0, msg=k)
    rows = (tmp_path / "a" / "run" / "metrics.csv").read_text().splitlines()
    assert rows[0].startswith("step,loss") and len(rows) == 3  # validations at steps 2 and 4
    assert (tmp_path / "a" / "run" / "curves.png").stat().st_size > 1000
    # The final model loads with the model loader and the stored config.
    from afnet.checkpoint import load_checkpoint
    model, extra = load_checkpoint(tmp_path / "a" / "run" / "model.pt")
    assert model.config.width == 192 and extra["train_summary"]["steps"] == 4


def test_checkpoint_of_another_configuration_is_refused(tmp_path, cache):
    from pipeline.training.trainer import Trainer

    Trainer(_cfg(tmp_path, cache, steps=2), progress=False).run()
    other = dict(TINY_MODEL, head_channels=24)
    with pytest.raises(CheckpointError, match="another model configuration"):
        Trainer(_cfg(tmp_path, cache, steps=2, model=other), progress=False).run()


def test_bad_configs_fail_before_work(tmp_path):
    p = tmp_path / "c.yaml"
    p.write_text(yaml.safe_dump({"optim": {"steps": 10, "lerning_rate": 1}}))
    with pytest.raises(ConfigError, match=r"optim.lerning_rate: Extra inputs"):
        load(TrainConfig, p)
    p.write_text(yaml.safe_dump({"optim": {"max_lr": -1}}))
    with pytest.raises(ConfigError, match=r"optim.max_lr"):
        load(TrainConfig, p)
    p.write_text(yaml.safe_dump({"data": {"synthetic": None, "kitti": None}}))
    with pytest.raises(ConfigError, match="'synthetic', 'kitti', 'real' or 'split'"):
        load(TrainConfig, p)
    p.write_text(yaml.safe_dump({"model": "cpu", "model_overrides": {"source_baseline": 1.0}}))
    with pytest.raises(ConfigError, match=r"unknown model config keys \['source_baseline'\]"):
        load(TrainConfig, p)
    p.write_text(yaml.safe_dump({"model": "cpu", "sources": {"min_baseline": -1}}))
    with pytest.raises(ConfigError, match="sources.min_baseline: must be a finite number"):
        load(TrainConfig, p)


def test_model_overrides_apply_over_the_preset(tmp_path):
    p = tmp_path / "c.yaml"
    p.write_text(yaml.safe_dump({"model": "cpu", "model_overrides": {"max_depth": 80.0}}))
    cfg = load(TrainConfig, p).model_config_resolved()
    assert cfg.max_depth == 80.0
    assert cfg.width == 320 and cfg.backbone == "mobilenet_v2"  # the rest from the preset


def test_source_selection_is_the_training_configs(tmp_path):
    from configs.sources import SourceSelection

    # The shipped recipe trains on sources at least 0.7 m away; the default is adjacent.
    assert load(TrainConfig, REPO / "configs" / "train_cpu.yaml").sources.min_baseline == 0.7
    assert TrainConfig(model="cpu").sources == SourceSelection(min_baseline=0.0)
    # A config of before `sources` (the baseline as a model override) means the same.
    p = tmp_path / "c.yaml"
    p.write_text(yaml.safe_dump({"model": "cpu", "model_overrides": {"source_min_baseline": 0.4}}))
    cfg = load(TrainConfig, p)
    assert cfg.sources.min_baseline == 0.4 and cfg.model_overrides == {}


def test_older_key_names_still_read(tmp_path):
    p = tmp_path / "c.yaml"
    p.write_text(yaml.safe_dump({"model": "cpu", "loss_in_depth_range": False}))
    assert load(TrainConfig, p).loss_in_model_depth_range is False
    for path in sorted((REPO / "configs").glob("train*.yaml")):  # every shipped one reads
        load(TrainConfig, path)


def test_data_folder_with_no_usable_frames(tmp_path):
    from pipeline.training.samples import WindowDataset

    with pytest.raises(DataError, match="no usable frames"):
        WindowDataset([])


@pytest.mark.slow
@pytest.mark.parametrize("stages", ["joint", "two-stage"])
def test_torchrun_two_processes_end_identical(tmp_path, cache, stages):
    if stages == "joint":
        cfg = _cfg(tmp_path, cache, steps=3)
    else:  # the fusion stage averages the fusion's gradients itself, outside DDP
        cfg = _cfg(tmp_path, cache, model=dict(TINY_MODEL, fusion="guided"),
                   optim={"batch_size": 2, "steps": 2, "fusion_steps": 2, "max_lr": 1e-3})
    path = tmp_path / "ddp.yaml"
    path.write_text(yaml.safe_dump(cfg.model_dump(mode="json")))
    torchrun = Path(sys.executable).parent / "torchrun"
    # TMPDIR: torchrun's own scratch folders (torchelastic_*) go with the test's tmp_path.
    env = dict(os.environ, OMP_NUM_THREADS="1", TMPDIR=str(tmp_path))
    out = subprocess.run([str(torchrun), "--nproc_per_node", "2", "--master_port", "29531",
                          "-m", "pipeline.cli", "train", "--config", str(path)],
                         cwd=REPO, env=env, capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["processes"] == 2
    assert len(summary["weight_checksums"]) == 2
    assert len(set(summary["parameter_checksums"])) == 1, summary["parameter_checksums"]
    assert summary["weights_identical_across_processes"], summary["weight_checksums"]


def test_kitti_layout_data_with_lidar_ground_truth(tmp_path):
    """The real-data path: a KITTI-layout folder, LiDAR projected as ground truth,
    poses from a pose source (here the ground truth)."""
    from configs.synth import SynthConfig
    from pipeline.data.synth import generate_sequence
    from pipeline.training.samples import load_sequence
    from pipeline.training.trainer import Trainer

    root = tmp_path / "kitti"
    seq = generate_sequence(SynthConfig(seed=13, frames=5, width=192, height=64,
                                        cameras=(2,), dense_depth=False, dynamic_masks=False),
                            root, "04", progress=False)
    from afmap_core.geometry import lidar_depth

    loaded = load_sequence(seq, 2, (192, 64))
    expected = lidar_depth(seq.scan(3), seq.calib.T_cam_velo(2), loaded.K, (192, 64))
    np.testing.assert_array_equal(loaded.depth[3], expected)
    assert 0.05 < (loaded.depth > 0).mean() < 0.9
    cfg = _cfg(tmp_path, tmp_path / "unused", steps=2,
               data={"synthetic": None, "kitti": {"root": str(root), "train_sequences": ["04"],
                                                  "val_sequences": ["04"]}})
    summary = Trainer(cfg, progress=False).run()
    assert summary["finished"]
    assert summary["validation"]["fuse"]["frames"] >= 1


def test_training_world_without_a_stop_gets_its_own_cache(tmp_path):
    from configs.synth import WorldConfig
    from pipeline.training.training_data import synthetic_sequence

    kw = dict(seed=3, frames=40, size=(64, 32), cache_dir=tmp_path, cameras=(2,))
    default = synthetic_sequence(**kw)
    moving = synthetic_sequence(**kw, world=WorldConfig(stop=False))
    assert default.path != moving.path
    step = lambda seq: np.linalg.norm(np.diff(seq.gt_poses[:, :3, 3], axis=0), axis=1)
    # The default drive stands still for some frames; without the stop the car keeps moving.
    assert step(default).min() < 1e-3
    assert step(moving).min() > 0.1
    cfg = TrainConfig.model_validate({"data": {"synthetic": {"world": {"stop": False}}}})
    assert cfg.data.synthetic.world.stop is False


def test_pose_noise_begins_at_pose_noise_from_step():
    from configs.train import AugmentConfig
    from pipeline.training.engine import augment_poses

    aug = AugmentConfig(pose_noise_prob=0.5, identity_prob=0.5, pose_noise_from_step=10)
    images = torch.rand(6, 3, 3, 8, 16)
    E = torch.eye(4).repeat(6, 3, 1, 1)
    E[:, 1:, 0, 3] = 1.0  # the sources are 1 m away from the reference
    early_i, early_E, early_true = augment_poses(images, E, aug, np.random.default_rng(0), step=9)
    assert torch.equal(early_i, images) and torch.equal(early_E, E) and bool(early_true.all())
    late_i, late_E, late_true = augment_poses(images, E, aug, np.random.default_rng(0), step=10)
    changed = [not (torch.equal(late_i[b], images[b]) and torch.equal(late_E[b], E[b]))
               for b in range(6)]
    assert all(changed)  # every sample is either ID or noisy once the step is reached
    assert not bool(late_true.any())  # and none of them is reported as having true poses


def test_extra_worlds_add_the_train_seeds_in_each_world(tmp_path, cache):
    from pipeline.training.training_data import prepare_training_data

    base = _cfg(tmp_path, cache)
    data = base.model_dump(mode="json")
    data["data"]["synthetic"]["extra_worlds"] = [{"stop": False}]
    cfg = TrainConfig.model_validate(data)
    one, two = prepare_training_data(base), prepare_training_data(cfg)
    assert len(two.train.sequences) == 2 * len(one.train.sequences)  # both cameras, in two worlds
    assert len(two.val) == len(one.val) == 1                         # validation stays in `world`
    # The drive of each world: the default one and the one without the stop differ.
    assert np.allclose(two.train.sequences[0].T_w_cam, one.train.sequences[0].T_w_cam)
    assert not np.allclose(two.train.sequences[0].T_w_cam, two.train.sequences[-1].T_w_cam)


def test_extra_world_seeds_choose_the_seeds_of_the_extra_worlds(tmp_path, cache):
    """extra_world_seeds: only those seeds are generated in the extra worlds, `world` keeps
    every train seed, and the extra world's sequences are those seeds' drives in it."""
    from configs.synth import WorldConfig
    from pipeline.training.samples import load_sequence
    from pipeline.training.training_data import prepare_training_data, synthetic_sequence

    data = _cfg(tmp_path, cache).model_dump(mode="json")["data"]
    world = {"stop": False, "parked_cars": 0.0, "trees": 0.0}
    data["synthetic"].update(train_seeds=[11, 14], extra_worlds=[world], extra_world_seeds=[14])
    cfg = _cfg(tmp_path, cache, data=data)
    prepared = prepare_training_data(cfg)
    s, mc = cfg.data.synthetic, cfg.model_config_resolved()
    size = (mc.width, mc.height)
    assert len(prepared.train.sequences) == (2 + 1) * 2    # two seeds in world, one in the extra
    extra = load_sequence(synthetic_sequence(14, s.frames, size, cache, world=WorldConfig(**world)),
                          2, size)
    np.testing.assert_array_equal(prepared.train.sequences[4].images, extra.images)
    np.testing.assert_array_equal(prepared.train.sequences[4].depth, extra.depth)
    street_14 = prepared.train.sequences[2]
    assert not np.array_equal(street_14.depth, extra.depth)  # the same seed, the other world


def test_prepared_data_holds_the_samples_in_the_documented_order(tmp_path, cache):
    """prepare_training_data (what Trainer.run trains on) equals the data recomputed
    sequence by sequence in the order training_data's docstring states: per world, per
    train seed, per camera; then the real drive's train frames (repeated); validation in
    `world` on the config's camera; every sample's tensors bit for bit."""
    from configs.synth import SynthConfig, WorldConfig
    from pipeline.data.synth import generate_sequence
    from pipeline.training.samples import WindowDataset, load_sequence
    from pipeline.training.trainer import Trainer
    from pipeline.training.training_data import prepare_training_data, synthetic_sequence

    drive = generate_sequence(SynthConfig(seed=13, frames=8, width=192, height=64, cameras=(2,),
                                          dense_depth=False, dynamic_masks=False),
                              tmp_path / "kitti", "04", progress=False)
    real = [{"path": str(drive.path), "train_frames": [0, 5], "val_frames": [5, 8], "poses": "gt",
             "repeat": 2}]
    data = _cfg(tmp_path, cache).model_dump(mode="json")["data"]
    data["synthetic"].update(train_seeds=[11, 14], extra_worlds=[{"stop": False}])
    data["real"] = real
    cfg = _cfg(tmp_path, cache, data=data)
    prepared = prepare_training_data(cfg)

    s, mc = cfg.data.synthetic, cfg.model_config_resolved()
    size = (mc.width, mc.height)
    train = [load_sequence(synthetic_sequence(seed, s.frames, size, cache, world=world), cam, size)
             for world in (WorldConfig(), WorldConfig(stop=False)) for seed in (11, 14) for cam in (2, 3)]
    whole = load_sequence(drive, 2, size, ground_truth="lidar")
    train.append(whole.frames(0, 5))
    expected = WindowDataset(train, mc.num_views - 1, cfg.sources.min_baseline, [1] * 8 + [2])
    val = [load_sequence(synthetic_sequence(12, s.frames, size, cache), 2, size)]

    def same(a, b):
        assert vars(a).keys() == vars(b).keys()
        for k, v in vars(a).items():
            np.testing.assert_array_equal(v, vars(b)[k], err_msg=k)

    assert prepared.train.index == expected.index
    assert len(prepared.train) == 4 * 2 * 5 + 2 * 5
    for i in range(len(expected)):
        got, want = prepared.train[i], expected[i]
        assert got.keys() == want.keys()
        for k in want:
            torch.testing.assert_close(got[k], want[k], rtol=0, atol=0, msg=f"sample {i} {k}")
    assert len(prepared.val) == 1
    same(prepared.val[0], val[0])
    assert len(prepared.real_val) == 1
    same(prepared.real_val[0], whole.frames(5, 8))
    # The trainer's own path is that function.
    again = Trainer(cfg, progress=False).prepare_data()
    assert again.train.index == prepared.train.index
    for i in range(0, len(expected), 7):
        for k, v in prepared.train[i].items():
            torch.testing.assert_close(again.train[i][k], v, rtol=0, atol=0)


@pytest.mark.slow
def test_fusion_stage_trains_only_the_fusion_and_resumes_exactly(tmp_path, cache):
    """optim.fusion_steps: stage 1 leaves the fusion out, stage 2 moves only fusion.* tensors."""
    from pipeline.training.trainer import Trainer

    model = dict(TINY_MODEL, fusion="guided")
    optim = {"batch_size": 2, "steps": 2, "fusion_steps": 3, "max_lr": 1e-3}
    full = Trainer(_cfg(tmp_path / "a", cache, model=model, optim=optim, checkpoint_every=1),
                   progress=False, stop_after=2).run()
    assert not full["finished"] and full["seconds_per_step_by_stage"].keys() == {"1"}
    after_stage1 = _weights(tmp_path / "a" / "run" / "last.pt")
    # A fresh fusion module is never trained in stage 1 (no fused loss term, no gradient).
    fresh = Trainer(_cfg(tmp_path / "fresh", cache, model=model, optim=optim), progress=False)
    fresh._build(1)
    for k, v in fresh.model.state_dict().items():
        if k.startswith("fusion."):
            torch.testing.assert_close(after_stage1[k], v, rtol=0, atol=0, msg=k)
    part = Trainer(_cfg(tmp_path / "a", cache, model=model, optim=optim, checkpoint_every=1),
                   progress=False, stop_after=1).run()
    assert part["resumed_from_step"] == 2 and not part["finished"]
    state = torch.load(tmp_path / "a" / "run" / "last.pt", weights_only=True)
    assert state["step"] == 3 and len(state["fusion_optimizer"]["state"]) > 0
    rest = Trainer(_cfg(tmp_path / "a", cache, model=model, optim=optim), progress=False).run()
    assert rest["finished"] and rest["steps"] == 5 and rest["seconds_per_step_by_stage"].keys() == {"2"}
    end = _weights(tmp_path / "a" / "run" / "last.pt")
    moved = {k for k in end if not torch.equal(end[k], after_stage1[k])}
    assert moved and all(k.startswith("fusion.") for k in moved), sorted(moved)
    # The same five steps in one go give the same weights.
    Trainer(_cfg(tmp_path / "b", cache, model=model, optim=optim), progress=False).run()
    one_go = _weights(tmp_path / "b" / "run" / "last.pt")
    for k in end:
        torch.testing.assert_close(end[k], one_go[k], rtol=0, atol=0, msg=k)
    rows = (tmp_path / "b" / "run" / "metrics.csv").read_text().splitlines()
    assert [r.split(",")[0] for r in rows[1:]] == ["2", "4", "5"]


def test_fusion_stage_needs_a_learned_fusion(tmp_path, cache):
    from pipeline.training.trainer import Trainer

    with pytest.raises(ConfigError, match="fusion_steps"):
        Trainer(_cfg(tmp_path, cache, model=dict(TINY_MODEL, fusion="rule"),
                     optim={"steps": 2, "fusion_steps": 2}), progress=False)


def test_stage1_geometric_mean_stands_in_for_the_fused_term(tmp_path, cache):
    """stage1_fused_term: geometric_mean gives stage 1 a fused L1 term on sqrt(d_s d_m)."""
    import csv

    from pipeline.training.trainer import Trainer

    model = dict(TINY_MODEL, fusion="guided")
    rows = {}
    for term in ("none", "geometric_mean"):
        optim = {"batch_size": 2, "steps": 2, "fusion_steps": 1, "max_lr": 1e-3, "stage1_fused_term": term}
        Trainer(_cfg(tmp_path / term, cache, model=model, optim=optim), progress=False, stop_after=2).run()
        with open(tmp_path / term / "run" / "metrics.csv") as f:
            rows[term] = next(csv.DictReader(f))  # the validation at step 2, end of stage 1
    none, gm = rows["none"], rows["geometric_mean"]
    # Without the stand-in d_fuse is d_multi and not in the loss; with it, the term is its own.
    assert float(none["loss_depth_fuse"]) == pytest.approx(float(none["loss_depth_multi"]))
    assert float(gm["loss_depth_fuse"]) != pytest.approx(float(gm["loss_depth_multi"]), rel=1e-4)
    total = sum(float(gm[f"loss_{k}"]) for k in ("depth_single", "depth_multi", "depth_fuse",
                                                  "conf_single", "conf_multi"))
    assert float(gm["loss_total"]) == pytest.approx(total, rel=1e-5)
    a = _weights(tmp_path / "none" / "run" / "last.pt")
    b = _weights(tmp_path / "geometric_mean" / "run" / "last.pt")
    assert any(not torch.equal(a[k], b[k]) for k in a if not k.startswith("fusion."))


@pytest.mark.slow
def test_fusion_steps_may_change_before_the_fusion_stage_begins(tmp_path, cache):
    """A run stopped in stage 1 resumes with another fusion_steps exactly as a fresh
    run with that value (the fusion schedule is built from the config until it starts)."""
    from pipeline.training.trainer import Trainer

    model = dict(TINY_MODEL, fusion="guided")
    planned = {"batch_size": 2, "steps": 2, "fusion_steps": 4, "max_lr": 1e-3}
    changed = dict(planned, fusion_steps=2)
    Trainer(_cfg(tmp_path / "a", cache, model=model, optim=planned, checkpoint_every=1),
            progress=False, stop_after=1).run()
    rest = Trainer(_cfg(tmp_path / "a", cache, model=model, optim=changed), progress=False).run()
    assert rest["resumed_from_step"] == 1 and rest["finished"] and rest["steps"] == 4
    Trainer(_cfg(tmp_path / "b", cache, model=model, optim=changed), progress=False).run()
    a, b = (torch.load(tmp_path / r / "run" / "last.pt", weights_only=True) for r in "ab")
    for k in a["model"]:
        torch.testing.assert_close(a["model"][k], b["model"][k], rtol=0, atol=0, msg=k)
    assert a["fusion_scheduler"]["total_steps"] == 2 == b["fusion_scheduler"]["total_steps"]


@pytest.mark.slow
def test_fusion_only_run_on_a_trained_checkpoint(tmp_path, cache):
    """init_from + steps 0 + fusion_steps: a new fusion fitted to frozen trained branches."""
    from afnet.checkpoint import load_checkpoint
    from pipeline.training.trainer import Trainer

    Trainer(_cfg(tmp_path / "joint", cache, steps=2), progress=False).run()
    joint_pt = tmp_path / "joint" / "run" / "model.pt"
    joint, _ = load_checkpoint(joint_pt)
    optim = {"batch_size": 2, "steps": 0, "fusion_steps": 2, "max_lr": 1e-3}
    summary = Trainer(_cfg(tmp_path / "fit", cache, model=dict(TINY_MODEL, fusion="guided"),
                           optim=optim, init_from=str(joint_pt)), progress=False).run()
    assert summary["finished"] and summary["seconds_per_step_by_stage"].keys() == {"2"}
    assert summary["init_from"]["fusion"] == "af" and not summary["init_from"]["fusion_loaded"]
    assert summary["init_from"]["steps"] == 2 and summary["init_from"]["wall_time_s"] > 0
    fitted, _ = load_checkpoint(tmp_path / "fit" / "run" / "model.pt")
    assert fitted.config.fusion == "guided"
    theirs = joint.state_dict()
    for k, v in fitted.state_dict().items():
        if not k.startswith("fusion."):
            torch.testing.assert_close(v, theirs[k], rtol=0, atol=0, msg=k)
    with pytest.raises(CheckpointError, match="another model configuration"):
        Trainer(_cfg(tmp_path / "bad", cache, model=dict(TINY_MODEL, head_channels=24, fusion="guided"),
                     optim=optim, init_from=str(joint_pt)), progress=False).run()
    with pytest.raises(ValueError, match="init_from"):
        _cfg(tmp_path / "none", cache, optim=dict(optim, fusion_steps=2), init_from=None)


def test_mirror_keeps_projection_consistent():
    """A mirrored sample is the mirror world: every 3D point projects to u' = W - 1 - u
    in every view (with the mirrored K and poses), at the same v and depth."""
    from pipeline.training.samples import mirror

    rng = np.random.default_rng(3)
    W, H = 64, 32
    K = torch.tensor([[50.0, 0, 30.3, 0], [0, 50.0, 15.7, 0], [0, 0, 1, 0], [0, 0, 0, 1]])[None]
    E = torch.eye(4).repeat(1, 3, 1, 1)
    for n in range(3):
        a = rng.uniform(-0.1, 0.1)
        E[0, n, :3, :3] = torch.tensor([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
        E[0, n, :3, 3] = torch.tensor(rng.uniform(-1, 1, 3))
    images = torch.rand(1, 3, 3, H, W)
    depth = torch.rand(1, 1, H, W)
    im2, d2, K2, E2 = mirror(images, depth, K, E, torch.tensor([True]))
    assert torch.equal(im2[0, :, :, :, 0], images[0, :, :, :, -1]) and torch.equal(d2[..., 0], depth[..., -1])
    F = torch.diag(torch.tensor([-1.0, 1, 1, 1]))
    for _ in range(5):
        p = torch.tensor([*rng.uniform(-5, 5, 2), rng.uniform(5, 20), 1.0], dtype=torch.float32)
        for n in range(3):
            c, c2 = E[0, n] @ p, E2[0, n] @ (F @ p)
            u, v = (K[0, :3, :3] @ c[:3])[:2] / c[2]
            u2, v2 = (K2[0, :3, :3] @ c2[:3])[:2] / c2[2]
            assert abs(float(u2 - (W - 1 - u))) < 1e-4 and abs(float(v2 - v)) < 1e-4
            assert abs(float(c2[2] - c[2])) < 1e-5
    same = mirror(images, depth, K, E, torch.tensor([False]))
    assert same[0] is images and same[3] is E


def test_frozen_norm_statistics_keep_the_running_statistics_while_weights_train(tmp_path, cache):
    """optim.freeze_norm_statistics: every BatchNorm's running mean and variance stay as
    they were while the convolutions (and the BatchNorms' own scale and shift) move; without
    it the statistics move too."""
    from pipeline.training.trainer import Trainer

    ends = {}
    for frozen in (True, False):
        optim = {"batch_size": 2, "steps": 2, "max_lr": 1e-3, "freeze_norm_statistics": frozen}
        t = Trainer(_cfg(tmp_path / str(frozen), cache, optim=optim), progress=False)
        t._build(1)
        start = {k: v.clone() for k, v in t.model.state_dict().items()}
        t.run()
        ends[frozen] = (start, _weights(tmp_path / str(frozen) / "run" / "last.pt"))
    start, end = ends[True]
    stats = [k for k in start if k.endswith(("running_mean", "running_var"))]
    assert stats
    for k in stats:
        torch.testing.assert_close(end[k], start[k], rtol=0, atol=0, msg=k)
    assert any(not torch.equal(end[k], start[k]) for k in start if k.endswith("weight"))
    start, end = ends[False]
    assert any(not torch.equal(end[k], start[k]) for k in stats)


def test_grey_augmentation_is_what_a_grey_camera_feeds_the_network():
    """A sample picked by the grey augmentation is, in every view, the image OpenCV's grey
    conversion gives (what slam_adapters.base.grey_image and KITTI's cameras 0/1 give),
    replicated to three channels as afnet.model.normalize_image feeds grey; the others are
    untouched, and the share picked follows the probability."""
    import cv2

    from pipeline.training.augment import greyscale

    rng = np.random.default_rng(5)
    u8 = rng.integers(0, 256, (6, 3, 3, 8, 10), dtype=np.uint8)
    images = torch.from_numpy(u8).float() / 255
    out = greyscale(images, torch.Generator().manual_seed(1), 0.5)
    picked = [b for b in range(6) if not torch.equal(out[b], images[b])]
    assert 0 < len(picked) < 6
    for b in range(6):
        if b not in picked:
            assert torch.equal(out[b], images[b])
            continue
        for n in range(3):
            rgb = np.ascontiguousarray(u8[b, n].transpose(1, 2, 0))
            want = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY).astype(np.float32) / 255
            for c in range(3):
                assert np.abs(out[b, n, c].numpy() - want).max() <= 0.5 / 255 + 1e-6
    assert greyscale(images, torch.Generator(), 0.0) is images
    many = greyscale(torch.rand(2000, 1, 3, 1, 1) * 0.5 + torch.tensor([0.0, 0.5, 0.0]).view(1, 1, 3, 1, 1),
                     torch.Generator().manual_seed(2), 0.3)
    share = float((many[:, 0, 0] == many[:, 0, 1]).float().mean())
    assert 0.26 < share < 0.34


def test_multi_view_loss_can_leave_out_perturbed_samples():
    from afnet.loss import afnet_loss
    from afnet.model import DepthResult

    gt = torch.full((2, 1, 4, 4), 10.0)
    d = torch.full((2, 1, 4, 4), 10.0)
    d_multi = d.clone()
    d_multi[1] = 20.0  # wrong only in the second sample (say: perturbed poses)
    c = torch.ones_like(d)
    r = DepthResult(d, d, d_multi, c, c, c, c, c)
    assert float(afnet_loss(r, gt).depth_multi) == pytest.approx(5.0)
    assert float(afnet_loss(r, gt, multi_samples=torch.tensor([True, False])).depth_multi) == 0.0
    assert float(afnet_loss(r, gt, multi_samples=torch.tensor([False, True])).depth_multi) == pytest.approx(10.0)


@pytest.mark.slow
def test_init_from_may_widen_the_depth_range(tmp_path, cache):
    """A run may start from a checkpoint of another depth range: every weight is taken,
    the anchors (and cost-volume planes) are the new range's; the training time of
    the chain of runs is summed."""
    from afnet.checkpoint import load_checkpoint
    from pipeline.training.trainer import Trainer

    first = Trainer(_cfg(tmp_path / "a", cache, steps=2), progress=False).run()
    pt = tmp_path / "a" / "run" / "model.pt"
    cfg = _cfg(tmp_path / "b", cache, steps=1, model=dict(TINY_MODEL, max_depth=80.0), init_from=str(pt))
    trainer = Trainer(cfg, progress=False)
    trainer._build(1)
    theirs = load_checkpoint(pt)[0].state_dict()
    for k, v in trainer.model.state_dict().items():
        if k != "depth_anchors":
            torch.testing.assert_close(v, theirs[k], rtol=0, atol=0, msg=k)
    assert float(trainer.model.depth_anchors[-1]) == pytest.approx(80.0)
    assert float(theirs["depth_anchors"][-1]) == pytest.approx(60.0)
    assert float(trainer.model.cost_volume.depths[-1]) == pytest.approx(80.0)
    second = Trainer(cfg, progress=False).run()
    assert second["init_from"]["depth_range"] == [1.0, 60.0]
    assert second["total_training_s"] == pytest.approx(second["wall_time_s"] + first["wall_time_s"])
    with pytest.raises(CheckpointError, match="another model configuration"):
        Trainer(_cfg(tmp_path / "c", cache, model=dict(TINY_MODEL, num_anchors=16), init_from=str(pt)),
                progress=False)._build(1)


@pytest.mark.slow
def test_real_drive_frames_train_and_held_back_frames_only_score(tmp_path):
    """data.real: the train frames are windows of the training data (repeated), the
    held-back frames are scored as real_* and never reach a training window."""
    from configs.synth import SynthConfig
    from pipeline.data.synth import generate_sequence
    from pipeline.training.trainer import Trainer

    seq = generate_sequence(SynthConfig(seed=13, frames=8, width=192, height=64, cameras=(2,),
                                        dense_depth=False, dynamic_masks=False),
                            tmp_path / "kitti", "04", progress=False)
    real = [{"path": str(seq.path), "train_frames": [0, 5], "val_frames": [5, 8], "poses": "gt",
             "repeat": 3}]
    cfg = _cfg(tmp_path, tmp_path / "unused", steps=2, data={"synthetic": None, "real": real},
               augment={"flip_prob": 0.5, "multi_loss": "true_poses"})
    prepared = Trainer(cfg, progress=False).prepare_data()
    data = prepared.train
    assert len(data) == 5 * 3 and len(data.sequences[0]) == 5
    assert len(prepared.real_val) == 1 and len(prepared.real_val[0]) == 3
    np.testing.assert_array_equal(prepared.real_val[0].T_w_cam, seq.calib.T_w_cam(seq.gt_poses, 2)[5:8])
    summary = Trainer(cfg, progress=False).run()
    assert summary["finished"]
    assert summary["validation"]["real_fuse"]["frames"] == 3
    with pytest.raises(ValueError, match="overlap"):
        _cfg(tmp_path, tmp_path, data={"synthetic": None, "real": [dict(real[0], val_frames=[4, 8])]})


def test_real_drive_pose_options_reach_the_pose_source(tmp_path, monkeypatch):
    """data.real.pose_options: checked against the source's options when the config loads,
    and handed to the pose source when the drive is read (kiss-icp's `ground: drop` for the
    raw excerpt, whose default kiss-icp path is 24 % short)."""
    import pipeline.training.training_data as td
    from configs.synth import SynthConfig
    from pipeline.data.synth import generate_sequence

    seq = generate_sequence(SynthConfig(seed=13, frames=6, width=192, height=64, cameras=(2,),
                                        dense_depth=False, dynamic_masks=False),
                            tmp_path / "kitti", "04", progress=False)
    real = {"path": str(seq.path), "train_frames": [0, 6], "poses": "kiss-icp",
            "pose_options": {"ground": "drop"}}
    cfg = _cfg(tmp_path, tmp_path / "unused", data={"synthetic": None, "real": [real]})
    seen = {}

    class Source:
        def estimate(self, s):
            return type("T", (), {"poses": s.gt_poses})()

    def fake(spec, **options):
        seen[spec] = options
        return Source()

    monkeypatch.setattr(td, "get_pose_source", fake)
    td.load_real_drive(cfg.data.real[0], (192, 64))
    assert seen == {"kiss-icp": {"ground": "drop"}}
    for bad, match in (({"grund": "drop"}, "grund"), ({"ground": "sometimes"}, "ground")):
        with pytest.raises(ValueError, match=match):
            _cfg(tmp_path, tmp_path, data={"synthetic": None, "real": [dict(real, pose_options=bad)]})
    with pytest.raises(ValueError, match="'gt' takes no pose_options"):
        _cfg(tmp_path, tmp_path, data={"synthetic": None,
                                       "real": [dict(real, poses="gt")]})


def test_photometric_drive_trains_without_depth_ground_truth(tmp_path):
    """data.real with supervision 'photometric': a drive without LiDAR or depth is read
    without ground truth, every frame with sources is a training window, and the trainer
    adds the photometric term (logged as loss_photometric, positive) for it; the config
    refuses such a drive without photometric_weight or with val_frames."""
    from configs.synth import SynthConfig
    from pipeline.data.synth import generate_sequence
    from pipeline.training.trainer import Trainer

    seq = generate_sequence(SynthConfig(seed=14, frames=8, width=192, height=64, cameras=(2,),
                                        dense_depth=False, lidar=False, dynamic_masks=False),
                            tmp_path / "kitti", "05", progress=False)
    real = [{"path": str(seq.path), "train_frames": [0, 6], "poses": "gt", "repeat": 2,
             "supervision": "photometric"}]
    cfg = _cfg(tmp_path, tmp_path / "unused", steps=2, data={"synthetic": None, "real": real},
               photometric_weight=1.0, val_every=2)
    prepared = Trainer(cfg, progress=False).prepare_data()
    data = prepared.train
    assert len(data) == 6 * 2 and data.sequences[0].self_supervised
    assert not data.sequences[0].depth.any() and prepared.real_val == []
    sample = data[0]
    assert bool(sample["self_supervised"]) and not sample["depth"].any()
    summary = Trainer(cfg, progress=False).run()
    assert summary["finished"]
    rows = (tmp_path / "run" / "metrics.csv").read_text().splitlines()
    header, last = rows[0].split(","), rows[-1].split(",")
    assert float(last[header.index("loss_photometric")]) > 0
    with pytest.raises(ValueError, match="photometric_weight"):
        _cfg(tmp_path, tmp_path, data={"synthetic": None, "real": real})
    with pytest.raises(ValueError, match="val_frames"):
        _cfg(tmp_path, tmp_path, data={"synthetic": None, "real": [dict(real[0], val_frames=[6, 8])]},
             photometric_weight=1.0)


def test_bf16_training_learns_and_fp16_needs_cuda(tmp_path, cache):
    """precision: bf16 autocast on the CPU trains (finite, falling loss, the weights move and
    stay fp32); fp16 on a CPU is a ConfigError before any data is made."""
    from pipeline.training.trainer import Trainer

    with pytest.raises(ConfigError, match="'fp16' needs a CUDA device"):
        Trainer(_cfg(tmp_path, cache, precision="fp16", device="cpu"), progress=False)
    cfg = _cfg(tmp_path, cache, steps=8, precision="bf16", device="cpu",
               optim={"batch_size": 2, "steps": 8, "max_lr": 1e-3, "pct_start": 0.3})
    Trainer(cfg, progress=False).run()
    rows = (tmp_path / "run" / "metrics.csv").read_text().splitlines()
    header, values = rows[0].split(","), [r.split(",") for r in rows[1:]]
    loss = [float(v[header.index("loss")]) for v in values]  # the running loss at each validation
    assert all(np.isfinite(loss)) and loss[-1] < loss[0], loss
    weights = _weights(tmp_path / "run" / "last.pt")
    assert all(v.dtype != torch.bfloat16 for v in weights.values())


def test_validation_is_the_windowed_estimators_depth_of_the_training_windows(tmp_path):
    # validate_on scores the training's windows (every `every`-th) through the one windowed
    # estimator; the reference here is each window through AFNet.forward as a training batch
    # (what validation did before): the same figures to float rounding.
    from afnet.model import AFNet
    from configs.model import ModelConfig
    from configs.synth import SynthConfig
    from pipeline.data.synth import generate_sequence
    from pipeline.evaluation.depth_metrics import AFNET_PROTOCOL, depth_metrics, mean_metrics
    from pipeline.training.engine import normalise, prepare_batch
    from pipeline.training.samples import load_sequence
    from pipeline.training.training_data import windows
    from pipeline.training.validation import validate_on

    torch.manual_seed(0)
    model_cfg = ModelConfig.model_validate(TINY_MODEL)
    model = AFNet(model_cfg).eval()
    size = (model_cfg.width, model_cfg.height)
    seqs = [load_sequence(generate_sequence(SynthConfig(seed=seed, frames=9, width=size[0],
                                                        height=size[1], cameras=(2,), lidar=False),
                                            tmp_path / str(seed), "00", progress=False), 2, size)
            for seed in (31, 32)]
    got = validate_on(model, model_cfg, seqs, every=2)
    ds = windows(seqs, model_cfg, model.sources)
    per = {name: [] for name in ("fuse", "single", "multi")}
    with torch.inference_mode():
        for i in range(0, len(ds), 2):
            b = prepare_batch(torch.utils.data.default_collate([ds[i]]), model_cfg, torch.device("cpu"))
            r = model(normalise(b["images01"], model_cfg), b["K"], b["extrinsics"])
            for name in per:
                per[name].append(depth_metrics(r.depth(name)[0, 0].numpy(), b["depth"][0, 0].numpy(),
                                               AFNET_PROTOCOL))
    for name, rows in per.items():
        want = mean_metrics(rows)
        assert got[name]["frames"] == want["frames"] == len(range(0, len(ds), 2))
        for key in ("abs_rel", "rmse", "a1"):
            assert got[name][key] == pytest.approx(want[key], rel=1e-5), (name, key)
