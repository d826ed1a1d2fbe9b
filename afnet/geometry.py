"""Camera geometry shared by the cost volume, the fusion warps and pose noise.

Conventions (see DESIGN.md): extrinsics E are world-to-camera (E = inv(T_w_cam));
the transform taking reference-camera points into source-camera points is
T_src_ref = E_src @ inv(E_ref) (the release's T_ref2src).
"""
from __future__ import annotations

import torch
import torch.nn.functional as F


def relative_poses(extrinsics: torch.Tensor) -> torch.Tensor:
    """extrinsics (B, N, 4, 4) world-to-camera, reference first -> T_src_ref (B, N-1, 4, 4) float64."""
    E = extrinsics.double()
    return E[:, 1:] @ torch.linalg.inv(E[:, :1])


def scale_intrinsics(K: torch.Tensor, factor: int) -> torch.Tensor:
    """K (B, 4, 4) or (B, 3, 3) at input resolution -> (B, 3, 3) float64 at 1/factor resolution.

    The first two rows are divided by ``factor``, as the release builds its K pool.
    """
    K = K[:, :3, :3].double().clone()
    K[:, :2] /= factor
    return K


def backproject_warp_grid(depth: torch.Tensor, K: torch.Tensor, T_src_ref: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Where each reference pixel lands in a source image, given its depth.

    depth (B, 1, H, W) metres in the reference camera, K (B, 3, 3) at (H, W),
    T_src_ref (B, 4, 4). Returns grid (B, H, W, 2) normalised for grid_sample
    with align_corners=True (pixel centres at integer coordinates, as the cost
    volume) and valid (B, 1, H, W) bool: in front of the source camera and
    inside its image.
    """
    B, _, H, W = depth.shape
    dev = depth.device
    y, x = torch.meshgrid(torch.arange(H, device=dev, dtype=torch.float32),
                          torch.arange(W, device=dev, dtype=torch.float32), indexing="ij")
    pix = torch.stack((x.reshape(-1), y.reshape(-1), torch.ones(H * W, device=dev)))  # (3, HW)
    K = K.float()
    T = T_src_ref.float()
    # Fold K R K^-1 and K t: per pixel only a 3x3 product and an add.
    KRKi = K @ T[:, :3, :3] @ torch.linalg.inv(K)
    Kt = K @ T[:, :3, 3:4]
    proj = (KRKi @ pix) * depth.reshape(B, 1, H * W) + Kt  # (B, 3, HW)
    z = proj[:, 2]
    u = proj[:, 0] / z.clamp(min=1e-6)
    v = proj[:, 1] / z.clamp(min=1e-6)
    valid = (z > 1e-6) & (u >= 0) & (u <= W - 1) & (v >= 0) & (v <= H - 1)
    grid = torch.stack((u / ((W - 1) / 2.0) - 1, v / ((H - 1) / 2.0) - 1), dim=-1)
    return grid.view(B, H, W, 2), valid.view(B, 1, H, W)


def warp_images(sources: torch.Tensor, depth: torch.Tensor, K: torch.Tensor,
                T_src_ref: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Warp source images into the reference view with the reference depth.

    sources (B, S, C, H, W), depth (B, 1, H, W) metres, K (B, 3, 3) at (H, W),
    T_src_ref (B, S, 4, 4). Returns warped (B, S, C, H, W) (zeros where invalid)
    and valid (B, S, 1, H, W) bool.
    """
    warped, valid = [], []
    for s in range(sources.shape[1]):
        grid, ok = backproject_warp_grid(depth, K, T_src_ref[:, s])
        img = F.grid_sample(sources[:, s], grid, mode="bilinear", padding_mode="zeros", align_corners=True)
        warped.append(img * ok)
        valid.append(ok)
    return torch.stack(warped, 1), torch.stack(valid, 1)
