"""The training engine's parts: the process group (DDP), atomic resumable checkpoints,
the global batch indices, a batch on the device and normalised, and the pose-noise and
world-scale augmentation (training_step puts them together into one step; `Trainer` holds
the optimisers and the cadence).

One process trains alone; under `torchrun --nproc_per_node P` each process takes
its slice of every global batch and DistributedDataParallel averages gradients
(gloo on CPU, NCCL on GPUs), so all processes end with identical weights.

A training checkpoint (`last.pt`) holds plain tensors and plain Python values
only (loadable with `torch.load(weights_only=True)`): the model and optimiser
state, the scheduler state, the step, the effective config, the code version, the
validation history and the training seconds so far (no RNG state: each step's batch and
augmentation are seeded by the step). Resuming continues from the saved step with the
saved optimiser state.
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.distributed as dist

from afmap_core.atomic import atomic_path
from afmap_core.errors import CheckpointError
from afnet.pose_noise import perturb_extrinsics


@dataclass
class DistInfo:
    rank: int = 0
    world: int = 1
    local_rank: int = 0

    @property
    def main(self) -> bool:
        return self.rank == 0


def init_distributed(device: torch.device) -> DistInfo:
    """Join the torchrun process group if launched by torchrun; else one process."""
    if "WORLD_SIZE" not in os.environ or int(os.environ["WORLD_SIZE"]) <= 1:
        return DistInfo()
    backend = "nccl" if device.type == "cuda" else "gloo"
    if not dist.is_initialized():
        dist.init_process_group(backend=backend)
    return DistInfo(dist.get_rank(), dist.get_world_size(), int(os.environ.get("LOCAL_RANK", 0)))


def save_training_checkpoint(path: Path, state: dict) -> None:
    with atomic_path(path) as tmp:
        torch.save(state, tmp)


def load_training_checkpoint(path: Path) -> dict:
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises several types for foreign or broken files
        raise CheckpointError(f"{path}: cannot be read as an afmap training checkpoint "
                              f"({type(exc).__name__}: {exc})") from None


def global_batch_indices(n: int, batch: int, step: int, seed: int) -> np.ndarray:
    """The `batch` sample indices of global step `step`: epochs of seeded permutations."""
    per_epoch = max(n // batch, 1)
    epoch, k = divmod(step, per_epoch)
    perm = np.random.default_rng([seed, epoch]).permutation(n)
    if n < batch:
        perm = np.resize(perm, batch)
    return perm[k * batch:(k + 1) * batch]


def prepare_batch(batch: dict, model_cfg, device: torch.device) -> dict:
    """uint8 images -> float [0, 1]; everything on `device` (on CUDA through pinned host
    memory, copied without blocking)."""
    if device.type == "cuda":
        out = {k: v.pin_memory().to(device, non_blocking=True) for k, v in batch.items()}
    else:
        out = {k: v.to(device) for k, v in batch.items()}
    out["images01"] = out.pop("images").float().div_(255.0)
    return out


def normalise(images01: torch.Tensor, model_cfg) -> torch.Tensor:
    """(B, N, 3, H, W) in [0, 1] -> normalised with the model's mean/std."""
    mean = torch.tensor(model_cfg.image_mean, device=images01.device).view(1, 1, 3, 1, 1)
    std = torch.tensor(model_cfg.image_std, device=images01.device).view(1, 1, 3, 1, 1)
    return (images01 - mean) / std


def augment_poses(images01: torch.Tensor, extrinsics: torch.Tensor, aug, rng: np.random.Generator,
                  step: int = 0) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Per sample: with prob. identity_prob the ID setting, else with prob. pose_noise_prob
    relative poses scaled by 1 +- U(0, max_delta) (the benchmark's perturbation).
    Before step aug.pose_noise_from_step every sample keeps its true poses.
    -> (images01, extrinsics, true_poses (B,) bool: the samples left unperturbed)."""

    images01 = images01.clone()
    extrinsics = extrinsics.clone()
    true_poses = torch.ones(images01.shape[0], dtype=torch.bool)
    if step < aug.pose_noise_from_step:
        return images01, extrinsics, true_poses
    for b in range(images01.shape[0]):
        r = rng.random()
        if r < aug.identity_prob:
            images01[b, 1:] = images01[b, :1]
            extrinsics[b, 1:] = extrinsics[b, :1]
            true_poses[b] = False
        elif r < aug.identity_prob + aug.pose_noise_prob and aug.pose_noise_max_delta > 0:
            c = 1.0 + rng.choice([-1.0, 1.0]) * rng.uniform(0, aug.pose_noise_max_delta)
            extrinsics[b] = perturb_extrinsics(extrinsics[b], c)
            true_poses[b] = False
    return images01, extrinsics, true_poses


def scale_worlds(extrinsics: torch.Tensor, depth: torch.Tensor, true_poses: torch.Tensor, aug,
                 rng: np.random.Generator) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Scale whole worlds (aug.world_scale_prob, aug.world_scale_max) for the multi-view branch.

    extrinsics (B, N, 4, 4) world-to-camera; depth (B, 1, H, W) metres; true_poses (B,) bool,
    the samples whose poses were not perturbed (only those are scaled). A world scaled by s
    has X' = s X, so every camera's translation becomes s t and every depth s d; the images
    do not change. -> (extrinsics, depth, scaled (B,) bool)."""

    scaled = torch.zeros(extrinsics.shape[0], dtype=torch.bool)
    if aug.world_scale_prob <= 0 or aug.world_scale_max <= 0:
        return extrinsics, depth, scaled
    extrinsics, depth = extrinsics.clone(), depth.clone()
    top = float(np.log1p(aug.world_scale_max))
    for b in range(extrinsics.shape[0]):
        if rng.random() < aug.world_scale_prob and bool(true_poses[b]):
            s = float(np.exp(rng.uniform(-top, top)))
            extrinsics[b, :, :3, 3] *= s
            depth[b] *= s
            scaled[b] = True
    return extrinsics, depth, scaled
