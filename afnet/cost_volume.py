"""Plane-sweep variance cost volume of the multi-view branch.

Tensor contract (B batch, S sources, C feature channels, D depth planes,
h x w the feature resolution, H/4 x W/4 of the input, or H/2 x W/2 with matching_scale 2):

    CostVolume.forward(
        ref       (B, C, h, w)        reference matching feature
        sources   (B, S, C, h, w)     source matching features
        T_src_ref (B, S, 4, 4)        reference-camera -> source-camera transforms
                                      (T_ref->src = E_src @ inv(E_ref), E world-to-camera)
        K         (B, 3, 3)           intrinsics at the feature resolution (h, w)
    ) -> cost     (B, D, h, w)        one matching cost per depth plane

Steps, with the released code's semantics: every reference pixel is
back-projected at each of D log-spaced depths (``log_depth_bins``; or, with the
model's depth_planes "inverse", depths uniform in 1/d, ``inverse_depth_bins``), moved into
each source camera and projected (computed as A d + b with A = K R inv(K) x and
b = K t, the same product the release evaluates in another order); source
features are sampled there (bilinear, align_corners=True, zeros outside, and any
sample whose normalised coordinate leaves [-1, 1] is forced to zero rather than
blended with the border). The reference and warped features give a per-channel
variance over the N = S + 1 views, (B, C, D, h, w), which two 3D convolutions
(no activation between them) reduce to one channel. Points behind a source
camera are not masked, as in the release. With the model's `visibility: masked` the
variance is taken over the reference and only the sources whose view holds the point
(`masked_variance`): under forward motion the road just ahead and the image's borders
leave the next frame's view, and the release's zeros there make near planes look bad.

Unlike the release, the volume is built in chunks of depth planes in
channels-last memory (no repeated copies of the reference volume, and the
warped planes stay in cache while their variance is taken): same values, about 1.5x
less time on CPU.
"""
from __future__ import annotations

import math

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn


def log_depth_bins(min_depth: float, max_depth: float, num: int) -> torch.Tensor:
    """(num,) float32 depths uniformly spaced in log space over [min_depth, max_depth]."""
    logs = np.linspace(math.log(min_depth), math.log(max_depth), num)
    return torch.from_numpy(np.exp(logs)).float()


def inverse_depth_bins(min_depth: float, max_depth: float, num: int) -> torch.Tensor:
    """(num,) float32 depths uniformly spaced in inverse depth over [min_depth, max_depth]
    (ascending): the parallax of a given baseline changes by the same number of pixels
    from one plane to the next."""
    inv = np.linspace(1.0 / min_depth, 1.0 / max_depth, num)
    return torch.from_numpy(1.0 / inv).float()


def plane_depths(min_depth: float, max_depth: float, num: int, spacing: str = "log") -> torch.Tensor:
    """(num,) ascending float32 depths of the cost volume's planes: "log" or "inverse" spacing."""
    if spacing == "log":
        return log_depth_bins(min_depth, max_depth, num)
    if spacing == "inverse":
        return inverse_depth_bins(min_depth, max_depth, num)
    raise ValueError(f"unknown depth plane spacing {spacing!r} (expected 'log' or 'inverse')")


def source_rays(T_src_ref: torch.Tensor, K: torch.Tensor, inv_K: torch.Tensor, height: int,
                width: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-pixel terms of the plane-sweep projection into one source camera.

    T_src_ref (B, 4, 4), K and inv_K (B, 3, 3) at (height, width). Returns
    A (B, 3, hw) = K R inv(K) [x, y, 1] and b (B, 3, 1) = K t, so that a reference
    pixel at depth d projects to the homogeneous source point A d + b.
    """
    dev = K.device
    y, x = torch.meshgrid(torch.arange(height, dtype=torch.float32, device=dev),
                          torch.arange(width, dtype=torch.float32, device=dev), indexing="ij")
    pix = torch.stack((x.reshape(-1), y.reshape(-1), torch.ones(height * width, device=dev)))  # (3, hw)
    R = T_src_ref[:, :3, :3].float()
    t = T_src_ref[:, :3, 3:4].float()
    return K @ (R @ (inv_K @ pix)), K @ t


def grid_from_rays(A: torch.Tensor, b: torch.Tensor, depths: torch.Tensor, height: int,
                   width: int) -> torch.Tensor:
    """Sampling grid (B, D, height, width, 2) of the D planes ``depths`` from `source_rays` terms.

    Normalised for grid_sample with align_corners=True; coordinates outside
    [-1, 1] (or not finite) are set to 2 so that they sample zero, as the release
    does (no blending with the border).
    """
    B, D = A.shape[0], depths.shape[0]
    proj = A.unsqueeze(1) * depths.view(1, D, 1, 1) + b.unsqueeze(1)  # (B, D, 3, hw)
    u = proj[:, :, 0] / proj[:, :, 2] / ((width - 1) / 2.0) - 1
    v = proj[:, :, 1] / proj[:, :, 2] / ((height - 1) / 2.0) - 1
    u = torch.where((u > 1) | (u < -1) | ~torch.isfinite(u), 2.0, u)
    v = torch.where((v > 1) | (v < -1) | ~torch.isfinite(v), 2.0, v)
    return torch.stack((u, v), dim=-1).view(B, D, height, width, 2)


def plane_sweep_grid(T_src_ref: torch.Tensor, K: torch.Tensor, inv_K: torch.Tensor, depths: torch.Tensor,
                     height: int, width: int) -> torch.Tensor:
    """Sampling grid (B, D, height, width, 2) of reference pixels on the planes ``depths`` (D,).

    T_src_ref (B, 4, 4), K and inv_K (B, 3, 3) at (height, width); see `grid_from_rays`.
    """
    return grid_from_rays(*source_rays(T_src_ref, K, inv_K, height, width), depths, height, width)


def warp_to_planes(src: torch.Tensor, grid: torch.Tensor) -> torch.Tensor:
    """Sample src (B, C, h, w) at grid (B, D, h, w, 2) -> (B, C, D, h, w).

    A channels_last ``src`` gives a channels-last result (memory (B, D, h, w, C)).
    """
    B, D, h, w, _ = grid.shape
    out = F.grid_sample(src, grid.view(B, D * h, w, 2), mode="bilinear", padding_mode="zeros", align_corners=True)
    return out.view(B, src.shape[1], D, h, w)


def variance_volume(ref: torch.Tensor, warped: list[torch.Tensor]) -> torch.Tensor:
    """Per-element variance over the N = len(warped) + 1 views.

    ref broadcastable to each warped tensor (e.g. (B, C, 1, h, w) against
    (B, C, D, h, w)); computed as E[x^2] - E[x]^2, as the release does.
    """
    n = len(warped) + 1
    total = ref + warped[0]
    total_sq = ref.square() + warped[0].square()
    for vol in warped[1:]:
        total = total.add_(vol)
        total_sq = total_sq.addcmul_(vol, vol)
    return total_sq.div_(n).sub_(total.div_(n).square_())


def _variance_into(out: torch.Tensor, ref: torch.Tensor, ref_sq: torch.Tensor, warped: list[torch.Tensor]) -> None:
    """`variance_volume` written into ``out`` in fewer passes, as (sum x^2 - (sum x)^2 / n) / n (no autograd)."""
    n = len(warped) + 1
    total = ref + warped[0]
    torch.mul(warped[0], warped[0], out=out)
    out.add_(ref_sq)
    for vol in warped[1:]:
        total.add_(vol)
        out.addcmul_(vol, vol)
    out.addcmul_(total, total, value=-1.0 / n).div_(n)


def sources_seeing(grids: list[torch.Tensor]) -> torch.Tensor:
    """How many sources see each point: `grid_from_rays` grids (B, D, h, w, 2), one per
    source -> (B, D, h, w) float counts (a sample no source pixel holds is marked 2)."""
    return sum((g != 2.0).all(-1).float() for g in grids)


def masked_variance(ref: torch.Tensor, warped: list[torch.Tensor], seen: torch.Tensor) -> torch.Tensor:
    """Per-element variance over the reference and the sources that see the point.

    ref broadcastable to each warped tensor (channels-last (B, 1, h, w, C) against
    (B, D, h, w, C), or any layout); warped zero where a source does not see the point
    (as `grid_from_rays` samples); seen broadcastable likewise ((B, D, h, w, 1)
    channels-last): how many sources do. Where none does,
    the release's value for that case (the reference against N - 1 zeros:
    ref^2 (N - 1) / N^2, N = len(warped) + 1), so a plane no source sees does not look
    like a perfect match.
    """
    n_all = len(warped) + 1
    total = ref + warped[0]
    total_sq = ref.square() + warped[0].square()
    for vol in warped[1:]:
        total = total + vol
        total_sq = total_sq + vol.square()
    n = seen + 1.0
    var = total_sq / n - (total / n).square()
    blind = ref.square() * ((n_all - 1) / n_all ** 2)
    return torch.where(seen > 0, var, blind)


class CostVolume(nn.Module):
    """Variance cost volume over depth planes (log-spaced as the release, or uniform in
    inverse depth: `plane_depths`), reduced to (B, D, h, w).

    See the module docstring for the tensor contract.
    """

    def __init__(self, feature_channels: int, hidden_channels: int, min_depth: float, max_depth: float,
                 num_planes: int, spacing: str = "log", visibility: str = "release"):
        super().__init__()
        #: "release": every source counts in the variance, a zero where it does not see the
        #: point; "masked": only the sources that see it (`masked_variance`).
        self.visibility = visibility
        self.register_buffer("depths", plane_depths(min_depth, max_depth, num_planes, spacing), persistent=False)
        #: Depth planes warped per step: (B, 8, h, w, C) is ~27 MB at 352x1216, C = 32.
        self.chunk_planes = 8
        self.reduce = nn.Sequential(
            nn.Conv3d(feature_channels, hidden_channels, 3, padding=1, bias=False),
            nn.Conv3d(hidden_channels, 1, 3, padding=1, bias=False),
        )

    def forward(self, ref: torch.Tensor, sources: torch.Tensor, T_src_ref: torch.Tensor,
                K: torch.Tensor) -> torch.Tensor:
        B, C, h, w = ref.shape
        S, D = sources.shape[1], self.depths.shape[0]
        # The release takes inv(K) as input and re-inverts it in float32 for projecting.
        inv_K = torch.linalg.inv(K.double()).float()
        K_proj = torch.linalg.inv(inv_K)
        rays = [source_rays(T_src_ref[:, s], K_proj, inv_K, h, w) for s in range(S)]
        # Channels-last throughout: grid_sample gathers whole C-vectors, and the 3D
        # convs run fastest on (B, D, h, w, C) memory.
        srcs = [sources[:, s].contiguous(memory_format=torch.channels_last) for s in range(S)]
        ref_cl = ref.permute(0, 2, 3, 1).unsqueeze(1)  # (B, 1, h, w, C)
        in_place = not (torch.is_grad_enabled() and (ref.requires_grad or sources.requires_grad))
        ref_sq = ref_cl.square() if in_place else None
        volume = ref.new_empty(B, D, h, w, C)
        masked = self.visibility == "masked"
        for d0 in range(0, D, self.chunk_planes):
            depths = self.depths[d0:d0 + self.chunk_planes]
            grids = [grid_from_rays(*r, depths, h, w) for r in rays]
            warped = [warp_to_planes(src, g).permute(0, 2, 3, 4, 1) for src, g in zip(srcs, grids)]
            out = volume[:, d0:d0 + depths.shape[0]]
            if masked:
                seen = sources_seeing(grids).to(ref.dtype).unsqueeze(-1)
                out.copy_(masked_variance(ref_cl, warped, seen))
            elif in_place:
                _variance_into(out, ref_cl, ref_sq, warped)
            else:
                out.copy_(variance_volume(ref_cl, warped))
        # (B, C, D, h, w) view of channels-last memory.
        return self._reduce(volume.permute(0, 4, 1, 2, 3)).squeeze(1)

    def _reduce(self, volume: torch.Tensor) -> torch.Tensor:
        """self.reduce on (B, C, D, h, w), dodging PyTorch's slow native conv3d.

        PyTorch's CPU heuristic (ConvParams::use_mkldnn) sends a 5D input with
        batch 1 and C*D*h <= 20480 to a native kernel several times slower than
        oneDNN; small cost volumes hit it. Swapping h and w (and the kernels'
        last two axes) is the same convolution and passes the check when w > h.
        """
        B, _, D, h, w = volume.shape
        smallest_cin = min(conv.in_channels for conv in self.reduce)
        if B > 1 or smallest_cin * D * h > 20480 or w <= h:
            return self.reduce(volume)
        x = volume.transpose(3, 4)
        for conv in self.reduce:
            x = F.conv3d(x, conv.weight.transpose(3, 4), conv.bias, padding=conv.padding)
        return x.transpose(3, 4)
