"""The shipped checkpoint on real KITTI frames it was never trained on.

The real KITTI raw excerpt in ../shared (56 frames of camera 2 with LiDAR) is split
by configs/train_cpu_real.yaml: frames 0-39 are trained on, frames 40-55 are held
back. Here the held-back frames are scored as the field scores KITTI depth: the
network's depth upsampled to 1242x375 against the LiDAR projected at that size,
1e-3..80 m, Garg crop, no median scaling, kiss-icp poses for the multi-view branch
(pipeline.experiments.real_frames). Bounds (issue 17): fused AbsRel <= 0.15 and delta < 1.25 >=
0.80; a constant per image (its LiDAR median) is what any depth network must beat.
"""
from __future__ import annotations

import numpy as np
import pytest

from configs.run import SHIPPED_CHECKPOINT
from configs.loading import load
from configs.train import TrainConfig
from tests.conftest import REPO, require_shared

#: Minutes-scale module: left out of the fast tier (`make test-fast`).
pytestmark = pytest.mark.slow

DRIVE = ("data", "kitti_raw", "2011_09_26", "2011_09_26_drive_0000_sync")


@pytest.fixture(scope="module")
def held_back():
    drive = require_shared(*DRIVE)
    from afnet.checkpoint import load_checkpoint
    from pipeline.experiments.real_frames import score_real

    real = load(TrainConfig, REPO / "configs" / "train_cpu_real.yaml").data.real[0]
    model, _ = load_checkpoint(SHIPPED_CHECKPOINT)
    return real, score_real(model, drive, *real.val_frames, real.poses, real.camera)


def test_held_back_frames_were_never_trained_on(held_back):
    real, result = held_back
    first, stop = real.val_frames
    assert real.train_frames[1] <= first and stop - first >= 16
    assert sorted(result["depth"]) == list(range(first, stop))


def test_fused_depth_on_real_frames_meets_the_bounds(held_back):
    _, r = held_back
    fused = r["fuse"]["raw"]
    assert fused["abs_rel"] <= 0.15, fused
    assert fused["a1"] >= 0.80, fused
    assert fused["abs_rel"] < r["constant_median"]["abs_rel"]


def test_real_depth_is_scored_at_full_resolution(held_back):
    _, r = held_back
    t = min(r["depth"])
    assert r["depth"][t].shape == (375, 1242) and r["gt"][t].shape == (375, 1242)
    # The LiDAR ground truth: about 16.6k points a frame, up to 80 m.
    assert 10_000 < int((r["gt"][t] > 0).sum()) < 25_000
    assert np.isfinite(r["depth"][t]).all()
