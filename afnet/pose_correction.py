"""AFNet-Pose: the supplementary's pose correction module.

A PoseNet decoder (Kendall et al., ICCV 2015) on the coarsest backbone features F_{i,4}
of the reference and each source predicts the relative pose T_src_ref as Euler angles and
a translation. Each source image is warped into the reference with the single-view depth
d_s (which does not depend on the poses: the model's exchange must be `into_multi`) under
the predicted and under the input pose; the pose whose warp has the higher SSIM with the
reference (over the pixels both warps see) is the one the cost volume and the fusion take,
per source and per sample. `PoseChoice` says which was taken and both scores.

Training: an L1 loss on the Euler angles and translation against the true relative pose
(`pose_loss`), on every sample (the pose-noise samples are what it learns to correct; an
ID sample's true relative pose is the identity). The last layer starts at zero, so an
untrained module predicts the identity, which loses the SSIM comparison to any sensible
input pose: until it is trained the input pose is taken.

Tensors: features (B, C, h, w) reference, (B, S, C, h, w) sources; images01 (B, N, 3, H, W)
in [0, 1], reference first; d_single (B, 1, H, W) metres; K (B, 4, 4) at (H, W);
T_src_ref (B, S, 4, 4) float64.
"""
from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn as nn
import torch.nn.functional as F

from .geometry import warp_images
from .photometric import ssim

#: The decoder's raw Euler output times this is radians (Monodepth2's pose decoder scale:
#: neighbouring frames turn by hundredths of a radian).
ANGLE_SCALE = 0.01


def euler_to_matrix(angles: torch.Tensor) -> torch.Tensor:
    """(..., 3) (rx, ry, rz) radians -> (..., 3, 3) rotations Rz @ Ry @ Rx (afnet.pose_noise's
    convention)."""
    rx, ry, rz = angles.unbind(-1)
    one, zero = torch.ones_like(rx), torch.zeros_like(rx)
    cx, sx, cy, sy, cz, sz = rx.cos(), rx.sin(), ry.cos(), ry.sin(), rz.cos(), rz.sin()
    Rx = torch.stack([one, zero, zero, zero, cx, -sx, zero, sx, cx], -1).unflatten(-1, (3, 3))
    Ry = torch.stack([cy, zero, sy, zero, one, zero, -sy, zero, cy], -1).unflatten(-1, (3, 3))
    Rz = torch.stack([cz, -sz, zero, sz, cz, zero, zero, zero, one], -1).unflatten(-1, (3, 3))
    return Rz @ Ry @ Rx


def matrix_to_euler(R: torch.Tensor) -> torch.Tensor:
    """(..., 3, 3) rotations -> (..., 3) (rx, ry, rz) with R = Rz @ Ry @ Rx (away from gimbal
    lock, which relative poses of neighbouring frames never come near)."""
    ry = torch.asin((-R[..., 2, 0]).clamp(-1.0, 1.0))
    rx = torch.atan2(R[..., 2, 1], R[..., 2, 2])
    rz = torch.atan2(R[..., 1, 0], R[..., 0, 0])
    return torch.stack([rx, ry, rz], -1)


@dataclass
class PoseChoice:
    """Which pose each source took: predicted (B, S) bool (True: the module's), the SSIM
    scores of the warps under the input and the predicted pose (B, S), and the prediction
    itself as Euler angles (B, S, 3) and translation (B, S, 3), what `pose_loss` trains."""

    predicted: torch.Tensor
    ssim_input: torch.Tensor
    ssim_predicted: torch.Tensor
    euler: torch.Tensor
    translation: torch.Tensor

    def frame(self, b: int = 0) -> "PoseChoice":
        """Sample b as numpy arrays: predicted, ssim_input, ssim_predicted (S,), euler and
        translation (S, 3), what one frame of a run keeps."""
        def np_(x):
            return x[b].detach().float().cpu().numpy() if x.dtype != torch.bool \
                else x[b].detach().cpu().numpy()
        return PoseChoice(np_(self.predicted), np_(self.ssim_input), np_(self.ssim_predicted),
                          np_(self.euler), np_(self.translation))

    def summary(self) -> dict:
        """One frame's choice as metrics.json keeps it: per source, whether the module's
        pose was taken and both SSIM scores."""
        return {"predicted": [bool(v) for v in self.predicted],
                "ssim_input": [float(v) for v in self.ssim_input],
                "ssim_predicted": [float(v) for v in self.ssim_predicted]}


class PoseCorrection(nn.Module):
    def __init__(self, channels: int, hidden: int = 128):
        super().__init__()
        self.squeeze = nn.Conv2d(2 * channels, hidden, 1)
        self.convs = nn.Sequential(
            nn.Conv2d(hidden, hidden, 3, padding=1), nn.ReLU(inplace=True),
            nn.Conv2d(hidden, hidden, 3, padding=1), nn.ReLU(inplace=True))
        self.out = nn.Conv2d(hidden, 6, 1)
        nn.init.zeros_(self.out.weight)
        nn.init.zeros_(self.out.bias)

    def predict(self, f_ref: torch.Tensor, f_src: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """-> (T_src_ref (B, S, 4, 4) float64, euler (B, S, 3), translation (B, S, 3))."""
        B, S = f_src.shape[:2]
        x = torch.cat([f_ref[:, None].expand_as(f_src), f_src], 2).flatten(0, 1)
        out = self.out(self.convs(F.relu(self.squeeze(x)))).mean(dim=(2, 3)).view(B, S, 6)
        euler, t = ANGLE_SCALE * out[..., :3], out[..., 3:]
        T = torch.eye(4, dtype=torch.float64, device=out.device).repeat(B, S, 1, 1)
        T[..., :3, :3] = euler_to_matrix(euler.double())
        T[..., :3, 3] = t.double()
        return T, euler, t

    @staticmethod
    def score(images01: torch.Tensor, d_single: torch.Tensor, K: torch.Tensor,
              T_src_ref: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Per source: (SSIM map (B, S, 1, H, W) of the warp against the reference, where
        the warp lands inside the source (B, S, 1, H, W))."""
        warped, valid = warp_images(images01[:, 1:], d_single, K[:, :3, :3], T_src_ref)
        ref = images01[:, 0]
        maps = torch.stack([ssim(ref, warped[:, s]).mean(1, keepdim=True)
                            for s in range(warped.shape[1])], 1)
        return maps, valid

    def forward(self, f_ref, f_src, images01, d_single, K, T_input) -> tuple[torch.Tensor, PoseChoice]:
        """-> (the chosen T_src_ref (B, S, 4, 4), PoseChoice)."""
        T_pred, euler, t = self.predict(f_ref, f_src)
        with torch.no_grad():
            d = d_single.detach()
            s_in, v_in = self.score(images01, d, K, T_input)
            s_pr, v_pr = self.score(images01, d, K, T_pred.detach())
            both = (v_in & v_pr).float()
            n = both.sum(dim=(2, 3, 4)).clamp(min=1.0)
            score_in = (s_in * both).sum(dim=(2, 3, 4)) / n
            score_pr = (s_pr * both).sum(dim=(2, 3, 4)) / n
            take = score_pr > score_in
        chosen = torch.where(take[..., None, None], T_pred.detach(), T_input)
        return chosen, PoseChoice(take, score_in, score_pr, euler, t)


def pose_loss(choice: PoseChoice, T_true: torch.Tensor) -> torch.Tensor:
    """L1 of the predicted Euler angles and translation against the true relative poses
    T_true (B, S, 4, 4) -> scalar (the supplementary's pose constraint)."""
    e_true = matrix_to_euler(T_true[..., :3, :3].float())
    t_true = T_true[..., :3, 3].float()
    return (choice.euler - e_true).abs().mean() + (choice.translation - t_true).abs().mean()
