"""Appearance randomisation of synthetic samples (pipeline/training/appearance.py)."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from configs.train import AppearanceConfig, ColourReference
from pipeline.training.appearance import colour_statistics, randomise

REPO = Path(__file__).resolve().parents[1]
RAW = REPO.parent / "shared" / "data" / "kitti_raw" / "2011_09_26" / "2011_09_26_drive_0000_sync"


def _batch(B=6, N=3, H=24, W=64, seed=0):
    g = torch.Generator().manual_seed(seed)
    base = torch.rand(B, 1, 3, H, W, generator=g) * 0.6 + 0.2
    images = base.expand(B, N, 3, H, W).clone()   # every view the same picture
    sky = torch.zeros(B, N, 1, H, W, dtype=torch.bool)
    sky[..., : H // 4, :] = True
    return images, sky


def test_off_is_the_identity_and_a_seed_repeats():
    images, sky = _batch()
    assert randomise(images, sky, AppearanceConfig(prob=0.0), torch.Generator()) is images
    cfg = AppearanceConfig(prob=1.0)
    a = randomise(images, sky, cfg, torch.Generator().manual_seed(3))
    b = randomise(images, sky, cfg, torch.Generator().manual_seed(3))
    torch.testing.assert_close(a, b, rtol=0, atol=0)
    assert a.shape == images.shape and float(a.min()) >= 0 and float(a.max()) <= 1
    assert float((a - images).abs().mean()) > 0.02


def test_views_of_a_sample_change_alike_but_for_sensor_noise():
    images, sky = _batch()
    cfg = AppearanceConfig(prob=1.0, noise_std=0.0)
    out = randomise(images, sky, cfg, torch.Generator().manual_seed(1))
    for n in (1, 2):
        torch.testing.assert_close(out[:, n], out[:, 0], rtol=0, atol=1e-6)
    noisy = randomise(images, sky, AppearanceConfig(prob=1.0, noise_std=0.05, blur_sigma=0),
                      torch.Generator().manual_seed(1))
    assert float((noisy[:, 1] - noisy[:, 0]).abs().max()) > 1e-3  # drawn per view


def test_sky_is_replaced_only_where_the_mask_says():
    images, sky = _batch()
    cfg = AppearanceConfig(prob=1.0, sky_prob=1.0, exposure_ev=0, blur_sigma=0, vignetting=0,
                           noise_std=0)
    # Colour statistics are drawn per sample with prob. 0.8: compare the sky's rows alone for
    # being a gradient of one colour per row, which the random picture is not.
    out = randomise(images, sky, cfg, torch.Generator().manual_seed(2))
    sky_rows = out[:, 0, :, : sky.shape[-2] // 4]
    assert float(sky_rows.std(dim=-1).max()) < 1e-5           # one colour a row
    ground = out[:, 0, :, sky.shape[-2] // 4:]
    assert float(ground.std(dim=-1).mean()) > 0.05            # the picture is still there


def test_colour_statistics_move_towards_the_reference():
    images, sky = _batch(B=64, seed=4)
    target = np.array([[0.30, 0.35, 0.40, 0.30, 0.30, 0.30]], np.float32)
    cfg = AppearanceConfig(prob=1.0, sky_prob=0, exposure_ev=0, blur_sigma=0, vignetting=0, noise_std=0)
    out = randomise(images, sky, cfg, torch.Generator().manual_seed(5), target)

    def distance(x):
        stats = torch.stack([torch.cat([s.mean(dim=(1, 2)), s.std(dim=(1, 2))]) for s in x[:, 0]])
        return (stats - torch.from_numpy(target)).abs().mean(1)

    before, after = distance(images), distance(out)
    assert float(after.mean()) < 0.6 * float(before.mean())


def test_colour_statistics_of_frames():
    frames = np.zeros((2, 4, 4, 3), np.uint8)
    frames[1, ..., 0] = 255
    frames[1, :2, :, 2] = 255
    s = colour_statistics(frames)
    np.testing.assert_allclose(s[0], 0, atol=1e-7)
    np.testing.assert_allclose(s[1], [1, 0, 0.5, 0, 0, 0.5], atol=1e-6)


def test_sample_sky_is_the_dense_depths_zeros(tmp_path):
    from pipeline.training.samples import WindowDataset, load_sequence
    from pipeline.training.training_data import synthetic_sequence

    seq = synthetic_sequence(11, 5, (96, 32), tmp_path)
    loaded = load_sequence(seq, 2, (96, 32))
    assert loaded.dense
    item = WindowDataset([loaded], 2)[2]
    assert item["sky"].shape == (3, 1, 32, 96)
    np.testing.assert_array_equal(item["sky"][0, 0].numpy(), loaded.depth[2] == 0)
    assert 0 < float(item["sky"].float().mean()) < 0.5


@pytest.mark.skipif(not RAW.is_dir(), reason=f"needs the real KITTI raw excerpt at {RAW}")
def test_colour_reference_reads_images_only_and_lidar_frames_have_no_sky(tmp_path):
    from pipeline.training.samples import WindowDataset, load_sequence
    from pipeline.training.training_data import colour_reference
    from pipeline.data.sequence_spec import open_sequence

    stats = colour_reference([ColourReference(path=str(RAW), camera=2, frames=(0, 4))], (320, 96))
    assert stats.shape == (4, 6) and 0.2 < float(stats[:, :3].mean()) < 0.6
    seq = open_sequence(str(RAW), progress=False)
    loaded = load_sequence(seq, 2, (96, 32), poses_w_cam0=np.tile(np.eye(4), (len(seq), 1, 1))
                           + np.arange(len(seq))[:, None, None] * np.eye(4)[None, 3:4, :] * 0,
                           ground_truth="lidar")
    assert not loaded.dense
    item = WindowDataset([loaded], 2)[3]
    assert not bool(item["sky"].any())
    with pytest.raises(Exception, match="reach past"):
        colour_reference([ColourReference(path=str(RAW), camera=2, frames=(50, 70))], (96, 32))


@pytest.mark.slow
def test_a_training_run_with_new_looks(tmp_path):
    from configs.train import TrainConfig
    from pipeline.training.trainer import Trainer
    from tests.test_training import TINY_MODEL

    cfg = TrainConfig.model_validate({
        "model": TINY_MODEL,
        "data": {"synthetic": {"train_seeds": [11], "val_seeds": [12], "frames": 5,
                               "cache_dir": str(tmp_path / "cache")}},
        "optim": {"batch_size": 2, "steps": 2, "max_lr": 1e-3},
        "augment": {"appearance": {"prob": 1.0}, "grey_prob": 0.5},
        "val_every": 2, "checkpoint_every": 2, "out_dir": str(tmp_path / "run"), "threads": 1,
    })
    summary = Trainer(cfg, progress=False).run()
    assert summary["finished"] and np.isfinite(summary["validation"]["fuse"]["abs_rel"])
