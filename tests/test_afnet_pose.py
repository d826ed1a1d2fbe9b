"""AFNet-Pose (afnet.pose_correction): the pose with the better single-view warp is taken."""
from __future__ import annotations

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from afnet.geometry import warp_images
from afnet.pose_correction import PoseCorrection, euler_to_matrix, matrix_to_euler, pose_loss
from afnet.pose_noise import euler_to_rotation, rotation_to_euler
from configs.model import ModelConfig
from tests.conftest import TINY_MODEL


def test_euler_convention_is_the_pose_noise_benchmarks():
    rng = np.random.default_rng(0)
    for _ in range(20):
        a = rng.uniform(-0.3, 0.3, 3)
        R = euler_to_rotation(a)
        np.testing.assert_allclose(euler_to_matrix(torch.tensor(a)).numpy(), R, atol=1e-12)
        np.testing.assert_allclose(matrix_to_euler(torch.tensor(R)).numpy(), rotation_to_euler(R),
                                   atol=1e-12)


def _pair(shift_m: float = 0.5):
    """A textured fronto-parallel plane 10 m away seen from two cameras `shift_m` apart:
    (images01 (1, 2, 3, H, W) reference first, depth (1, 1, H, W), K (1, 4, 4), T_src_ref true)."""
    g = torch.Generator().manual_seed(0)
    H, W = 64, 160
    src = F.interpolate(torch.rand(1, 3, H // 4, W // 4, generator=g), size=(H, W), mode="bilinear",
                        align_corners=False)
    depth = torch.full((1, 1, H, W), 10.0)
    K = torch.eye(4)[None].clone()
    K[0, 0, 0] = K[0, 1, 1] = 100.0
    K[0, 0, 2], K[0, 1, 2] = W / 2, H / 2
    T = torch.eye(4, dtype=torch.float64)[None, None].clone()
    T[0, 0, 0, 3] = shift_m
    ref, _ = warp_images(src[:, None], depth, K[:, :3, :3], T)
    return torch.stack([ref[:, 0], src], 1), depth, K, T


def test_the_pose_whose_warp_matches_is_taken():
    images01, depth, K, T_true = _pair()
    wrong = T_true.clone()
    wrong[..., 0, 3] = 1.5
    module = PoseCorrection(channels=8)
    feats = torch.zeros(1, 8, 2, 5), torch.zeros(1, 1, 8, 2, 5)
    # The decoder predicts the true pose, the input is wrong: the prediction is taken ...
    module.predict = lambda f_ref, f_src: (T_true, torch.zeros(1, 1, 3), T_true[..., :3, 3].float())
    chosen, choice = module(*feats, images01, depth, K, wrong)
    assert bool(choice.predicted.all()) and torch.equal(chosen, T_true)
    assert float(choice.ssim_predicted) > 0.9 > float(choice.ssim_input)
    # ... and the other way round the input is kept.
    module.predict = lambda f_ref, f_src: (wrong, torch.zeros(1, 1, 3), wrong[..., :3, 3].float())
    chosen, choice = module(*feats, images01, depth, K, T_true)
    assert not bool(choice.predicted.any()) and torch.equal(chosen, T_true)


def test_an_untrained_module_predicts_the_identity_and_keeps_the_input_pose():
    images01, depth, K, T_true = _pair()
    module = PoseCorrection(channels=8)
    g = torch.Generator().manual_seed(1)
    chosen, choice = module(torch.randn(1, 8, 2, 5, generator=g), torch.randn(1, 1, 8, 2, 5, generator=g),
                            images01, depth, K, T_true)
    assert not choice.euler.detach().abs().any() and not choice.translation.detach().abs().any()
    assert not bool(choice.predicted.any()) and torch.equal(chosen, T_true)
    assert float(pose_loss(choice, T_true).detach()) == pytest.approx(0.5 / 3)  # mean |t| error


def test_pose_correction_needs_the_one_way_exchange():
    with pytest.raises(ValueError, match="into_multi"):
        ModelConfig.model_validate({**TINY_MODEL, "pose_correction": True})
    plain = ModelConfig.model_validate(TINY_MODEL)
    assert "pose_correction" not in plain.model_dump()  # older configs dump and hash as before


def test_afnet_pose_forward_and_its_choice(tmp_path):
    from afnet.checkpoint import load_checkpoint, save_checkpoint
    from afnet.model import AFNet

    cfg = ModelConfig.model_validate({**TINY_MODEL, "exchange": "into_multi", "pose_correction": True})
    torch.manual_seed(0)
    model = AFNet(cfg).eval()
    g = torch.Generator().manual_seed(0)
    images = torch.randn(2, 3, 3, 64, 224, generator=g)
    K = torch.eye(4).repeat(2, 1, 1)
    K[:, 0, 0] = K[:, 1, 1] = 100.0
    K[:, 0, 2], K[:, 1, 2] = 112.0, 32.0
    E = torch.eye(4).repeat(2, 3, 1, 1)
    E[:, 1, 2, 3], E[:, 2, 2, 3] = 1.0, -1.0
    r = model(images, K, E)
    assert r.pose.predicted.shape == (2, 2) and r.d_fuse.shape == (2, 1, 64, 224)
    # Without the module the same weights (less its own) give the plain network's depth, since
    # the single-view branch is computed the same way either way (exchange into_multi).
    plain = AFNet(cfg.model_copy(update={"pose_correction": False})).eval()
    plain.load_state_dict({k: v for k, v in model.state_dict().items()
                           if not k.startswith("pose_correction.")})
    torch.testing.assert_close(plain(images, K, E).d_single, r.d_single)
    save_checkpoint(model, tmp_path / "p.pt")
    back, _ = load_checkpoint(tmp_path / "p.pt")
    assert back.config.pose_correction and back.pose_correction is not None


@pytest.mark.slow
def test_training_afnet_pose_from_a_plain_checkpoint(tmp_path):
    from configs.train import TrainConfig
    from pipeline.training.trainer import Trainer
    from tests.test_training import TINY_MODEL as TRAIN_TINY

    def cfg(out, **over):
        return TrainConfig.model_validate({
            "model": {**TRAIN_TINY, "exchange": "into_multi"},
            "data": {"synthetic": {"train_seeds": [11], "val_seeds": [12], "frames": 5,
                                   "cache_dir": str(tmp_path / "cache")}},
            "optim": {"batch_size": 2, "steps": 2, "max_lr": 1e-3},
            "augment": {"pose_noise_prob": 0.5, "identity_prob": 0.25, "flip_prob": 0.5},
            "val_every": 2, "checkpoint_every": 2, "out_dir": str(tmp_path / out), "threads": 1,
            **over})

    plain = Trainer(cfg("plain"), progress=False).run()
    assert plain["finished"]
    with pytest.raises(ValueError, match="pose_correction"):
        cfg("x", pose_loss_weight=1.0)
    pose = Trainer(cfg("pose", model_overrides={"pose_correction": True}, pose_loss_weight=1.0,
                       init_from=str(tmp_path / "plain" / "model.pt")), progress=False).run()
    assert pose["finished"]
    rows = (tmp_path / "pose" / "metrics.csv").read_text().splitlines()
    assert "loss_pose" in rows[0]


def test_a_run_says_which_pose_each_source_took(tmp_path, monkeypatch):
    # AFNet-Pose in a mapping run: per frame, which pose each source took and both SSIM
    # scores go to metrics.json (per_frame and a run summary), the run folder (a resumed
    # run reads them back) and the recording. The module is made to take its own pose for
    # the first source and the input pose for the second, so the share is known: 1/2.
    import json

    from afnet.checkpoint import save_checkpoint
    from afnet.model import AFNet
    from afnet.pose_correction import PoseChoice
    from configs.loading import load
    from configs.run import RunConfig
    from configs.synth import SynthConfig
    from pipeline.data.synth import generate_sequence
    from pipeline.mapping.mapping_run import MappingRun
    from rerun.chunk import RrdReader

    def first_source_predicted(self, f_ref, f_src, images01, d_single, K, T_input):
        T_pred, euler, t = self.predict(f_ref, f_src)
        take = torch.zeros(T_pred.shape[:2], dtype=torch.bool)
        take[:, 0] = True
        s_in = torch.full(take.shape, 0.5)
        s_pr = torch.where(take, 0.75, 0.25)
        chosen = torch.where(take[..., None, None], T_pred, T_input)
        return chosen, PoseChoice(take, s_in, s_pr, euler, t)

    monkeypatch.setattr(PoseCorrection, "forward", first_source_predicted)
    seq = generate_sequence(SynthConfig(seed=21, frames=6, width=416, height=128),
                            tmp_path / "seq", "00", progress=False)
    torch.manual_seed(0)
    cfg = ModelConfig.model_validate({**TINY_MODEL, "exchange": "into_multi", "pose_correction": True})
    save_checkpoint(AFNet(cfg), tmp_path / "pose.pt")
    run_cfg = load(RunConfig, None, {"depth.checkpoint": str(tmp_path / "pose.pt"),
                                     "depth.threads": 1, "tsdf.weight_threshold": 0.0})
    out = tmp_path / "run"
    MappingRun(run_cfg, seq, out, progress=False, stop_after=3).run()
    MappingRun(run_cfg, seq, out, progress=False).run()  # frames 0-2 read back from the folder
    metrics = json.loads((out / "metrics.json").read_text())
    for row in metrics["per_frame"]:
        assert row["pose_correction"] == {"predicted": [True, False], "ssim_input": [0.5, 0.5],
                                          "ssim_predicted": [0.75, 0.25]}, row["frame"]
    summary = metrics["pose_correction"]
    assert summary["frames"] == 6 and summary["sources"] == 12
    assert summary["predicted_taken"] == 6 and summary["predicted_share"] == 0.5
    assert summary["ssim_taken_mean"] == pytest.approx(0.625)  # 0.75 taken, 0.5 kept
    frames: dict[str, set] = {}
    for chunk in RrdReader(out / "run.rrd").stream():
        if not chunk.is_static and "frame" in chunk.timeline_names:
            rows = chunk.to_record_batch().column("frame").to_pylist()
            frames.setdefault(str(chunk.entity_path).strip("/"), set()).update(rows)
    for entity in ("metrics/pose_correction/predicted_share", "metrics/pose_correction/ssim_input",
                   "metrics/pose_correction/ssim_predicted"):
        assert frames.get(entity) == set(range(6)), entity
