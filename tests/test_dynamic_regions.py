"""The supplementary's dynamic-region recipe finds the car that moved, not the one parked."""
from __future__ import annotations

import numpy as np
import pytest

from afmap_core.kitti import KittiSequence


def test_moving_car_is_dynamic_and_static_scene_is_not(tmp_path):
    from configs.synth import SynthConfig
    from pipeline.data.synth import generate_sequence
    from pipeline.mapping.dynamic_regions import dynamic_region_mask

    seq = generate_sequence(SynthConfig(seed=5, frames=12, width=416, height=128, lidar=False,
                                        cameras=(2,), moving_cars=12), tmp_path, "00",
                            progress=False)
    T_w = seq.gt_poses @ np.linalg.inv(seq.calib.T_cam_cam0(2))
    K = seq.calib.K(2)
    found = 0
    for t in range(1, len(seq) - 1):
        true_dyn = seq.dynamic_mask(t, 2)
        if true_dyn.sum() < 50:
            continue
        depth = seq.dense_depth(t, 2)
        T = [np.linalg.inv(T_w[s]) @ T_w[t] for s in (t - 1, t + 1)]
        imgs = [seq.image(s, 2) for s in (t - 1, t + 1)]
        # Instances: every pixel treated as "may move": the recipe must pick the movers.
        everything = depth > 0
        mask = dynamic_region_mask(seq.image(t, 2), imgs, T, K, depth, everything)
        static = everything & ~true_dyn
        # Static pixels warp onto themselves: few fall below SSIM 0.7.
        assert mask[static].mean() < 0.15
        if mask[true_dyn].mean() > 3 * max(mask[static].mean(), 0.01):
            found += 1
    assert found >= 1


@pytest.mark.slow
def test_mapping_run_uses_instance_masks_on_sequences_without_true_masks(tmp_path):
    import json

    import torch

    from afmap_core import kitti_io
    from afnet.checkpoint import save_checkpoint
    from afnet.model import AFNet
    from configs.model import ModelConfig
    from configs.run import RunConfig
    from configs.synth import SynthConfig
    from pipeline.data.synth import generate_sequence
    from pipeline.mapping.mapping_run import MappingRun
    from tests.conftest import TINY_MODEL

    seq = generate_sequence(SynthConfig(seed=6, frames=5, width=416, height=128, lidar=False,
                                        cameras=(2,), dynamic_masks=False), tmp_path / "d",
                            "00", progress=False)
    assert not seq.has_dynamic_masks(2)
    for t in range(len(seq)):  # "instances": the lower half of every image
        m = np.zeros((128, 416), bool)
        m[64:] = True
        kitti_io.write_mask_png(seq.path / "instances_2" / f"{t:06d}.png", m)
    torch.manual_seed(0)
    save_checkpoint(AFNet(ModelConfig.model_validate(TINY_MODEL)), tmp_path / "m.pt")
    cfg = RunConfig.model_validate({"depth": {"checkpoint": str(tmp_path / "m.pt")},
                                    "evaluation": {"instance_masks": "instances_2"},
                                    "record": {"enabled": False}})
    MappingRun(cfg, KittiSequence(seq.path), tmp_path / "run", progress=False).run()
    metrics = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert "depth_dynamic" in metrics
    dyn = metrics["depth_dynamic"]["fuse"]
    # An untrained network's depth disagrees with the images: some instance pixels
    # are flagged and scored, and frames without any are counted, not averaged in.
    assert dyn["frames"] + dyn["frames_without_gt"] == 5
