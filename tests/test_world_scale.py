"""Scaled worlds (augment.world_scale_prob): a world agreeing with its poses whose scale only
the poses tell, and a loss that lets only the multi-view terms learn from it."""

import numpy as np
import pytest
import torch

from afnet.loss import afnet_loss
from configs.train import AugmentConfig
from pipeline.training.engine import scale_worlds


def _extrinsics(batch: int, views: int, seed: int) -> torch.Tensor:
    rng = np.random.default_rng(seed)
    E = np.tile(np.eye(4), (batch, views, 1, 1))
    for b in range(batch):
        for v in range(views):
            a = rng.normal(scale=0.05, size=3)
            K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
            R = np.eye(3) + np.sin(np.linalg.norm(a)) / np.linalg.norm(a) * K \
                + (1 - np.cos(np.linalg.norm(a))) / np.linalg.norm(a) ** 2 * K @ K
            E[b, v, :3, :3] = R
            E[b, v, :3, 3] = rng.normal(scale=2.0, size=3)
    return torch.from_numpy(E).float()


def _pixel(E: np.ndarray, X: np.ndarray) -> np.ndarray:
    x = E[:3, :3] @ X + E[:3, 3]
    return x[:2] / x[2]


def test_a_scaled_world_projects_as_before_and_its_depth_scales():
    E = _extrinsics(4, 3, seed=0)
    depth = torch.rand(4, 1, 6, 8) * 30 + 1
    true_poses = torch.tensor([True, True, False, True])
    aug = AugmentConfig(world_scale_prob=1.0, world_scale_max=0.25)
    E2, d2, scaled = scale_worlds(E, depth, true_poses, aug, np.random.default_rng(1))
    assert scaled.tolist() == [True, True, False, True]  # a perturbed sample stays as it is
    assert torch.equal(E2[2], E[2]) and torch.equal(d2[2], depth[2])
    X = np.array([1.5, -0.7, 12.0])
    for b in (0, 1, 3):
        s = float(d2[b, 0, 0, 0] / depth[b, 0, 0, 0])
        assert 1 / 1.25 - 1e-6 <= s <= 1.25 + 1e-6 and abs(s - 1) > 1e-4
        assert torch.allclose(d2[b], depth[b] * s, rtol=1e-5)
        assert torch.allclose(E2[b, :, :3, :3], E[b, :, :3, :3])  # rotations unchanged
        for v in range(3):  # the world point X is seen where s X is seen in the scaled world
            np.testing.assert_allclose(_pixel(E2[b, v].double().numpy(), s * X),
                                       _pixel(E[b, v].double().numpy(), X), atol=1e-5)
    assert torch.equal(E, _extrinsics(4, 3, seed=0))  # the input is not changed in place


def test_no_world_scale_leaves_the_batch_and_the_random_stream_alone():
    E, depth = _extrinsics(2, 3, seed=2), torch.rand(2, 1, 4, 4) + 1
    rng = np.random.default_rng(5)
    E2, d2, scaled = scale_worlds(E, depth, torch.ones(2, dtype=torch.bool), AugmentConfig(), rng)
    assert not scaled.any() and E2 is E and d2 is depth
    assert rng.random() == np.random.default_rng(5).random()


class _Result:
    """The parts of a DepthResult afnet_loss reads."""

    def __init__(self, d_single, d_multi, d_fuse):
        self.d_single, self.d_multi, self.d_fuse = d_single, d_multi, d_fuse
        self.conf_single_raw = torch.full_like(d_single, 0.5)
        self.conf_multi_raw = torch.full_like(d_single, 0.5)
        self.cost = None

    def depth(self, branch):
        return getattr(self, f"d_{branch}")


def test_image_samples_leave_scaled_worlds_out_of_the_single_fused_and_confidence_terms():
    gt = torch.full((2, 1, 4, 4), 10.0)
    # sample 0 is a scaled world: single-view and fused are far off there, multi-view right
    d_single = torch.stack([torch.full((1, 4, 4), 20.0), torch.full((1, 4, 4), 11.0)])
    d_multi = torch.stack([torch.full((1, 4, 4), 10.0), torch.full((1, 4, 4), 12.0)])
    result = _Result(d_single, d_multi, d_single.clone())
    keep = torch.tensor([False, True])
    loss = afnet_loss(result, gt, image_samples=keep)
    assert loss.depth_single.item() == pytest.approx(1.0)  # sample 1's |11 - 10| only
    assert loss.depth_fuse.item() == pytest.approx(1.0)
    assert loss.depth_multi.item() == pytest.approx(1.0)  # both samples: (0 + 2) / 2
    # confidence of single-view on sample 1 only: target 1 - 0.1 = 0.9, raw 0.5
    assert loss.conf_single.item() == pytest.approx(0.4, abs=1e-6)
    everything = afnet_loss(result, gt)
    assert everything.depth_single.item() == pytest.approx(5.5)
    assert loss.conf_multi.item() == pytest.approx(0.3, abs=1e-6)  # sample 1: |0.5 - 0.8|
    assert everything.conf_multi.item() == pytest.approx(0.4, abs=1e-6)
