"""`afmap noise-bench`: the paper's synthetic pose-noise benchmark."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from configs.run import DepthStageConfig
from pipeline.data.sequence_spec import open_sequence
from pipeline.mapping.batch import add_ray_arguments, ray_options


def register(sub) -> None:
    p = sub.add_parser(
        "noise-bench", help="the paper's synthetic pose-noise benchmark",
        description="Perturb the ground-truth relative poses of every frame's window "
                    "(delta 0, 0.01, 0.025, 0.05: half the samples 1+delta, half 1-delta; and "
                    "ID: identity poses, sources replaced by the reference) and report AbsRel "
                    "of fused, single-view and multi-view depth, with R-Rel = mean + std over "
                    "the settings. Writes OUT/report.md, noise_bench.{csv,json}, and a plot.")
    p.add_argument("--sequences", nargs="+", required=True,
                   help="sequence folders or synth:SEED[:FRAMES[:WxH]] specs")
    p.add_argument("--out", required=True, help="report folder")
    p.add_argument("--checkpoint", default=None, help="AFNet checkpoint (default: shipped)")
    p.add_argument("--checkpoint-format", default="auto", choices=["auto", "afmap", "official"])
    p.add_argument("--camera", type=int, default=2)
    p.add_argument("--protocol", default="afnet", choices=["afnet", "kitti"])
    p.add_argument("--every", type=int, default=1, help="use every N-th frame")
    p.add_argument("--seed", type=int, default=0, help="seed of the +delta / -delta halves")
    p.add_argument("--quiet", action="store_true")

    add_ray_arguments(p)  # --ray / --address: one Ray task per sequence (pipeline/mapping/batch.py)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from afmap_core.device import resolve_device
    from pipeline.experiments.noise_bench import run_noise_bench, run_noise_bench_on_ray
    from afnet.checkpoint import load_depth_model
    from pipeline.reports.noise_bench import write_noise_report

    depth_cfg = DepthStageConfig(camera=args.camera, checkpoint_format=args.checkpoint_format,
                                 **({"checkpoint": args.checkpoint} if args.checkpoint else {}))
    ray = ray_options(args)
    seqs = [open_sequence(s, progress=not args.quiet) for s in args.sequences]
    if ray is not None:  # one Ray task per sequence, the model loaded once per worker
        result = run_noise_bench_on_ray(depth_cfg, seqs, ray, protocol=args.protocol,
                                        seed=args.seed, every=args.every,
                                        progress=not args.quiet)
    else:
        model = load_depth_model(depth_cfg, resolve_device("auto"))
        result = run_noise_bench(model, seqs, args.camera, protocol=args.protocol,
                                 seed=args.seed, every=args.every, progress=not args.quiet)
    report = write_noise_report(Path(args.out), result, depth_cfg.checkpoint, args.protocol,
                                sys.argv)
    print(report.read_text())
    return 0
