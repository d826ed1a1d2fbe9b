"""Pose perturbation of the robustness benchmark."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from afmap_core.errors import ConfigError
from afnet.pose_noise import (BENCHMARK_SETTINGS, apply_setting, euler_to_rotation, noise_signs,
                              perturb_extrinsics, rotation_to_euler, scale_relative_pose)


def _extrinsics(seed=0):
    rng = np.random.default_rng(seed)
    E = np.repeat(np.eye(4)[None], 3, axis=0)
    for i in range(3):
        E[i, :3, :3] = euler_to_rotation(rng.normal(0, 0.05, 3))
        E[i, :3, 3] = rng.normal(0, 1.0, 3) + [0, 0, 10.0 * i]
    return E


def test_euler_round_trip():
    rng = np.random.default_rng(1)
    for _ in range(50):
        angles = rng.uniform(-1.2, 1.2, 3)
        R = euler_to_rotation(angles)
        assert np.allclose(rotation_to_euler(R), angles, atol=1e-10)
        assert np.allclose(R @ R.T, np.eye(3))


def test_coefficient_scales_angles_and_translation():
    E = _extrinsics()
    out = perturb_extrinsics(E, 1.05)
    assert np.allclose(out[0], E[0])  # the reference pose never moves
    for i in (1, 2):
        T = E[i] @ np.linalg.inv(E[0])
        T_new = out[i] @ np.linalg.inv(out[0])
        assert np.allclose(T_new[:3, 3], 1.05 * T[:3, 3])
        assert np.allclose(rotation_to_euler(T_new[:3, :3]), 1.05 * rotation_to_euler(T[:3, :3]))
    assert np.allclose(perturb_extrinsics(E, 1.0), E)
    assert np.allclose(scale_relative_pose(np.eye(4), 0.5), np.eye(4))


def test_signs_split_half_half_and_are_seeded():
    s = noise_signs(10, seed=7)
    assert sorted(s.tolist()) == [-1] * 5 + [1] * 5
    assert np.array_equal(s, noise_signs(10, seed=7))
    assert not all(np.array_equal(s, noise_signs(10, seed=k)) for k in range(8, 12))
    assert noise_signs(7, seed=0).sum() == 1


@pytest.mark.parametrize("setting", BENCHMARK_SETTINGS)
def test_settings(setting):
    E = _extrinsics()
    images = np.random.default_rng(0).normal(size=(3, 3, 4, 5)).astype(np.float32)
    plus_images, plus = apply_setting(images, E, setting, +1)
    _, minus = apply_setting(images, E, setting, -1)
    if setting == "ID":
        assert np.array_equal(plus_images, np.repeat(images[:1], 3, axis=0))
        assert np.allclose(plus @ np.linalg.inv(plus[0]), np.eye(4))  # identity relative poses
        return
    assert plus_images is images
    delta = float(setting)
    t = (E[1] @ np.linalg.inv(E[0]))[:3, 3]
    assert np.allclose((plus[1] @ np.linalg.inv(plus[0]))[:3, 3], (1 + delta) * t)
    assert np.allclose((minus[1] @ np.linalg.inv(minus[0]))[:3, 3], (1 - delta) * t)


def test_torch_batches_and_bad_names():
    E = torch.from_numpy(_extrinsics()).float()[None].repeat(2, 1, 1, 1)
    out = perturb_extrinsics(E, 0.99)
    assert isinstance(out, torch.Tensor) and out.dtype == torch.float32 and out.shape == (2, 3, 4, 4)
    images, E_id = apply_setting(torch.randn(3, 3, 4, 5), E[0], "ID", 1)
    assert torch.equal(images[2], images[0]) and torch.equal(E_id[1], E[0, 0])
    with pytest.raises(ConfigError, match="0.1"):
        apply_setting(images, E[0], "0.1", 1)
