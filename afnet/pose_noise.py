"""Pose perturbation of the paper's robustness benchmark (Table "Robust1").

Each relative pose T_src_ref of a sample is converted to Euler angles and a
translation; both are multiplied by a coefficient c and converted back. For a
noise level delta, half the samples get c = 1 + delta and the other half
c = 1 - delta (which half is drawn with an explicit seed). Levels: 0, 0.01,
0.025, 0.05, plus "ID": the relative poses set to identity and the source
images replaced by the reference image.

Euler convention: R = Rz(rz) @ Ry(ry) @ Rx(rx) (roll about x, then pitch about
y, then yaw about z, in the fixed frame); the paper does not name one, and for
the small rotations between neighbouring frames all conventions give nearly the
same perturbation. Poses are world-to-camera extrinsics E (N, 4, 4), reference
first; a perturbed source gets E'_i = T'_src_ref @ E_ref so that the reference
pose itself never changes.
"""
from __future__ import annotations

import numpy as np
import torch

from afmap_core.errors import ConfigError

#: The benchmark's settings, in the paper's column order.
BENCHMARK_SETTINGS: tuple[str, ...] = ("0", "0.01", "0.025", "0.05", "ID")


def setting_delta(setting: str) -> float | None:
    """Noise level of a setting name ("0", "0.01", "0.025", "0.05" -> float; "ID" -> None)."""
    if setting == "ID":
        return None
    if setting not in BENCHMARK_SETTINGS:
        raise ConfigError(f"unknown pose-noise setting {setting!r}; expected one of {BENCHMARK_SETTINGS}")
    return float(setting)


def rotation_to_euler(R: np.ndarray) -> np.ndarray:
    """(3, 3) rotation -> (rx, ry, rz) radians with R = Rz @ Ry @ Rx."""
    sy = -R[2, 0]
    ry = np.arcsin(np.clip(sy, -1.0, 1.0))
    if abs(sy) < 1 - 1e-9:
        rx = np.arctan2(R[2, 1], R[2, 2])
        rz = np.arctan2(R[1, 0], R[0, 0])
    else:  # gimbal lock: only rx - rz (or rx + rz) is defined; put it all in rx
        rx = np.arctan2(-R[1, 2], R[1, 1])
        rz = 0.0
    return np.array([rx, ry, rz])


def euler_to_rotation(angles: np.ndarray) -> np.ndarray:
    """(rx, ry, rz) radians -> (3, 3) rotation Rz @ Ry @ Rx."""
    rx, ry, rz = angles
    cx, sx, cy, sy, cz, sz = np.cos(rx), np.sin(rx), np.cos(ry), np.sin(ry), np.cos(rz), np.sin(rz)
    Rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    Ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    Rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return Rz @ Ry @ Rx


def scale_relative_pose(T: np.ndarray, coefficient: float) -> np.ndarray:
    """(4, 4) rigid transform -> same with Euler angles and translation times ``coefficient``."""
    out = np.eye(4)
    out[:3, :3] = euler_to_rotation(rotation_to_euler(T[:3, :3]) * coefficient)
    out[:3, 3] = T[:3, 3] * coefficient
    return out


def noise_signs(num_samples: int, seed: int) -> np.ndarray:
    """(num_samples,) int of +1 / -1, half each (one more +1 if odd), in a seeded random order."""
    signs = np.where(np.arange(num_samples) < (num_samples + 1) // 2, 1, -1)
    return np.random.default_rng(seed).permutation(signs)


def perturb_extrinsics(extrinsics, coefficient: float):
    """Scale every source's relative pose by ``coefficient``.

    extrinsics (N, 4, 4) or (B, N, 4, 4) world-to-camera, reference first, numpy
    or torch; returns the same type, dtype and shape with the reference poses unchanged.
    """
    is_torch = isinstance(extrinsics, torch.Tensor)
    E = extrinsics.detach().cpu().double().numpy() if is_torch else np.asarray(extrinsics, dtype=np.float64)
    batched = E.ndim == 4
    E = E if batched else E[None]
    out = E.copy()
    for b in range(E.shape[0]):
        ref_inv = np.linalg.inv(E[b, 0])
        for i in range(1, E.shape[1]):
            out[b, i] = scale_relative_pose(E[b, i] @ ref_inv, coefficient) @ E[b, 0]
    out = out if batched else out[0]
    if is_torch:
        return torch.from_numpy(out).to(dtype=extrinsics.dtype, device=extrinsics.device)
    return out.astype(np.asarray(extrinsics).dtype, copy=False)


def apply_setting(images, extrinsics, setting: str, sign: int):
    """One benchmark sample under ``setting`` with its half's ``sign`` (+1 or -1).

    images (N, C, H, W) and extrinsics (N, 4, 4), reference first (numpy or torch).
    Returns (images, extrinsics) perturbed: coefficient 1 + sign * delta, or for
    "ID" every source image replaced by the reference and every pose by the
    reference's (identity relative pose).
    """
    if sign not in (1, -1):
        raise ConfigError(f"sign must be +1 or -1, got {sign}")
    delta = setting_delta(setting)
    if delta is None:
        if isinstance(images, torch.Tensor):
            return images[:1].expand_as(images).clone(), extrinsics[:1].expand_as(extrinsics).clone()
        return (np.repeat(np.asarray(images)[:1], len(images), axis=0),
                np.repeat(np.asarray(extrinsics)[:1], len(extrinsics), axis=0))
    if delta == 0:
        return images, extrinsics
    return images, perturb_extrinsics(extrinsics, 1.0 + sign * delta)
