"""`afmap train` on a KITTI split: the released recipe's config, and a few steps on the CPU.

The data root is tests/split_layout.py's (two drives on two days cut from the real raw
excerpt, annotated PNGs made from its LiDAR, a split in the released format); poses are
kiss-icp's on each drive, written once as file:DIR (the excerpt has no OXTS). The training
split is seven of its frames (four for the training run, all of them in every batch), the
validation split the eighth; a tiny random network at 128x64.
"""
from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
import torch

from afmap_core import kitti_io
from afmap_core.errors import DataError
from afmap_core.geometry import lidar_depth, resize_image, scale_intrinsics
from afmap_core.kitti_splits import annotated_depth_path
from configs.loading import load
from configs.train import TrainConfig
from tests.conftest import TINY_MODEL
from tests.split_layout import drive_dir, write_layout

REPO = Path(__file__).resolve().parents[1]
MODEL = {**TINY_MODEL, "width": 128}
SIZE = (MODEL["width"], MODEL["height"])
TRAIN_LINES = ["2011_09_26 0000 train 4", "2011_09_29 0001 val 31", "2011_09_26 0000 train 0",
               "2011_09_26 0000 train 9", "2011_09_26 0000 train 5", "2011_09_26 0000 train 11",
               "2011_09_29 0001 val 40"]
VAL_LINES = ["2011_09_29 0001 val 35"]
#: The training run's split: four frames of both days, the whole of it in every batch.
RUN_LINES = TRAIN_LINES[:2] + TRAIN_LINES[3:5]
STEPS, STOP_AFTER, VAL_EVERY = 8, 4, 2

#: The excerpt has no OXTS and no timestamps, said once per drive; expected here.
pytestmark = pytest.mark.filterwarnings("ignore::afmap_core.kitti_raw.MissingDataWarning")


@pytest.fixture(scope="module")
def layout(tmp_path_factory) -> Path:
    """The split layout, its train/val split files and kiss-icp poses in poses/<drive>.txt."""
    from afmap_core.kitti_raw import KittiRawDrive
    from slam_adapters import get_pose_source

    root = write_layout(tmp_path_factory.mktemp("kitti"))
    (root / "train.txt").write_text("\n".join(TRAIN_LINES) + "\n")
    (root / "val.txt").write_text("\n".join(VAL_LINES) + "\n")
    (root / "run.txt").write_text("\n".join(RUN_LINES) + "\n")
    for date, num in (("2011_09_26", "0000"), ("2011_09_29", "0001")):
        drive = KittiRawDrive(drive_dir(root, date, num))
        traj = get_pose_source("kiss-icp").estimate(drive, progress=False)
        traj.write_kitti(root / "poses" / f"{drive.name}.txt")
    return root


def _cfg(layout: Path, out: Path, lines: int = len(TRAIN_LINES), **split) -> TrainConfig:
    return TrainConfig.model_validate({
        "model": MODEL,
        "data": {"synthetic": None, "split": {
            "file": str(layout / "train.txt"), "data_root": str(layout), "gt": "annotated",
            "poses": f"file:{layout / 'poses'}", "val_file": str(layout / "val.txt"), **split}},
        # The whole training split in every batch, and no augmentation: the same batch at
        # every step, so a few steps show the loss falling.
        "optim": {"batch_size": lines, "steps": STEPS, "max_lr": 1e-3, "pct_start": 0.2},
        "augment": {"pose_noise_prob": 0.0, "identity_prob": 0.0, "photometric": 0.0},
        "val_every": VAL_EVERY, "checkpoint_every": VAL_EVERY, "out_dir": str(out),
        "threads": 1,
        "device": "cpu"})


def test_the_released_recipe_config():
    cfg = load(TrainConfig, REPO / "configs" / "train_kitti_eigen.yaml")
    m = cfg.model_config_resolved()
    assert (m.backbone, m.width, m.height, m.num_depth_bins) == ("convnext_tiny", 1216, 352, 96)
    assert (m.min_depth, m.max_depth, m.num_anchors, m.num_views) == (1.0, 60.0, 512, 3)
    o = cfg.optim
    assert (o.max_lr, o.batch_size, o.anneal_strategy, o.cycle_momentum) == (1e-4, 3, "linear",
                                                                             False)
    # 50 epochs of the 22,285 training frames at a batch of 3, one process.
    assert o.steps == 50 * -(-22285 // 3)
    s = cfg.data.split
    assert cfg.data.synthetic is None and (s.gt, s.poses) == ("annotated", "gt")
    assert s.file.endswith("kitti_eigen_train.txt") and s.val_file.endswith("kitti_eigen_val.txt")


def test_split_windows_are_its_frames_with_their_drive_neighbours(layout, tmp_path):
    from pipeline.training.training_data import prepare_training_data

    data = prepare_training_data(_cfg(layout, tmp_path / "run"))
    train = data.train
    assert [s.name for s in train.sequences] == ["2011_09_26_drive_0000_sync",
                                                 "2011_09_29_drive_0001_sync"]
    refs = sorted((train.sequences[s].name[-9:-5], t) for s, t in train.index)
    assert refs == sorted([("0000", t) for t in (0, 4, 5, 9, 11)] + [("0001", 1), ("0001", 10)])
    assert len(data.val) == 1 and data.val[0].references == frozenset({5})
    from afmap_core.kitti_raw import KittiRawDrive

    seq = train.sequences[0]
    drive = KittiRawDrive(drive_dir(layout, "2011_09_26", "0000"))
    poses = kitti_io.read_poses(layout / "poses" / "2011_09_26_drive_0000_sync.txt")
    # Camera 2's poses: the pose file's T_w_cam0 through the day's rig calibration.
    np.testing.assert_array_equal(seq.T_w_cam, drive.calib.T_w_cam(poses, 2))
    for t, sources in ((4, [3, 5]), (0, [1, 2]), (11, [9, 10])):
        sample = train[train.index.index((0, t))]
        # The sources are the drive's neighbours, the images the drive's, resized.
        np.testing.assert_allclose(sample["extrinsics"].numpy(),
                                   np.linalg.inv(seq.T_w_cam[[t] + sources]), atol=1e-6)
        for view, j in enumerate([t] + sources):
            image = resize_image(drive.image(j, 2), drive.calib.K(2), SIZE)[0]
            np.testing.assert_array_equal(sample["images"][view].permute(1, 2, 0).numpy(), image)
        # The target is the annotated PNG moved to the training size: every depth one of the
        # PNG's. The fixture's PNGs are the LiDAR projected at the image's size, so it is
        # what projecting the LiDAR at the training size gives, up to a pixel's rounding and
        # the PNG's 1/256 m (measured: 98 % of the pixels in common, 97 % of them within 1 %,
        # median 1.3e-4).
        png = kitti_io.read_depth_png(annotated_depth_path(layout, "train",
                                                           "2011_09_26_drive_0000_sync", t))
        depth = sample["depth"][0].numpy()
        assert depth.shape == SIZE[::-1]
        assert np.isin(depth[depth > 0], png[png > 0]).all()
        lidar = lidar_depth(drive.scan(t), drive.calib.T_cam_velo(2), seq.K, SIZE)
        both = (depth > 0) & (lidar > 0)
        assert both.sum() > 0.95 * max((depth > 0).sum(), (lidar > 0).sum())
        assert (np.abs(depth[both] / lidar[both] - 1) < 0.01).mean() > 0.95
    # A frame outside the split has no target and is no reference, only a source.
    assert not seq.has_depth(3) and (seq.depth[3] == 0).all()
    W, H = drive.image_size(2)  # K at the training size, from the day's calibration
    np.testing.assert_allclose(seq.K, scale_intrinsics(drive.calib.K(2), SIZE[0] / W, SIZE[1] / H))


def test_a_missing_split_frame_is_an_error_before_training(layout, tmp_path):
    from pipeline.training.training_data import prepare_training_data

    bad = tmp_path / "bad.txt"
    bad.write_text("2011_09_26 0000 train 4\n2011_09_26 0000 train 6\n")  # no annotated PNG
    with pytest.raises(DataError, match=re.escape(f"{bad}:2: ") + ".*annotated depth of frame "
                       "0000000006"):
        prepare_training_data(_cfg(layout, tmp_path / "run", file=str(bad)))


@pytest.mark.slow  # 8 steps of a tiny network at 128x64 (the module: 15 s of CPU time)
def test_training_from_a_split_resumes_and_the_loss_falls(layout, tmp_path):
    from pipeline.training.trainer import Trainer

    cfg = _cfg(layout, tmp_path / "run", len(RUN_LINES), file=str(layout / "run.txt"))
    part = Trainer(cfg, progress=False, stop_after=STOP_AFTER).run()
    assert not part["finished"] and part["steps_this_run"] == STOP_AFTER
    rest = Trainer(cfg, progress=False).run()
    assert rest["finished"] and rest["resumed_from_step"] == STOP_AFTER
    assert rest["steps_this_run"] == STEPS - STOP_AFTER
    state = torch.load(tmp_path / "run" / "last.pt", weights_only=True)
    # The loss of the step of each validation (the batch's, not a running mean).
    losses = [row["loss_total"] for row in state["history"]]
    assert [row["step"] for row in state["history"]] == list(range(VAL_EVERY, STEPS + 1,
                                                                   VAL_EVERY))
    # The same batch at every step: the loss after the resume below the loss before it.
    assert max(losses[STOP_AFTER // VAL_EVERY:]) < min(losses[:STOP_AFTER // VAL_EVERY]), losses
    # Validation scored the validation split's frame each step.
    assert rest["validation"]["fuse"]["frames"] == 1
    assert (tmp_path / "run" / "model.pt").is_file()
