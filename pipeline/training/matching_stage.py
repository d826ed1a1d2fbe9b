"""The matching stage (`stage: matching`): can the multi-view branch's matching learn depth
on its own? (issue 17; the shipped recipe's stage 1, configs/train_matching.yaml.)

Only what builds the cost volume trains -- the backbone, the matching features and the
cost volume's 3D reduction (`matching_parameters`) -- with a loss on the cost volume
itself, no decoder: the soft-argmax over the D planes of the reduced cost gives a
log-depth per cell (1/4 of the input, or 1/2 with the model's matching_scale 2), scored by
L1 against the ground truth's log-depth, plus matching.ce_weight x a cross-entropy on the
plane nearest the ground truth (`volume_loss`). `Trainer` runs it as it runs the depth
stages (resume, checkpoints, budget, summary, model.pt: the whole AFNet, only the matching
part trained); `MatchingStep` is its batch and loss, `evaluate_volume` its validation:
depth read off the volume (soft-argmax and argmax) on held-out synthetic worlds at true
poses, pose noise delta 0.05 and ID, per depth band (eval.json), beside the image sweep of
benchmarks/probe_cost_volume.py (what matching can resolve with no learning).

Tensors at the boundary (B samples of N views, reference first): a `MatchingBatch` holds
images (B, N, 3, H, W) normalised, K (B, 4, 4) intrinsics at (H, W), E (B, N, 4, 4)
world-to-camera, depth (B, 1, H, W) metres (0 invalid), on the device; `cost_logits` gives
(B, D, H/s, W/s) logits over the model's planes (s its matching_scale).
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from afmap_core.atomic import write_text
from afmap_core.geometry import resize_image
from afnet.geometry import relative_poses, scale_intrinsics
from afnet.loss import cell_centres, volume_terms
from afnet.model import AFNet, normalize_image
from afnet.pose_noise import apply_setting, noise_signs
from afnet.precision import inference_precision
from afnet.sequence import select_sources
from configs.model import ModelConfig
from configs.train import TrainConfig
from pipeline.data.sequence_spec import open_sequence
from pipeline.data.synth_cache import DEFAULT_CACHE
from pipeline.evaluation.depth_bands import SETTINGS, band_metrics, mean_bands
from pipeline.evaluation.ground_truth import ground_truth_depth, ground_truth_kind
from pipeline.training.engine import DistInfo, normalise
from pipeline.training.samples import WindowDataset

#: The stage's validation, written at each one (evaluate_volume's figures).
EVAL_JSON = "eval.json"
#: The read-outs of the volume that evaluate_volume scores.
READOUTS = ("volume soft-argmax", "volume argmax")


def matching_parameters(model: AFNet) -> list[torch.nn.Parameter]:
    """What the matching stage trains: the backbone, the matching features and the cost
    volume's reduction (in that order: the optimiser's)."""
    return (list(model.backbone.parameters()) + list(model.matching.parameters())
            + list(model.cost_volume.parameters()))


def cost_logits(model: AFNet, images: torch.Tensor, K: torch.Tensor, E: torch.Tensor) -> torch.Tensor:
    """images (B, N, 3, H, W) normalised, K (B, 4, 4), E (B, N, 4, 4) -> (B, D, H/s, W/s)
    logits over the planes (the reduced cost; a high value = this plane)."""
    N = images.shape[1]
    views = [model.encode(images[:, n]) for n in range(N)]
    sources = torch.stack([v.matching for v in views[1:]], 1)
    return model.cost_volume(views[0].matching, sources, relative_poses(E),
                             scale_intrinsics(K, model.config.matching_scale))


def volume_loss(logits: torch.Tensor, depth_q: torch.Tensor, log_bins: torch.Tensor, lo: float, hi: float
                ) -> tuple[torch.Tensor, torch.Tensor]:
    """(L1 of soft-argmax log-depth, cross-entropy on the nearest plane) over the cells with
    lo <= d* <= hi. logits (B, D, h, w); depth_q (B, 1, h, w) metres on the volume's grid
    (afnet.loss.cell_centres); log_bins (D,) log metres. Both 0 (with a gradient path)
    where no cell counts."""
    gt = depth_q[:, 0]
    valid = (gt >= lo) & (gt <= hi)
    if not valid.any():
        z = logits.sum() * 0
        return z, z
    return volume_terms(logits, torch.log(gt.clamp(min=lo)), valid, log_bins)


def random_crop(images: torch.Tensor, depth: torch.Tensor, K: torch.Tensor, size: tuple[int, int],
                rng: np.random.Generator) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """One (W, H) window per sample, the same for all its views: images (B, N, 3, H0, W0),
    depth (B, 1, H0, W0), K (B, 4, 4) -> cropped, with the principal point moved."""
    w, h = size
    H0, W0 = images.shape[-2:]
    out_i, out_d, out_k = [], [], []
    for b in range(images.shape[0]):
        x0 = int(rng.integers(0, W0 - w + 1))
        y0 = int(rng.integers(0, H0 - h + 1))
        out_i.append(images[b, :, :, y0:y0 + h, x0:x0 + w])
        out_d.append(depth[b, :, y0:y0 + h, x0:x0 + w])
        k = K[b].clone()
        k[0, 2] -= x0
        k[1, 2] -= y0
        out_k.append(k)
    return torch.stack(out_i), torch.stack(out_d), torch.stack(out_k)


@dataclass
class MatchingBatch:
    """One batch of the matching stage (the module's docstring gives the shapes)."""

    images: torch.Tensor
    K: torch.Tensor
    E: torch.Tensor
    depth: torch.Tensor


@dataclass
class MatchingLoss:
    """total = l1 + ce_weight x ce (scalar tensors)."""

    total: torch.Tensor
    l1: torch.Tensor
    ce: torch.Tensor

    def as_floats(self) -> dict[str, float]:
        return {k: float(v.detach()) for k, v in self.__dict__.items()}


class MatchingStep:
    """The matching stage's batch and loss for a run of `cfg` (its model `model_cfg`) on
    `device`, the counterpart of training_step.DepthStep."""

    def __init__(self, cfg: TrainConfig, model_cfg: ModelConfig, device: torch.device):
        self.cfg, self.model_cfg, self.device = cfg, model_cfg, device

    def batch(self, data: WindowDataset, step: int, dist: DistInfo) -> MatchingBatch:
        """optim.batch_size windows drawn with replacement by a generator of the step (so
        that a resumed run draws the same batches), their exposure changed, normalised, cut
        to matching.crop. The exposures come from torch's global generator, seeded when the
        model was built, as scripts/matching_stage.py drew them: an uninterrupted run gives
        that script's weights, a resumed one other exposures after the resume."""
        cfg, m = self.cfg, self.cfg.matching
        rng = np.random.default_rng(step if cfg.seed == 0 else [cfg.seed, step])
        idx = rng.integers(0, len(data), cfg.optim.batch_size)
        samples = [data[int(i)] for i in idx]
        images = torch.stack([s["images"] for s in samples]).float().div_(255.0)
        images = images * ((1 - m.exposure) + 2 * m.exposure * torch.rand(images.shape[0], 1, 1, 1, 1))
        images = normalise(images.clamp(0, 1), self.model_cfg)
        K = torch.stack([s["K"] for s in samples])
        E = torch.stack([s["extrinsics"] for s in samples])
        depth = torch.stack([s["depth"] for s in samples])
        if m.crop is not None:
            images, depth, K = random_crop(images, depth, K, tuple(m.crop), rng)
        return MatchingBatch(images.to(self.device), K.to(self.device), E.to(self.device),
                             depth.to(self.device))

    def loss(self, net: torch.nn.Module, model: AFNet, b: MatchingBatch, fusion_stage: bool = False
             ) -> MatchingLoss:
        """The volume loss of batch `b` (`model`'s parts alone; `net` and `fusion_stage`,
        the depth stages', are not used)."""
        mc = self.model_cfg
        with inference_precision(self.device, self.cfg.precision):
            logits = cost_logits(model, b.images, b.K, b.E)
            l1, ce = volume_loss(logits, cell_centres(b.depth, mc.matching_scale),
                                 torch.log(model.cost_volume.depths), mc.min_depth, mc.max_depth)
        return MatchingLoss(l1 + self.cfg.matching.ce_weight * ce, l1, ce)

    def held_out(self) -> tuple[list[str], tuple[int, int]]:
        """The held-out sequences (synth specs) and the (W, H) they are scored at."""
        m = self.cfg.matching
        w, h = m.eval_size if m.eval_size is not None else (self.model_cfg.width, self.model_cfg.height)
        return [f"synth:{seed}:{m.eval_frames}:{w}x{h}" for seed in m.eval_seeds], (w, h)

    def cache_dir(self) -> Path:
        synthetic = self.cfg.data.synthetic
        return Path(synthetic.cache_dir) if synthetic is not None else DEFAULT_CACHE

    def validate(self, model: AFNet) -> dict:
        """evaluate_volume on the held-out worlds (matching.eval_*)."""
        specs, size = self.held_out()
        return evaluate_volume(model, specs, size, self.cfg.matching.eval_every, self.cache_dir())


def write_evaluation(out_dir: Path, result: dict) -> None:
    """evaluate_volume's figures as out_dir/eval.json (in their order: setting, read-out,
    band), atomically."""
    write_text(Path(out_dir) / EVAL_JSON, json.dumps(result, indent=1))


def headline(result: dict) -> dict[str, dict[str, float]]:
    """evaluate_volume's figures over the whole range (1..80 m), one per read-out and
    setting, as the history's validation names: {"soft-argmax 0": {"abs_rel", "a1"}, ...}."""
    return {f"{name.removeprefix('volume ')} {s}": bands["1-80"]
            for s, by in result.items() for name, bands in by.items() if "1-80" in bands}


def evaluate_volume(model: AFNet, specs: list[str], size: tuple[int, int], every: int = 2,
                    cache_dir: str | Path = DEFAULT_CACHE) -> dict:
    """Per setting (SETTINGS) and read-out (READOUTS): AbsRel and delta<1.25 of depth from
    the volume (nearest-upsampled to `size` = (W, H), the frames' size) against the dense
    ground truth, per depth band, on every `every`-th frame of camera 2 of the synthetic
    `specs` (their true poses; the sources the model's own). Leaves the model in eval mode."""
    cfg = model.config
    device = model.cost_volume.depths.device
    log_bins = torch.log(model.cost_volume.depths)
    rows: dict[str, dict[str, list]] = {s: {} for s in SETTINGS}
    model.eval()
    for spec in specs:
        seq = open_sequence(spec, cache_dir, progress=False)
        T_w_cam = seq.calib.T_w_cam(seq.gt_poses, 2)
        gt_kind = ground_truth_kind(seq, 2)
        frames = list(range(0, len(seq), every))
        signs = noise_signs(len(frames), 0)
        for i, t in enumerate(frames):
            sources, _ = select_sources(t, T_w_cam[:, :3, 3], cfg.num_views - 1, model.sources.min_baseline)
            views = [t] + list(sources)
            imgs, K = [], None
            for v in views:
                img, K = resize_image(seq.image(v, 2), seq.calib.K(2), size)
                imgs.append(normalize_image(img))
            images = torch.stack(imgs)
            E = torch.from_numpy(np.linalg.inv(T_w_cam[views])).float()
            K4 = torch.eye(4)
            K4[:3, :3] = torch.from_numpy(K).float()
            gt = ground_truth_depth(seq, gt_kind, t, 2, K, size)
            for s in SETTINGS:
                im_s, E_s = apply_setting(images, E, s, int(signs[i]))
                with torch.inference_mode():
                    logits = cost_logits(model, im_s[None].to(device), K4[None].to(device),
                                         E_s[None].to(device))[0]
                soft = torch.exp((logits.softmax(0) * log_bins.view(-1, 1, 1)).sum(0))
                hard = model.cost_volume.depths[logits.argmax(0)]
                for name, d in zip(READOUTS, (soft, hard)):
                    up = F.interpolate(d[None, None], size=size[::-1], mode="nearest")[0, 0]
                    rows[s].setdefault(name, []).append(band_metrics(up.cpu().numpy(), gt))
    return {s: {name: mean_bands(ms) for name, ms in by.items()} for s, by in rows.items()}
