"""The AFNet network: single-view and multi-view depth with adaptive fusion.

Data flow of `AFNet.forward` (B samples, N views with the reference first,
H x W input, h x w = H/4 x W/4):

    images (B, N, 3, H, W) --backbone--> pyramid (B N, C_l, H/2^(l+1), W/2^(l+1)), l = 1..4
                           --MatchingFeatures--> matching (B N, 32, h_m, w_m)     [per frame]
    ref + source matching, T_src_ref, K/s --CostVolume--> cost (B, D, h_m, w_m)
      (s = matching_scale: 4, h_m = h, as the release; or 2, h_m = 2 h, the matching
       feature built onto a stem on the image, and both average-pooled to h x w next)
    [matching_ref, cost] --CostPyramid--> 4 scales --multi decoder--> (B, 64, h, w)
    reference pyramid --single decoder--> (B, 64, h, w)
    both + pyramid[0] --residual exchange--> each branch += Conv(concat)
                      (exchange "into_multi": the single branch's concat has zeros for multi)
    UNet head -> 256 depth features + 1 confidence; soft-argmax over 512 anchors
    DepthUpsampler (shared by both branches) -> (B, 1, H, W) depths
    fusion (AF | rule | none) -> d_fuse, M_warp

Everything up to `matching` depends on one frame only (`AFNet.encode`);
`AFNet.forward_with_features` takes those per-view features so that a
sequence computes them once per frame (`afnet.sequence`).
"""
from __future__ import annotations

from contextlib import contextmanager
from dataclasses import dataclass, fields

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from configs.model import BRANCHES, ModelConfig
from configs.sources import SourceSelection

from .backbones import build_backbone
from .cost_volume import CostVolume, log_depth_bins
from .decoder import CostPyramid, DepthBranch, DepthUpsampler
from .features import FrameFeatures, MatchingFeatures
from .fusion import FusionInputs, build_fusion
from .geometry import relative_poses, scale_intrinsics, warp_images
from .pose_correction import PoseChoice, PoseCorrection
from .validation import InputShapeError, check_extrinsics, check_images, check_intrinsics


@dataclass
class DepthResult:
    """Depth of the reference view: the network's output, or one frame of it.

    As `AFNet.forward` gives it, each field is a (B, 1, H, W) float32 tensor at input
    resolution; `frame(b)` is sample b as (H, W) float32 numpy arrays, the form in which
    the estimator (afnet.sequence), the run folder and the stages after it hold a frame.

    d_fuse, d_single, d_multi: metres. M_single, M_multi, M_warp: confidences in
    [0, 1] (M_single / M_multi are the heads' confidence channels clipped to
    [0, 1], the range the paper's confidence loss trains them to).
    conf_single_raw, conf_multi_raw: the unclipped confidence channels (what the
    release calls log_conf_pred_2 / log_conf_pred, and what the loss supervises);
    None for a frame read back from a run folder, which stores the clipped ones only.
    cost: in training mode only, the reduced cost volume (B, D, H/4, W/4), logits over
    the D depth planes (afnet.loss.cost_volume_loss supervises it); None otherwise.
    """

    d_fuse: torch.Tensor | np.ndarray
    d_single: torch.Tensor | np.ndarray
    d_multi: torch.Tensor | np.ndarray
    M_single: torch.Tensor | np.ndarray
    M_multi: torch.Tensor | np.ndarray
    M_warp: torch.Tensor | np.ndarray
    conf_single_raw: torch.Tensor | np.ndarray | None = None
    conf_multi_raw: torch.Tensor | np.ndarray | None = None
    cost: torch.Tensor | None = None
    #: AFNet-Pose: which pose each source took and both scores (afnet.pose_correction);
    #: None without the module (or with it switched off). A frame's (`frame(b)`) holds
    #: that frame's choice as numpy arrays.
    pose: "PoseChoice | None" = None

    def depth(self, branch: str):
        """The depth of `branch`, one of BRANCHES ("fuse", "single", "multi")."""
        if branch not in BRANCHES:
            raise ValueError(f"no depth branch {branch!r}: one of {', '.join(BRANCHES)}")
        return getattr(self, f"d_{branch}")

    def map(self, fn) -> "DepthResult":
        """A DepthResult with ``fn`` applied to every tensor (e.g. ``lambda t: t[0:1].cpu()``)."""
        return DepthResult(**{f.name: None if getattr(self, f.name) is None or f.name == "pose"
                              else fn(getattr(self, f.name)) for f in fields(self)})

    def frame(self, b: int = 0) -> "DepthResult":
        """Sample b of a batched result as (H, W) float32 numpy arrays (no cost volume;
        AFNet-Pose's choice as that sample's, `PoseChoice.frame`)."""
        out = DepthResult(**{f.name: None if f.name in ("cost", "pose") or getattr(self, f.name) is None
                             else getattr(self, f.name)[b, 0].float().cpu().numpy()
                             for f in fields(self)})
        out.pose = self.pose.frame(b) if self.pose is not None else None
        return out


def normalize_image(image, mean=(0.485, 0.456, 0.406), std=(0.229, 0.224, 0.225)) -> torch.Tensor:
    """uint8 image -> (3, H, W) float32 normalised as the release does.

    image: (H, W) or (H, W, 1) grey (replicated to 3 channels) or (H, W, 3) RGB,
    numpy array or tensor, values 0..255. Output: (x / 255 - mean) / std per channel.
    """
    arr = image.numpy() if isinstance(image, torch.Tensor) else np.asarray(image)
    if arr.dtype != np.uint8:
        raise InputShapeError(f"normalize_image expects uint8 values 0..255, got dtype {arr.dtype}")
    if arr.ndim == 3 and arr.shape[2] == 1:
        arr = arr[:, :, 0]
    if arr.ndim == 2:
        arr = np.repeat(arr[:, :, None], 3, axis=2)
    if arr.ndim != 3 or arr.shape[2] != 3:
        raise InputShapeError(f"normalize_image expects (H, W) grey or (H, W, 3) RGB, got shape {arr.shape}")
    x = torch.from_numpy(np.ascontiguousarray(arr)).permute(2, 0, 1).float().div_(255.0)
    mean_t = torch.tensor(mean, dtype=torch.float32).view(3, 1, 1)
    std_t = torch.tensor(std, dtype=torch.float32).view(3, 1, 1)
    return (x - mean_t) / std_t


class AFNet(nn.Module):
    """AFNet (Cheng et al., CVPR 2024) built from a `ModelConfig`.

    forward(images, K, extrinsics) -> DepthResult
        images      (B, N, 3, H, W) float32, normalised (`normalize_image`), reference first;
                    H, W multiples of 32
        K           (B, 4, 4) intrinsics at input resolution (pixels)
        extrinsics  (B, N, 4, 4) world-to-camera (E = inv(T_w_cam)), same view order
    """

    def __init__(self, config: ModelConfig | None = None, sources: SourceSelection | None = None):
        super().__init__()
        self.config = config = config or ModelConfig()
        #: How the windows of this model's training chose their source frames: not part of
        #: the network, but what `afnet.sequence` feeds it by default (checkpoints store it).
        self.sources = sources or SourceSelection()
        self.backbone = build_backbone(config.backbone)
        channels = tuple(self.backbone.channels)
        self.matching = MatchingFeatures(channels, config.matching_channels, config.matching_scale)
        self.cost_volume = CostVolume(config.matching_channels, config.cost_reduce_channels,
                                      config.min_depth, config.max_depth, config.num_depth_bins,
                                      config.depth_planes, config.visibility)
        self.cost_pyramid = CostPyramid(config.matching_channels + config.num_depth_bins, channels)

        def branch() -> DepthBranch:
            return DepthBranch(channels, config.decoder_channels, config.exchange_channels, config.head_channels,
                               config.depth_feature_channels, config.num_anchors)

        self.multi_branch = branch()
        self.single_branch = branch()
        self.upsampler = DepthUpsampler(config.depth_feature_channels, config.upsample_channels)
        self.fusion = build_fusion(config)
        self.pose_correction = PoseCorrection(channels[-1]) if config.pose_correction else None
        #: AFNet-Pose's module takes part (False: the input poses, as AFNet without it;
        #: `pose_correction_off()` switches it off for a block).
        self.use_pose_correction = True
        self.register_buffer("depth_anchors", log_depth_bins(config.min_depth, config.max_depth, config.num_anchors))
        #: Leave the fusion out (d_fuse = d_multi, M_warp = 0, no warp): the first
        #: stage of a two-stage training (TrainConfig.optim.fusion_steps).
        self.skip_fusion = False

    # ---- per-frame part ------------------------------------------------------
    @property
    def has_pose_correction(self) -> bool:
        """True for AFNet-Pose: the model has the pose correction module."""
        return self.pose_correction is not None

    @contextmanager
    def pose_correction_off(self):
        """`with model.pose_correction_off():` the window's input poses go to the cost
        volume and the fusion unchanged, as in AFNet without the module (the same weights
        otherwise: what the pose-noise benchmark's AFNet row runs)."""
        before = self.use_pose_correction
        self.use_pose_correction = False
        try:
            yield self
        finally:
            self.use_pose_correction = before

    def encode(self, images: torch.Tensor) -> FrameFeatures:
        """images (M, 3, H, W) normalised -> FrameFeatures of those M frames."""
        pyramid = self.backbone(images)
        return FrameFeatures(self.matching(pyramid, images), tuple(pyramid))

    # ---- full forward --------------------------------------------------------
    def forward(self, images: torch.Tensor, K: torch.Tensor, extrinsics: torch.Tensor) -> DepthResult:
        self.check_inputs(images, K, extrinsics)
        B, N = images.shape[:2]
        if self.training:
            # The release encodes each view in its own call when training, so
            # BatchNorm statistics are per view.
            views = [self.encode(images[:, n]) for n in range(N)]
        else:
            feats = self.encode(images.flatten(0, 1))
            views = [feats.select(torch.arange(n, B * N, N, device=images.device)) for n in range(N)]
        return self._decode(images, K, extrinsics, views)

    def forward_with_features(self, images: torch.Tensor, K: torch.Tensor, extrinsics: torch.Tensor,
                              views: list[FrameFeatures]) -> DepthResult:
        """forward() with precomputed per-view features: views[n] = encode(images[:, n]) (batch B)."""
        self.check_inputs(images, K, extrinsics)
        if len(views) != images.shape[1]:
            raise InputShapeError(f"got features of {len(views)} views for {images.shape[1]} images")
        return self._decode(images, K, extrinsics, views)

    def check_inputs(self, images: torch.Tensor, K: torch.Tensor, extrinsics: torch.Tensor) -> None:
        """Raise InputShapeError / PoseError when inputs do not fit (see afnet.validation)."""
        num_views = self.config.num_views if self.config.fusion in ("af", "guided") else None
        check_images(images, self.config.size_multiple, num_views)
        B, N = images.shape[:2]
        check_intrinsics(K, B)
        check_extrinsics(extrinsics, B, N)

    def _images01(self, images: torch.Tensor) -> torch.Tensor:
        mean = torch.tensor(self.config.image_mean, device=images.device).view(1, 1, 3, 1, 1)
        std = torch.tensor(self.config.image_std, device=images.device).view(1, 1, 3, 1, 1)
        return images * std + mean

    def _decode(self, images, K, extrinsics, views: list[FrameFeatures]) -> DepthResult:
        ref = views[0]
        T_src_ref = relative_poses(extrinsics)
        pose = None
        if self.pose_correction is not None and self.use_pose_correction:
            # AFNet-Pose: the single-view branch first (it sees no multi-view feature), its
            # depth warps each source under the input and the predicted pose, and the pose
            # whose warp matches better is the one the cost volume and the fusion take.
            f_single_pre = self.single_branch.decoder(list(ref.pyramid))
            seen = torch.cat((torch.zeros_like(f_single_pre), f_single_pre, ref.pyramid[0]), 1)
            f_single = f_single_pre + self.single_branch.exchange(seen)
            d_single_q, conf_single_q, feat_single = self.single_branch.predict(f_single, self.depth_anchors)
            d_single = self.upsampler(d_single_q, feat_single)
            T_src_ref, pose = self.pose_correction(
                ref.pyramid[-1], torch.stack([v.pyramid[-1] for v in views[1:]], 1),
                self._images01(images), d_single, scale_intrinsics(K, 1), T_src_ref)
        sources = torch.stack([v.matching for v in views[1:]], 1)
        cost = self.cost_volume(ref.matching, sources, T_src_ref, scale_intrinsics(K, self.config.matching_scale))
        ref_matching, cost_q = ref.matching, cost
        if self.config.matching_scale == 2:  # the decoders work at 1/4
            ref_matching, cost_q = F.avg_pool2d(ref_matching, 2), F.avg_pool2d(cost, 2)
        cost_feats = self.cost_pyramid(torch.cat((ref_matching, cost_q), 1))

        f_multi = self.multi_branch.decoder(cost_feats)
        if pose is None:
            f_single = self.single_branch.decoder(list(ref.pyramid))
            joint = torch.cat((f_multi, f_single, ref.pyramid[0]), 1)
            if self.config.exchange == "into_multi":  # single-view: no multi-view feature in
                seen_by_single = torch.cat((torch.zeros_like(f_multi), f_single, ref.pyramid[0]), 1)
            else:
                seen_by_single = joint
            f_multi = f_multi + self.multi_branch.exchange(joint)
            f_single = f_single + self.single_branch.exchange(seen_by_single)
            d_single_q, conf_single_q, feat_single = self.single_branch.predict(f_single, self.depth_anchors)
            d_single = self.upsampler(d_single_q, feat_single)
        else:
            joint = torch.cat((f_multi, f_single_pre, ref.pyramid[0]), 1)
            f_multi = f_multi + self.multi_branch.exchange(joint)

        d_multi_q, conf_multi_q, feat_multi = self.multi_branch.predict(f_multi, self.depth_anchors)
        d_multi = self.upsampler(d_multi_q, feat_multi)
        conf_multi = F.interpolate(conf_multi_q, scale_factor=4, mode="nearest")
        conf_single = F.interpolate(conf_single_q, scale_factor=4, mode="nearest")
        M_multi, M_single = conf_multi.clamp(0, 1), conf_single.clamp(0, 1)

        kept_cost = cost if self.training else None
        if self.skip_fusion:
            return DepthResult(d_multi, d_single, d_multi, M_single, M_multi, torch.zeros_like(d_multi),
                               conf_single, conf_multi, kept_cost, pose)
        K1 = scale_intrinsics(K, 1)
        warped, valid = warp_images(images[:, 1:], d_multi.detach(), K1, T_src_ref)
        d_fuse, M_warp = self.fusion(FusionInputs(images[:, 0], warped, valid, d_single, d_multi, M_single, M_multi,
                                                  K1, T_src_ref, feat_single, feat_multi))
        return DepthResult(d_fuse, d_single, d_multi, M_single, M_multi, M_warp, conf_single, conf_multi,
                           kept_cost, pose)


def use_channels_last(model: nn.Module) -> nn.Module:
    """Put the 2D convolution weights of `model` in channels_last memory format (oneDNN's
    fast path on CPU; the cost volume's 3D convolutions stay as they are). Returns model."""
    for m in model.modules():
        if isinstance(m, nn.Conv2d):
            m.to(memory_format=torch.channels_last)
    return model
