"""Experiment (issue 17): can the multi-view branch's matching learn depth on its own?

Trains only what builds the cost volume -- the backbone, the matching features and
the cost volume's 3D reduction of an `afnet_cpu` model -- with a loss on the cost
volume itself, no decoder: the soft-argmax over the D log-spaced planes of the
reduced cost gives a log-depth per cell (1/4 resolution, or 1/2 with --matching-scale
2), scored by L1 against the ground truth's log-depth, plus a cross-entropy on the
plane nearest the ground truth. Then depth is read off the volume (soft-argmax and argmax) on held-out
synthetic worlds at true poses, pose noise delta 0.05 and ID, beside the image
sweep of benchmarks/probe_cost_volume.py (what matching can resolve with no
learning). This is the would-be first stage of a recipe whose decoder starts
from a volume that already carries depth.

    .venv/bin/python scripts/matching_stage.py --steps 1200 --out runs/matching_stage
    .venv/bin/python scripts/matching_stage.py --eval-only --out runs/matching_stage
    .venv/bin/python scripts/matching_stage.py --data-size 640x192 --crop 320x96 --seeds 1000-1011 \
        --eval-size 640x192 --out runs/matching_stage_crops   # 320x96 steps at 640x192's parallax
    .venv/bin/python scripts/matching_stage.py --steps 1200 --depth-planes inverse --matching-scale 2 \
        --out runs/matching_stage_half   # the cost volume at 1/2 resolution (160x48)

Writes model.pt (the whole AFNet, afnet.checkpoint format; only the matching part
trained), log.csv and eval.json under --out; resumes from last.pt.
"""
from __future__ import annotations

import argparse
import csv
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from afnet.geometry import relative_poses, scale_intrinsics  # noqa: E402
from afnet.loss import cell_centres, volume_terms  # noqa: E402
from afnet.model import AFNet  # noqa: E402
from configs.loading import load  # noqa: E402
from configs.model import ModelConfig  # noqa: E402
from configs.sources import SourceSelection  # noqa: E402


def cost_logits(model: AFNet, images: torch.Tensor, K: torch.Tensor, E: torch.Tensor) -> torch.Tensor:
    """images (B, N, 3, H, W) normalised, K (B, 4, 4), E (B, N, 4, 4) -> (B, D, H/4, W/4) logits
    over the planes (the reduced cost; a high value = this plane)."""
    N = images.shape[1]
    views = [model.encode(images[:, n]) for n in range(N)]
    sources = torch.stack([v.matching for v in views[1:]], 1)
    return model.cost_volume(views[0].matching, sources, relative_poses(E),
                             scale_intrinsics(K, model.config.matching_scale))


def volume_loss(logits: torch.Tensor, depth_q: torch.Tensor, log_bins: torch.Tensor, lo: float, hi: float
                ) -> tuple[torch.Tensor, torch.Tensor]:
    """(L1 of soft-argmax log-depth, cross-entropy on the nearest plane) over cells with lo <= d* <= hi."""
    gt = depth_q[:, 0]
    valid = (gt >= lo) & (gt <= hi)
    if not valid.any():
        z = logits.sum() * 0
        return z, z
    return volume_terms(logits, torch.log(gt.clamp(min=lo)), valid, log_bins)


def training_data(seeds: list[int], size: tuple[int, int], min_baseline: float):
    from pipeline.training.samples import WindowDataset, load_sequence
    from pipeline.training.training_data import synthetic_sequence

    seqs = []
    for seed in seeds:
        seq = synthetic_sequence(seed, 100, size, REPO / "cache" / "synth")
        for cam in (2, 3):
            seqs.append(load_sequence(seq, cam, size))
    return WindowDataset(seqs, 2, min_baseline)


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


def evaluate(model: AFNet, specs: list[str], every: int = 2) -> dict:
    """Per setting: AbsRel and delta<1.25 of soft-argmax and argmax depth from the volume
    (nearest-upsampled to the input size) against the dense ground truth, per depth band."""
    sys.path.insert(0, str(REPO / "benchmarks"))
    from afnet.model import normalize_image
    from afnet.pose_noise import apply_setting, noise_signs
    from afmap_core.geometry import resize_image
    from afnet.sequence import select_sources
    from pipeline.data.sequence_spec import open_sequence
    from pipeline.evaluation.ground_truth import ground_truth_depth, ground_truth_kind
    from probe_cost_volume import SETTINGS, band_metrics, mean_bands

    cfg = model.config
    size = (cfg.width, cfg.height)
    log_bins = torch.log(model.cost_volume.depths)
    rows: dict[str, dict[str, list]] = {s: {} for s in SETTINGS}
    model.eval()
    for spec in specs:
        seq = open_sequence(spec, progress=False)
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
                    logits = cost_logits(model, im_s[None], K4[None], E_s[None])[0]
                soft = torch.exp((logits.softmax(0) * log_bins.view(-1, 1, 1)).sum(0))
                hard = model.cost_volume.depths[logits.argmax(0)]
                for name, d in (("volume soft-argmax", soft), ("volume argmax", hard)):
                    up = F.interpolate(d[None, None], size=size[::-1], mode="nearest")[0, 0]
                    rows[s].setdefault(name, []).append(band_metrics(up.numpy(), gt))
    return {s: {name: mean_bands(ms) for name, ms in by.items()} for s, by in rows.items()}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default="runs/matching_stage")
    p.add_argument("--steps", type=int, default=1200)
    p.add_argument("--batch", type=int, default=4)
    p.add_argument("--lr", type=float, default=1e-3)
    p.add_argument("--ce-weight", type=float, default=0.1)
    p.add_argument("--min-baseline", type=float, default=0.7)
    p.add_argument("--max-depth", type=float, default=80.0)
    p.add_argument("--visibility", choices=("release", "masked"), default="release",
                   help="which sources the cost volume's variance takes (the model's visibility)")
    p.add_argument("--depth-planes", choices=("log", "inverse"), default="log",
                   help="spacing of the cost volume's planes (the model's depth_planes)")
    p.add_argument("--matching-scale", type=int, choices=(4, 2), default=4,
                   help="resolution of the matching feature and the cost volume, 1/n of the input")
    p.add_argument("--init", help="start from this checkpoint's weights (default: from scratch)")
    p.add_argument("--seeds", default="1000-1023")
    p.add_argument("--eval-only", action="store_true")
    p.add_argument("--data-size", default="320x96", help="WxH of the training frames")
    p.add_argument("--crop", default=None, help="WxH random crops of them per step (default: whole frames)")
    p.add_argument("--eval-size", default="320x96", help="WxH of the held-out frames scored")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--seed", type=int, default=0,
                   help="the weights' initialisation and the batches drawn (0: as every run before)")
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    base = load(ModelConfig, REPO / "configs" / "afnet_cpu.yaml")
    cfg = base.model_copy(update={"max_depth": args.max_depth, "depth_planes": args.depth_planes,
                                  "matching_scale": args.matching_scale,
                                  "visibility": args.visibility})
    model = AFNet(cfg, SourceSelection(min_baseline=args.min_baseline))
    if args.init:
        from afnet.checkpoint import load_checkpoint
        init, _ = load_checkpoint(args.init)
        model.load_state_dict(init.state_dict(), strict=False)
    params = (list(model.backbone.parameters()) + list(model.matching.parameters())
              + list(model.cost_volume.parameters()))
    opt = torch.optim.AdamW(params, lr=args.lr, weight_decay=1e-2)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=args.lr, total_steps=max(args.steps, 1), pct_start=0.1)
    start = 0
    wall_before = 0.0  # seconds of training before this process (a resumed run)
    last = out / "last.pt"
    if last.exists():
        state = torch.load(last, weights_only=True)
        model.load_state_dict(state["model"])
        opt.load_state_dict(state["opt"])
        sched.load_state_dict(state["sched"])
        start = state["step"]
        wall_before = float(state.get("wall_s", 0.0))
    t0 = time.time()
    if not args.eval_only and start < args.steps:
        a, b = (int(v) for v in args.seeds.split("-"))
        data_size = tuple(int(v) for v in args.data_size.split("x"))
        crop = tuple(int(v) for v in args.crop.split("x")) if args.crop else None
        data = training_data(list(range(a, b + 1)), data_size, args.min_baseline)
        log_bins = torch.log(model.cost_volume.depths)
        mean = torch.tensor(cfg.image_mean).view(1, 1, 3, 1, 1)
        std = torch.tensor(cfg.image_std).view(1, 1, 3, 1, 1)
        model.train()
        with open(out / "log.csv", "a", newline="") as fh:
            log = csv.writer(fh)
            for step in range(start, args.steps):
                # One generator per step, so that a resumed run draws the same batches.
                rng_step = np.random.default_rng(step if args.seed == 0 else [args.seed, step])
                idx = rng_step.integers(0, len(data), args.batch)
                batch = [data[int(i)] for i in idx]
                images = torch.stack([b["images"] for b in batch]).float().div_(255.0)
                images = images * (0.8 + 0.4 * torch.rand(images.shape[0], 1, 1, 1, 1))  # exposure
                images = (images.clamp(0, 1) - mean) / std
                K = torch.stack([b["K"] for b in batch])
                E = torch.stack([b["extrinsics"] for b in batch])
                depth = torch.stack([b["depth"] for b in batch])
                if crop is not None:
                    images, depth, K = random_crop(images, depth, K, crop, rng_step)
                logits = cost_logits(model, images, K, E)
                l1, ce = volume_loss(logits, cell_centres(depth, cfg.matching_scale), log_bins,
                                     cfg.min_depth, cfg.max_depth)
                loss = l1 + args.ce_weight * ce
                opt.zero_grad(set_to_none=True)
                loss.backward()
                torch.nn.utils.clip_grad_norm_(params, 5.0)
                opt.step()
                sched.step()
                log.writerow([step, f"{float(l1):.4f}", f"{float(ce):.4f}", f"{time.time() - t0:.1f}"])
                if (step + 1) % 50 == 0 or step + 1 == args.steps:
                    fh.flush()
                    print(f"step {step + 1}: log-L1 {float(l1):.3f} CE {float(ce):.3f} "
                          f"{(time.time() - t0) / (step + 1 - start):.2f} s/step", flush=True)
                    tmp = out / "last.pt.tmp"
                    torch.save({"model": model.state_dict(), "opt": opt.state_dict(),
                                "sched": sched.state_dict(), "step": step + 1,
                                "wall_s": wall_before + time.time() - t0}, tmp)
                    tmp.replace(last)
        print(f"trained {args.steps - start} steps in {time.time() - t0:.0f} s")
    from afnet.checkpoint import save_checkpoint
    # What a later run's init_from reads of this one (its steps and wall time, so that the
    # training time of a checkpoint built on it counts this stage too).
    saved = torch.load(last, weights_only=True) if last.exists() else {}
    wall = float(saved.get("wall_s", 0.0))
    summary = {"finished": int(saved.get("step", 0)) >= args.steps, "steps": int(saved.get("step", 0)),
               "wall_time_s": wall,
               "total_training_s": wall, "stage": "matching (scripts/matching_stage.py)"}
    save_checkpoint(model, out / "model.pt", {"matching_stage": vars(args), "train_summary": summary})
    ew, eh = (int(v) for v in args.eval_size.split("x"))
    if (ew, eh) != (cfg.width, cfg.height):
        model.config = cfg.model_copy(update={"width": ew, "height": eh})
    result = evaluate(model, [f"synth:4000:40:{ew}x{eh}", f"synth:4001:40:{ew}x{eh}"])
    (out / "eval.json").write_text(json.dumps(result, indent=1))
    from probe_cost_volume import markdown
    print(markdown(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
