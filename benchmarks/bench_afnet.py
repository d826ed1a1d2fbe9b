"""Per-frame time and GFLOPs of the AFNet network, with and without feature reuse.

The question it answers: how fast is the network alone (random weights, any preset, fusion
or input size), which of its paths is faster, and how far is it from its FLOP floor on this
CPU. The whole per-frame depth stage of the shipped checkpoint (the sequence estimator at
each inference size, the output and the evaluation after it, and the accuracy each size
gives) is benchmarks/bench_depth.py's question.

For each configuration it times one frame of a sequence three ways:

- reuse:    encode the new frame only, then decode the window from cached
            features (what `afnet.sequence.SequenceDepthEstimator` does per frame);
- window:   `AFNet.forward` on the window, all three images encoded;
- release:  like window, but with the released code's cost-volume path (full
            repeated volumes, per-plane matmuls, no chunking), our stand-in for
            the authors' code on this machine (official configuration only).

FLOPs are counted with torch.utils.flop_counter.FlopCounterMode (convolutions
and matmuls; element-wise work is not counted). Achieved GFLOP/s is compared
against the fp32 matmul peak measured here (benchmarks/peak.py: best of a few 2048^3
sgemms, which on shared cores varies with the neighbours' load) and against the 83 GFLOP/s
figure quoted for this machine. Timings are the minimum over repeats (the least
disturbed run) with the median beside it.

Usage:
    .venv/bin/python benchmarks/bench_afnet.py                    # official + small
    .venv/bin/python benchmarks/bench_afnet.py --configs small --repeats 5
    .venv/bin/python benchmarks/bench_afnet.py --configs cpu --fusions af guided --repeats 5
"""
from __future__ import annotations

import argparse
import copy
import statistics
import sys
import time
import types
from pathlib import Path

import torch
import torch.nn.functional as F
from torch.utils.flop_counter import FlopCounterMode
from tqdm import tqdm

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from afnet.model import AFNet  # noqa: E402
from afnet.synthetic import synthetic_window  # noqa: E402
from benchmarks.peak import matmul_peak_gflops  # noqa: E402
from configs.model import load_preset  # noqa: E402

QUOTED_PEAK_GFLOPS = 83.0
QUOTED_RELEASE_SECONDS = 11.4


def _release_homo_warping(src, T_ref2src, depth_values, inv_K):
    """The released homo_warping, op for op (inputs float32)."""
    B, C, h, w = src.shape
    D = depth_values.shape[1]
    inv_k_33 = inv_K[:, :3, :3]
    rot, trans = T_ref2src[:, :3, :3], T_ref2src[:, :3, 3:4]
    y, x = torch.meshgrid(torch.arange(h, dtype=torch.float32), torch.arange(w, dtype=torch.float32), indexing="ij")
    xyz = torch.stack((x.reshape(-1), y.reshape(-1), torch.ones(h * w))).unsqueeze(0).repeat(B, 1, 1)
    xyz = torch.matmul(inv_k_33, xyz)
    depth_xyz = (xyz.unsqueeze(2).repeat(1, 1, D, 1) * depth_values.view(B, 1, D, -1)).permute(0, 2, 1, 3)
    rot_depth_xyz = torch.matmul(rot.unsqueeze(1).repeat(1, D, 1, 1), depth_xyz) + trans.unsqueeze(1)
    proj_xyz = torch.matmul(torch.inverse(inv_k_33).unsqueeze(1).repeat(1, D, 1, 1), rot_depth_xyz).permute(0, 2, 1, 3)
    proj_xy = proj_xyz[:, :2] / proj_xyz[:, 2:3]
    px = proj_xy[:, 0] / ((w - 1) / 2.0) - 1
    py = proj_xy[:, 1] / ((h - 1) / 2.0) - 1
    px[(px > 1) + (px < -1)] = 2
    py[(py > 1) + (py < -1)] = 2
    grid = torch.stack((px, py), dim=3)
    out = F.grid_sample(src, grid.view(B, D * h, w, 2), mode="bilinear", padding_mode="zeros", align_corners=True)
    return out.view(B, C, D, h, w)


def _release_cost_volume(self, ref, sources, T_src_ref, K):
    """CostVolume.forward as the release computes it (bound onto our module for timing)."""
    B, C, h, w = ref.shape
    D, n = self.depths.shape[0], sources.shape[1] + 1
    inv_K = torch.linalg.inv(K.double()).float()
    depth_values = self.depths[None, :, None, None].repeat(B, 1, h, w)
    ref_volume = ref.unsqueeze(2).repeat(1, 1, D, 1, 1)
    volume_sum, volume_sq_sum = ref_volume, ref_volume ** 2
    for s in range(sources.shape[1]):
        warped = _release_homo_warping(sources[:, s], T_src_ref[:, s].float(), depth_values, inv_K)
        volume_sum += warped
        volume_sq_sum += warped.pow_(2)
    variance = volume_sq_sum.div_(n).sub_(volume_sum.div_(n).pow_(2))
    return self.reduce(variance).squeeze(1)


def count_gflops(fn) -> float:
    counter = FlopCounterMode(display=False)
    with counter:
        fn()
    return counter.get_total_flops() / 1e9


def time_interleaved(paths: dict, repeats: int, label: str) -> dict[str, list[tuple[float, float]]]:
    """Time each path ``repeats`` times, round-robin, so bursts of load on the
    shared cores hit all paths alike; one warm-up call each first."""
    for fn in paths.values():
        fn()  # primitive creation, first-touch allocations
    times: dict[str, list[tuple[float, float]]] = {name: [] for name in paths}
    for _ in tqdm(range(repeats), desc=label, leave=False, file=sys.stderr):
        for name, fn in paths.items():
            t, cpu = time.perf_counter(), time.process_time()
            fn()
            wall = time.perf_counter() - t
            # Cores this process got on average (ideal: torch's thread count).
            times[name].append((wall, (time.process_time() - cpu) / wall))
    return times


def bench_config(name: str, repeats: int, size: tuple[int, int] | None, with_release: bool,
                 fusion: str | None = None) -> dict:
    config = load_preset(name)
    if fusion:
        config = config.model_copy(update={"fusion": fusion})
    height, width = size or (config.height, config.width)
    model = AFNet(config).eval()
    images, K, E = synthetic_window(height, width)
    out = {"config": name + (f" ({fusion} fusion)" if fusion else ""), "backbone": config.backbone,
           "size": f"{height}x{width}",
           "params_M": sum(p.numel() for p in model.parameters()) / 1e6}
    with torch.inference_mode():
        feats = model.encode(images[0])
        views = [feats.select(i) for i in range(3)]

        def reuse_step():
            model.encode(images[0, :1])  # the newly read frame; its neighbours come from the cache
            return model.forward_with_features(images, K, E, views)

        def window_step():
            return model(images, K, E)

        out["gflop_encode"] = count_gflops(lambda: model.encode(images[0, :1]))
        out["gflop_decode"] = count_gflops(lambda: model.forward_with_features(images, K, E, views))
        out["gflop_reuse"] = out["gflop_encode"] + out["gflop_decode"]
        out["gflop_window"] = 3 * out["gflop_encode"] + out["gflop_decode"]
        # Outputs from features encoded one frame at a time (as a sequence does)
        # against the window's batched encode.
        single = [model.encode(images[0, i:i + 1]) for i in range(3)]
        diff = (model.forward_with_features(images, K, E, single).d_fuse - window_step().d_fuse).abs().max().item()
        out["reuse_vs_window_max_diff_m"] = diff
        paths = {"reuse": reuse_step, "window": window_step}
        if with_release:
            release = copy.copy(model.cost_volume)
            release.forward = types.MethodType(_release_cost_volume, release)

            def release_step():
                ours, model.cost_volume = model.cost_volume, release
                try:
                    return model(images, K, E)
                finally:
                    model.cost_volume = ours

            paths["release"] = release_step
        for path, times in time_interleaved(paths, repeats, name).items():
            out[f"t_{path}"] = times
    return out


def report(results: list[dict], peak: float, argv: list[str]) -> str:
    lines = [f"Command: `.venv/bin/python benchmarks/bench_afnet.py {' '.join(argv)}`".rstrip(),
             f"Threads: {torch.get_num_threads()}, torch {torch.__version__}; measured fp32 sgemm peak "
             f"{peak:.0f} GFLOP/s (quoted for this machine: {QUOTED_PEAK_GFLOPS:.0f}).",
             "",
             "| config | input | params | path | GFLOP/frame | s/frame min (median) | cores used | GFLOP/s "
             "| % measured peak | floor s @measured / @83 | x vs 11.4 s |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in results:
        for path, gflop_key in (("reuse", "gflop_reuse"), ("window", "gflop_window"), ("release", "gflop_window")):
            key = f"t_{path}"
            if key not in r:
                continue
            walls = [wall for wall, _ in r[key]]
            t_min, t_med = min(walls), statistics.median(walls)
            cores = r[key][walls.index(t_min)][1]
            g = r[gflop_key]
            # The quoted 11.4 s is the released (ConvNeXt) model's; other configs are not comparable.
            versus = f"{QUOTED_RELEASE_SECONDS / t_min:.1f}" if r["config"] == "official" else "-"
            lines.append(
                f"| {r['config']} ({r['backbone']}) | {r['size']} | {r['params_M']:.2f} M | {path} | {g:.1f} | "
                f"{t_min:.2f} ({t_med:.2f}) | {cores:.2f} | {g / t_min:.0f} | {100 * g / t_min / peak:.0f}% | "
                f"{g / peak:.2f} / {g / QUOTED_PEAK_GFLOPS:.2f} | {versus} |")
        lines.append("")
    for r in results:
        lines.append(f"- {r['config']}: encode {r['gflop_encode']:.1f} GFLOP/image, decode {r['gflop_decode']:.1f} "
                     f"GFLOP/window; reuse saves {r['gflop_window'] - r['gflop_reuse']:.1f} GFLOP/frame; "
                     f"d_fuse from single-frame encodes vs window max |diff| {r['reuse_vs_window_max_diff_m']:.2g} m")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    parser.add_argument("--configs", nargs="+", default=["official", "small"],
                        help="presets from configs/afnet_<name>.yaml (default: official small)")
    parser.add_argument("--repeats", type=int, default=3, help="timed runs per path after one warm-up (default 3)")
    parser.add_argument("--size", type=int, nargs=2, metavar=("H", "W"),
                        help="input size for every config (default: each config's height x width)")
    parser.add_argument("--no-release", action="store_true", help="skip the release-style baseline")
    parser.add_argument("--fusions", nargs="+", default=[None], metavar="FUSION",
                        help="fusion modules to time each config with (af guided rule none; "
                             "default: each preset's own)")
    args = parser.parse_args(argv)
    peak = matmul_peak_gflops()
    results = [bench_config(name, args.repeats, tuple(args.size) if args.size else None,
                            with_release=(name == "official" and not args.no_release), fusion=fusion)
               for name in args.configs for fusion in args.fusions]
    peak = max(peak, matmul_peak_gflops())
    print(report(results, peak, sys.argv[1:] if argv is None else argv))


if __name__ == "__main__":
    main()
