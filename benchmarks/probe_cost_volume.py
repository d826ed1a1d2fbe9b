"""Probe of the multi-view branch's geometric signal: depth from the cost volume alone.

For every frame of the given sequences, the checkpoint's matching features build the
plane-sweep cost volume (afnet.cost_volume.CostVolume) exactly as the network does, and
depth is read off it with no decoder:

- ``variance``: argmin over the D hypotheses of the feature variance averaged over
  channels (parameter-free: what matching alone says);
- ``learned``: argmin / argmax of the volume after the learned 3D reduction (the
  one-channel cost the decoder sees; its sign is learned, so both are printed), and
  its soft-argmax (softmax over the planes, expected log-depth: the read-out
  the matching stage trains, pipeline/training/matching_stage.py);
- ``image``: the same plane sweep (same planes, poses and warping code) on the RGB
  images themselves instead of learned features, the variance box-filtered over 3x3
  pixels, at 1/4 of the input size (the network's cost-volume grid), 1/2 and full
  size: what matching can resolve at each grid, and a check of the geometry; the
  ``masked`` rows take the variance over the views that see the point only (the model's
  ``visibility: masked``).

Both are scored against ground truth (dense synthetic depth, or LiDAR projected at the
network's size) per depth band, at the true poses, at pose noise delta 0.05 (the
paper's tab:Robust1 perturbation) and at ID (identity poses, sources replaced by the
reference), next to the network's multi-view and single-view outputs.

    .venv/bin/python benchmarks/probe_cost_volume.py --sequences synth:4000:40:320x96 synth:4001:40:320x96
    .venv/bin/python benchmarks/probe_cost_volume.py --poses kiss-icp --camera 2 \\
        --sequences ../shared/data/kitti_raw/2011_09_26/2011_09_26_drive_0000_sync

Prints a Markdown table; --json writes the figures.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from pipeline.evaluation.depth_bands import SETTINGS, band_metrics, bands_markdown, mean_bands  # noqa: E402


def image_sweep_depth(model, images: torch.Tensor, K: torch.Tensor, E: torch.Tensor, scale: int,
                      masked: bool = False) -> torch.Tensor:
    """Plane-sweep depth from the images alone at 1/scale of the input size.

    images (1, N, 3, H, W) normalised, K (1, 4, 4) at (H, W), E (1, N, 4, 4) -> (H, W)
    depth (nearest-upsampled): argmin over the model's planes of the 3x3 box-filtered
    per-pixel RGB variance over the views (with `masked`, over the views that see the
    point: afnet.cost_volume.masked_variance)."""
    from afnet.cost_volume import (grid_from_rays, masked_variance, source_rays, sources_seeing,
                                   variance_volume, warp_to_planes)
    from afnet.geometry import relative_poses, scale_intrinsics

    H, W = images.shape[-2:]
    x = F.avg_pool2d(images[0], scale) if scale > 1 else images[0]  # (N, 3, h, w)
    h, w = x.shape[-2:]
    Ks = scale_intrinsics(K, scale)[:, :3, :3].float()
    inv_K = torch.linalg.inv(Ks)
    T = relative_poses(E)
    depths = model.cost_volume.depths
    grids = [grid_from_rays(*source_rays(T[:, s - 1], Ks, inv_K, h, w), depths, h, w) for s in range(1, x.shape[0])]
    warped = [warp_to_planes(x[s:s + 1], g) for s, g in zip(range(1, x.shape[0]), grids)]
    if masked:
        seen = sources_seeing(grids).unsqueeze(1)  # (1, 1, D, h, w)
        var = masked_variance(x[:1].unsqueeze(2), warped, seen).mean(1)
    else:
        var = variance_volume(x[:1].unsqueeze(2), warped).mean(1)  # (1, D, h, w)
    var = F.avg_pool2d(var, 3, stride=1, padding=1)
    d = depths[var[0].argmin(0)][None, None]
    return F.interpolate(d, size=(H, W), mode="nearest")[0, 0]


def volume_depths(model, images: torch.Tensor, K: torch.Tensor, E: torch.Tensor) -> dict[str, torch.Tensor]:
    """images (1, N, 3, H, W) normalised, K (1, 4, 4), E (1, N, 4, 4) world-to-camera ->
    {name: (H, W) depth in metres} from the cost volume and the network's outputs."""
    cv = model.cost_volume
    captured = {}
    original = cv._reduce

    def capture(volume):
        captured["variance"] = volume.mean(1)[0]  # (D, h, w)
        out = original(volume)
        captured["learned"] = out[0, 0]  # (D, h, w)
        return out

    cv._reduce = capture
    try:
        result = model(images, K, E)
    finally:
        cv._reduce = original
    H, W = images.shape[-2:]
    bins = cv.depths

    def up(idx: torch.Tensor) -> torch.Tensor:
        d = bins[idx][None, None]
        return F.interpolate(d, size=(H, W), mode="nearest")[0, 0]

    return {
        "image sweep 1/4 size": image_sweep_depth(model, images, K, E, 4),
        "image sweep 1/2 size": image_sweep_depth(model, images, K, E, 2),
        "image sweep full size": image_sweep_depth(model, images, K, E, 1),
        "image sweep 1/4 size, masked": image_sweep_depth(model, images, K, E, 4, masked=True),
        "image sweep full size, masked": image_sweep_depth(model, images, K, E, 1, masked=True),
        "volume variance argmin": up(captured["variance"].argmin(0)),
        "volume learned argmin": up(captured["learned"].argmin(0)),
        "volume learned argmax": up(captured["learned"].argmax(0)),
        "volume learned soft-argmax": F.interpolate(
            torch.exp((captured["learned"].softmax(0) * torch.log(bins).view(-1, 1, 1)).sum(0))[None, None],
            size=(H, W), mode="nearest")[0, 0],
        "network d_multi": result.d_multi[0, 0],
        "network d_single": result.d_single[0, 0],
        "network d_fuse": result.d_fuse[0, 0],
    }


def sweep_depths(model, images: torch.Tensor, K: torch.Tensor, E: torch.Tensor) -> dict[str, torch.Tensor]:
    """The image-sweep rows of `volume_depths` alone (any input size; no network)."""
    out = {f"image sweep {name}": image_sweep_depth(model, images, K, E, scale)
           for name, scale in (("1/4 size", 4), ("1/2 size", 2), ("full size", 1))}
    for name, scale in (("1/4 size", 4), ("full size", 1)):
        out[f"image sweep {name}, masked"] = image_sweep_depth(model, images, K, E, scale, masked=True)
    return out


def probe(checkpoint: str, specs: list[str], poses: str, camera: int, every: int, seed: int,
          min_baseline: float | None = None, size: tuple[int, int] | None = None) -> dict:
    """Figures per setting and row. min_baseline overrides the model's source selection (AFNet.sources)
    (metres); a size (W, H) other than the model's gives the image-sweep rows only."""
    from afmap_core.geometry import resize_image
    from afnet.checkpoint import load_checkpoint
    from afnet.model import normalize_image
    from afnet.pose_noise import apply_setting, noise_signs
    from afnet.sequence import select_sources
    from pipeline.data.sequence_spec import open_sequence
    from pipeline.evaluation.ground_truth import ground_truth_depth, ground_truth_kind

    model, _ = load_checkpoint(checkpoint)
    model.eval()
    cfg = model.config
    sweep_only = size is not None and tuple(size) != (cfg.width, cfg.height)
    size = tuple(size) if size is not None else (cfg.width, cfg.height)
    baseline = model.sources.min_baseline if min_baseline is None else min_baseline
    rows: dict[str, dict[str, list]] = {s: {} for s in SETTINGS}
    for spec in specs:
        seq = open_sequence(spec, progress=False)
        if poses == "gt":
            if seq.gt_poses is None:
                raise SystemExit(f"{spec}: no ground-truth poses; use --poses kiss-icp")
            T_w_cam0 = seq.gt_poses
        else:
            from slam_adapters import get_pose_source
            T_w_cam0 = get_pose_source(poses).estimate(seq).poses
        T_w_cam = seq.calib.T_w_cam(T_w_cam0, camera)
        centres = T_w_cam[:, :3, 3]
        frames = list(range(0, len(seq), every))
        signs = noise_signs(len(frames), seed)
        for i, t in enumerate(frames):
            sources, _ = select_sources(t, centres, cfg.num_views - 1, baseline)
            views = [t] + list(sources)
            imgs, K = [], None
            for v in views:
                img, K = resize_image(seq.image(v, camera), seq.calib.K(camera), size)
                imgs.append(normalize_image(img))
            images = torch.stack(imgs)
            E = torch.from_numpy(np.linalg.inv(T_w_cam[views])).float()
            K4 = torch.eye(4)
            K4[:3, :3] = torch.from_numpy(K).float()
            gt = ground_truth_depth(seq, ground_truth_kind(seq, camera), t, camera, K, size)
            for s in SETTINGS:
                im_s, E_s = apply_setting(images, E, s, int(signs[i]))
                with torch.inference_mode():
                    depths = (sweep_depths if sweep_only else volume_depths)(model, im_s[None], K4[None], E_s[None])
                for name, d in depths.items():
                    rows[s].setdefault(name, []).append(band_metrics(d.numpy(), gt))
    return {s: {name: mean_bands(ms) for name, ms in by.items()} for s, by in rows.items()}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--checkpoint", default=str(REPO / "checkpoints" / "afnet_cpu.pt"))
    p.add_argument("--sequences", nargs="+", default=["synth:4000:40:320x96", "synth:4001:40:320x96"])
    p.add_argument("--poses", default="gt", help="gt (synthetic) or a pose source, e.g. kiss-icp")
    p.add_argument("--camera", type=int, default=2)
    p.add_argument("--every", type=int, default=2, help="every n-th frame")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--min-baseline", type=float, default=None,
                   help="source frames at least this many metres away (default: the model's own, AFNet.sources)")
    p.add_argument("--size", default=None, help="WxH of the images swept; other than the model's: sweep rows only")
    p.add_argument("--json", help="write the figures here")
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    t0 = time.time()
    size = tuple(int(v) for v in args.size.lower().split("x")) if args.size else None
    result = probe(args.checkpoint, args.sequences, args.poses, args.camera, args.every, args.seed,
                   args.min_baseline, size)
    print(f"checkpoint {args.checkpoint}; sequences {args.sequences}; poses {args.poses}; "
          f"every {args.every}th frame; min baseline {args.min_baseline}; size {args.size}; "
          f"{time.time() - t0:.0f} s")
    print(bands_markdown(result))
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
