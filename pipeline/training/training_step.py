"""One step of the depth stages (`stage: depth`): the batch drawn and augmented, the
forward pass and the loss. The optimiser step and the run's cadence are `Trainer`'s.

`DepthStep(cfg, model_cfg, device, colour_reference)`:

    batch(data, step, dist) -> TrainingBatch   this process's slice of global batch `step`
                                               (engine.global_batch_indices), augmented with
                                               a generator seeded by (seed, step, rank): the
                                               appearance randomisation, pose noise and ID
                                               samples, world scaling, mirroring, then the
                                               photometric and grey changes
    loss(net, model, batch, fusion_stage) -> afnet.loss.LossTerms
                                               the paper's loss (+ the volume, pose and
                                               photometric terms the config weighs); in the
                                               fusion stage the fused L1 alone

Tensors of a `TrainingBatch` (on the device, B samples of N views, reference first):
images01 (B, N, 3, H, W) in [0, 1]; K (B, 4, 4) intrinsics at (H, W); E and E_true
(B, N, 4, 4) world-to-camera, the poses the network sees and the true ones; depth
(B, 1, H, W) metres, 0 invalid.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from afnet.geometry import relative_poses
from afnet.loss import LossTerms, afnet_loss
from afnet.photometric import photometric_loss
from afnet.pose_correction import pose_loss
from afnet.precision import inference_precision
from configs.model import ModelConfig
from configs.train import TrainConfig
from pipeline.training.appearance import randomise
from pipeline.training.augment import greyscale, photometric
from pipeline.training.engine import (DistInfo, augment_poses, global_batch_indices, normalise,
                                      prepare_batch, scale_worlds)
from pipeline.training.samples import WindowDataset, mirror


def true_relative_poses(E_input: torch.Tensor, E_true: torch.Tensor) -> torch.Tensor:
    """The relative poses T_src_ref (B, S, 4, 4) that AFNet-Pose should predict: the true
    ones, and the identity for an ID sample (its sources are the reference's image, with the
    reference's pose, augment_poses)."""
    T = relative_poses(E_true)
    ident = (E_input[:, 1:] == E_input[:, :1]).flatten(2).all(-1)          # (B, S)
    eye = torch.eye(4, dtype=T.dtype, device=T.device).expand_as(T)
    return torch.where(ident[..., None, None], eye, T)


@dataclass
class TrainingBatch:
    """One augmented batch (this module's docstring gives the shapes). clean01: the images
    before the photometric and grey changes (what the photometric term rebuilds);
    true_poses (B,) bool on the CPU: the samples left with their true poses; scaled (B,)
    bool on the CPU: the samples whose world was scaled; self_supervised (B,) bool: the
    samples of drives without depth ground truth."""

    images01: torch.Tensor
    clean01: torch.Tensor
    K: torch.Tensor
    E: torch.Tensor
    E_true: torch.Tensor
    depth: torch.Tensor
    true_poses: torch.Tensor
    scaled: torch.Tensor
    self_supervised: torch.Tensor


class DepthStep:
    """The depth stages' batch and loss for a run of `cfg` (its model `model_cfg`) on
    `device`; colour_reference: (R, 6) colour statistics for the appearance randomisation
    (training_data.TrainingData), None without real frames."""

    def __init__(self, cfg: TrainConfig, model_cfg: ModelConfig, device: torch.device,
                 colour_reference: np.ndarray | None = None):
        self.cfg, self.model_cfg, self.device = cfg, model_cfg, device
        self.colour_reference = colour_reference
        o = cfg.optim
        #: stage 1 of a two-stage run: sqrt(d_s d_m) stands in for the fusion left out
        self.stand_in = bool(o.fusion_steps) and o.stage1_fused_term == "geometric_mean"
        self.fused_weight = (0.0 if model_cfg.fusion == "none" or (o.fusion_steps and not self.stand_in)
                             else 1.0)
        self.model_depth_range = ((model_cfg.min_depth, model_cfg.max_depth)
                                  if cfg.loss_in_model_depth_range else None)

    def batch(self, data: WindowDataset, step: int, dist: DistInfo) -> TrainingBatch:
        cfg, aug = self.cfg, self.cfg.augment
        idx = global_batch_indices(len(data), cfg.optim.batch_size * dist.world, step, cfg.seed)
        mine = idx[dist.rank::dist.world]
        batch = torch.utils.data.default_collate([data[int(i)] for i in mine])
        b = prepare_batch(batch, self.model_cfg, self.device)
        rng = np.random.default_rng([cfg.seed, step, dist.rank])
        gen = torch.Generator(device="cpu").manual_seed(int(rng.integers(2**31)))
        images01 = b["images01"]
        if aug.appearance.prob > 0:
            looks = torch.Generator(device="cpu").manual_seed(int(rng.integers(2**31)))
            images01 = randomise(images01.cpu(), b["sky"].cpu(), aug.appearance, looks,
                                 self.colour_reference).to(self.device)
        images01, E, true_poses = augment_poses(images01, b["extrinsics"], aug, rng, step)
        K, depth = b["K"], b["depth"]
        E_true = b["extrinsics"]
        E, depth, scaled = scale_worlds(E, depth, true_poses, aug, rng)
        # a scaled sample kept its true poses: its true poses are the scaled ones
        E_true = torch.where(scaled.to(E.device).view(-1, 1, 1, 1), E, E_true)
        if aug.flip_prob > 0:
            flip = torch.from_numpy(rng.random(images01.shape[0]) < aug.flip_prob)
            if cfg.pose_loss_weight > 0:
                E_true = mirror(images01, depth, K, E_true, flip.to(self.device))[3]
            images01, depth, K, E = mirror(images01, depth, K, E, flip.to(self.device))
        clean01 = images01  # the photometric term rebuilds the images before colour changes
        images01 = photometric(images01.cpu(), gen, aug.photometric)
        images01 = greyscale(images01, gen, aug.grey_prob).to(self.device)
        return TrainingBatch(images01, clean01, K, E, E_true, depth, true_poses, scaled,
                             b["self_supervised"])

    def loss(self, net: torch.nn.Module, model, b: TrainingBatch, fusion_stage: bool) -> LossTerms:
        """The loss of batch `b` through `net` (the model, or its DDP wrapper); `model` the
        AFNet itself (its cost-volume planes)."""
        cfg = self.cfg
        autocast = inference_precision(self.device, cfg.precision)
        with autocast:
            result = net(normalise(b.images01, self.model_cfg), b.K, b.E)
        if fusion_stage:
            with autocast:
                return afnet_loss(result, b.depth, 1.0, self.model_depth_range)
        multi_samples = b.true_poses.to(self.device) if cfg.augment.multi_loss == "true_poses" else None
        if self.stand_in:  # stage 1: sqrt(d_s d_m) stands in for the fusion left out
            result.d_fuse = torch.sqrt(result.d_single.clamp(min=1e-3) * result.d_multi.clamp(min=1e-3))
        image_samples = (~b.scaled).to(self.device) if bool(b.scaled.any()) else None
        with autocast:
            loss = afnet_loss(result, b.depth, self.fused_weight, self.model_depth_range, multi_samples,
                              cfg.volume_loss_weight, model.cost_volume.depths, image_samples)
            if cfg.pose_loss_weight > 0 and result.pose is not None:
                loss.pose = pose_loss(result.pose, true_relative_poses(b.E, b.E_true))
                loss.total = loss.total + cfg.pose_loss_weight * loss.pose
            if cfg.photometric_weight > 0:
                selfsup = b.self_supervised & b.true_poses.to(self.device)
                loss.photometric = sum(photometric_loss(b.clean01, b.E, b.K, d, selfsup)
                                       for d in (result.d_single, result.d_multi, result.d_fuse))
                loss.total = loss.total + cfg.photometric_weight * loss.photometric
        return loss
