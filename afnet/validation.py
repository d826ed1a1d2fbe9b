"""Checks of the network inputs, with errors that say what was expected."""
from __future__ import annotations

import torch

from afmap_core.errors import AfmapError, PoseError


class InputShapeError(AfmapError, ValueError):
    """Images or intrinsics whose shape, size or values do not fit the model."""


def check_images(images: torch.Tensor, size_multiple: int, num_views: int | None) -> None:
    """images must be (B, N, 3, H, W) float, finite, H and W multiples of ``size_multiple``."""
    if not isinstance(images, torch.Tensor):
        raise InputShapeError(f"images must be a torch.Tensor (B, N, 3, H, W), got {type(images).__name__}")
    if images.dim() != 5 or images.shape[2] != 3:
        raise InputShapeError(f"images must be (B, N, 3, H, W) normalised RGB, got shape {tuple(images.shape)}")
    B, N, _, H, W = images.shape
    if N < 2:
        raise InputShapeError(f"images needs a reference and at least one source view (N >= 2), got N = {N}")
    if num_views is not None and N != num_views:
        raise InputShapeError(f"images has N = {N} views but the model's fusion module was built for "
                              f"num_views = {num_views}")
    if H % size_multiple or W % size_multiple:
        def nearest(v):
            return max(size_multiple, round(v / size_multiple) * size_multiple)
        raise InputShapeError(
            f"image size {H}x{W} (HxW) is not a multiple of {size_multiple} in both dims, as the network's "
            f"1/{size_multiple} stride needs; crop or resize to e.g. {nearest(H)}x{nearest(W)}")
    if not images.is_floating_point():
        raise InputShapeError(f"images must be float (normalised, see afnet.normalize_image), got {images.dtype}")
    if not torch.isfinite(images).all():
        raise InputShapeError("images contain NaN or infinite values")


def check_intrinsics(K: torch.Tensor, batch: int) -> None:
    """K must be (B, 4, 4) (or (B, 3, 3)) finite with positive focal lengths."""
    if not isinstance(K, torch.Tensor) or K.dim() != 3 or K.shape[1:] not in ((4, 4), (3, 3)):
        shape = tuple(K.shape) if isinstance(K, torch.Tensor) else type(K).__name__
        raise InputShapeError(f"K must be (B, 4, 4) intrinsics at input resolution, got {shape}")
    if K.shape[0] != batch:
        raise InputShapeError(f"K has batch {K.shape[0]} but images have batch {batch}")
    if not torch.isfinite(K).all():
        raise InputShapeError("K contains NaN or infinite values")
    fx, fy = K[:, 0, 0], K[:, 1, 1]
    if (fx <= 0).any() or (fy <= 0).any():
        raise InputShapeError(f"K focal lengths must be > 0, got fx={fx.tolist()}, fy={fy.tolist()}")


def check_extrinsics(extrinsics: torch.Tensor, batch: int, views: int) -> None:
    """extrinsics must be (B, N, 4, 4) finite, invertible rigid transforms matching the images."""
    if not isinstance(extrinsics, torch.Tensor) or extrinsics.dim() != 4 or extrinsics.shape[2:] != (4, 4):
        shape = tuple(extrinsics.shape) if isinstance(extrinsics, torch.Tensor) else type(extrinsics).__name__
        raise PoseError(f"extrinsics must be (B, N, 4, 4) world-to-camera matrices, got {shape}")
    if tuple(extrinsics.shape[:2]) != (batch, views):
        raise PoseError(f"extrinsics have (B, N) = {tuple(extrinsics.shape[:2])} but images have "
                        f"(B, N) = {(batch, views)}: one pose per image is needed")
    E = extrinsics.double()
    finite = torch.isfinite(E).flatten(2).all(-1)
    if not finite.all():
        b, n = (~finite).nonzero()[0].tolist()
        raise PoseError(f"extrinsics[{b}, {n}] contains NaN or infinite values")
    bottom = E[..., 3, :] - torch.tensor([0.0, 0.0, 0.0, 1.0], dtype=E.dtype, device=E.device)
    det = torch.linalg.det(E[..., :3, :3])
    bad = (bottom.abs().amax(-1) > 1e-6) | (det.abs() < 1e-6)
    if bad.any():
        b, n = bad.nonzero()[0].tolist()
        raise PoseError(f"extrinsics[{b}, {n}] is singular or not a rigid 4x4 transform "
                        f"(det of rotation part {det[b, n].item():.3g}, bottom row {E[b, n, 3].tolist()})")
