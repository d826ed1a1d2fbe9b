"""Sequence adaptation: fine-tune the network on the sequence it is about to map, from its
images and the run's poses alone.

An offline run has every image of the sequence and its poses before it predicts a single
depth map, so it can teach the network the sequence itself, self-supervised: each window
(the network's own: reference t and its sources, afnet.sequence.select_sources) is rebuilt
from its sources -- and from the stereo partner's image where the sequence has one -- with
each branch's depth (afnet.photometric: SSIM + L1, per-pixel minimum over the sources,
auto-masking of pixels that do not move, edge-aware smoothness). Nothing else is read: no
LiDAR, no ground truth, no dense depth. With metric poses the only depth that rebuilds
the images is the metric one; with a monocular source's poses, depth in their unit.

BatchNorm keeps its running statistics (eval mode while the weights move): one sequence's
statistics are too narrow (a static scene's moved the held-back frames 0.179 -> 0.285).
The weights trained are `AdaptConfig.layers`. Bounded by steps and minutes, with a progress
bar; the result (weights and the loss of every step) is written to the run folder, and a
run that finds it there with the same identity loads it instead of adapting again.

Tensors at the network's size (H, W): images (F, 3, H, W) float [0, 1] of camera `cam`;
K (3, 3); T_w_cam (F, 4, 4) camera-to-world of the frames (the run's poses, in the camera).
"""
from __future__ import annotations

import hashlib
import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from afmap_core.atomic import atomic_path
from afmap_core.geometry import resize_image
from configs.run import AdaptConfig

from .model import AFNet
from .photometric import photometric_loss
from .sequence import select_sources

WEIGHTS_NAME = "adapted.pt"


@dataclass
class AdaptationResult:
    """What adaptation did: steps run, seconds, the loss of each step, whether the weights
    were read back from an earlier run (resumed), and the file they are in."""

    steps: int
    seconds: float
    losses: list[float] = field(default_factory=list)
    resumed: bool = False
    path: Path | None = None
    stereo: bool = False
    stopped: str = "steps"

    def as_dict(self) -> dict:
        return {"steps": self.steps, "seconds": self.seconds, "losses": self.losses,
                "resumed": self.resumed, "weights": str(self.path) if self.path else None,
                "stereo": self.stereo, "stopped": self.stopped,
                "seconds_per_step": self.seconds / self.steps if self.steps else None}


@dataclass
class SequenceImages:
    """One camera of the sequence at the network's size (and its stereo partner's, or None)."""

    images: torch.Tensor                 # (F, 3, H, W) uint8
    K: np.ndarray                        # (3, 3) at (H, W)
    T_w_cam: np.ndarray                  # (F, 4, 4)
    partner: torch.Tensor | None = None  # (F, 3, H, W) uint8
    T_w_partner: np.ndarray | None = None

    @classmethod
    def read(cls, n: int, image: Callable[[int], np.ndarray], K_image: np.ndarray,
             T_w_cam: np.ndarray, size: tuple[int, int],
             partner: Callable[[int], np.ndarray] | None = None,
             T_w_partner: np.ndarray | None = None) -> "SequenceImages":
        """n frames: image(i) -> (H0, W0[, 3]) uint8 at the image's size, K_image its
        intrinsics, size = (W, H) the network's."""
        def load(fn):
            out, K = [], None
            for i in range(n):
                img = fn(i)
                if img.ndim == 2:
                    img = np.repeat(img[..., None], 3, axis=2)
                small, K = resize_image(img, K_image, size)
                out.append(torch.from_numpy(np.ascontiguousarray(small)).permute(2, 0, 1))
            return torch.stack(out), K

        images, K = load(image)
        other = load(partner)[0] if partner is not None else None
        return cls(images, K, np.asarray(T_w_cam, np.float64), other,
                   None if T_w_partner is None else np.asarray(T_w_partner, np.float64))

    def digest(self) -> str:
        """A hash of the images and poses adaptation reads (the identity of its data)."""
        h = hashlib.sha256(self.images.numpy().tobytes())
        h.update(np.round(self.T_w_cam, 9).tobytes())
        if self.partner is not None:
            h.update(self.partner.numpy().tobytes())
            h.update(np.round(self.T_w_partner, 9).tobytes())
        return h.hexdigest()[:20]


#: The modules of each `AdaptConfig.layers` choice (AFNet's top-level module names).
LAYERS = {
    "all": None,
    "decoders": ("single_branch", "multi_branch", "upsampler", "fusion", "cost_pyramid",
                 "cost_volume", "matching"),
    "branches": ("single_branch", "multi_branch", "upsampler", "fusion"),
}


def trainable(model: AFNet, layers: str) -> list[torch.nn.Parameter]:
    """The parameters adaptation moves: 'all'; 'decoders' (everything but the backbone);
    'branches' (the two depth branches, the upsampler and the fusion: not the matching)."""
    names = LAYERS[layers]
    return [p for n, p in model.named_parameters() if names is None or n.split(".")[0] in names]


def _windows(T_w_cam: np.ndarray, model: AFNet, min_parallax: float = 0.0) -> list[list[int]]:
    """The network's windows [reference, sources...] whose nearest temporal source is at
    least `min_parallax` metres from the reference.

    Only the temporal sources count: the photometric loss takes the per-pixel minimum over
    every source, so one source that barely moved rebuilds the reference at any depth and
    the window teaches nothing, whatever the stereo partner adds. (Counting the partner as
    the nearest source declined every window of KITTI's rig, whose partner is 0.54 m away,
    below the shipped 0.7 m: benchmarks/RESULTS_adaptation.md.)"""
    centres = T_w_cam[:, :3, 3]
    n_src = model.config.num_views - 1
    out = []
    for t in range(len(T_w_cam)):
        views = [t] + select_sources(t, centres, n_src, model.sources.min_baseline)[0]
        if np.linalg.norm(centres[views[1:]] - centres[t], axis=1).min() >= min_parallax:
            out.append(views)
    return out


def adapt(model: AFNet, data: SequenceImages, cfg: AdaptConfig, out_dir: Path,
          identity: dict, progress: bool = True) -> AdaptationResult:
    """Fine-tune `model` in place on `data` (module docstring); weights and losses go to
    out_dir/adapted.pt. When that file holds an adaptation of the same identity (the
    checkpoint, the config, the data's digest), its weights are loaded instead."""
    from tqdm import tqdm

    path = Path(out_dir) / WEIGHTS_NAME
    key = hashlib.sha256(json.dumps({**identity, "adapt": cfg.model_dump(mode="json"),
                                     "data": data.digest()}, sort_keys=True).encode()).hexdigest()[:20]
    if path.is_file():
        stored = torch.load(path, map_location="cpu", weights_only=True)
        if stored.get("key") == key:
            model.load_state_dict(stored["state_dict"])
            r = stored["result"]
            return AdaptationResult(int(r["steps"]), float(r["seconds"]), list(r["losses"]), True,
                                    path, bool(r["stereo"]), str(r["stopped"]))
    device = next(model.parameters()).device
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    stereo = data.partner is not None and cfg.stereo
    min_parallax = model.sources.min_baseline if cfg.min_parallax_m is None else cfg.min_parallax_m
    windows = _windows(data.T_w_cam, model, min_parallax)
    if not windows:  # no parallax anywhere: the images cannot teach depth, the weights stay
        return AdaptationResult(0, 0.0, [], False, None, stereo, "no window with parallax")
    params = trainable(model, cfg.layers)
    for p in model.parameters():
        p.requires_grad_(False)
    for p in params:
        p.requires_grad_(True)
    opt = torch.optim.AdamW(params, lr=cfg.lr, weight_decay=0.0)
    K4 = torch.eye(4)
    K4[:3, :3] = torch.from_numpy(data.K).float()
    E_all = torch.from_numpy(np.linalg.inv(data.T_w_cam)).float()
    E_partner = torch.from_numpy(np.linalg.inv(data.T_w_partner)).float() if stereo else None
    model.eval()  # BatchNorm keeps its statistics; dropout-free network
    losses, t0, stopped = [], time.perf_counter(), "steps"
    bar = tqdm(range(cfg.steps), desc="adapt", unit="step", disable=not progress, dynamic_ncols=True)
    for step in bar:
        if cfg.max_minutes is not None and time.perf_counter() - t0 >= 60 * cfg.max_minutes:
            stopped = "max_minutes"
            break
        refs = rng.choice(len(windows), size=min(cfg.batch_size, len(windows)), replace=False)
        views = torch.tensor([windows[int(r)] for r in refs])                # (B, N)
        images01 = data.images[views].float().div_(255.0).to(device)          # (B, N, 3, H, W)
        E = E_all[views].to(device)
        K = K4.expand(len(refs), 4, 4).to(device)
        mean = torch.tensor(model.config.image_mean, device=device).view(1, 1, 3, 1, 1)
        std = torch.tensor(model.config.image_std, device=device).view(1, 1, 3, 1, 1)
        result = model((images01 - mean) / std, K, E)
        photo_images, photo_E = images01, E
        if stereo:
            pair = data.partner[views[:, 0]].float().div_(255.0).to(device)[:, None]
            photo_images = torch.cat([images01, pair], 1)
            photo_E = torch.cat([E, E_partner[views[:, 0]].to(device)[:, None]], 1)
        loss = sum(w * photometric_loss(photo_images, photo_E, K, d)
                   for w, d in ((cfg.single_weight, result.d_single),
                                (cfg.multi_weight, result.d_multi),
                                (cfg.fused_weight, result.d_fuse)) if w > 0)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(params, 1.0)
        opt.step()
        losses.append(float(loss.detach()))
        bar.set_postfix(loss=f"{losses[-1]:.4f}")
    bar.close()
    for p in model.parameters():
        p.requires_grad_(False)
    model.eval()
    result = AdaptationResult(len(losses), time.perf_counter() - t0, losses, False, path,
                              stereo, stopped)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp:
        torch.save({"key": key, "state_dict": model.state_dict(),
                    "result": {k: v for k, v in result.as_dict().items()
                               if k not in ("weights", "seconds_per_step")}}, tmp)
    return result
