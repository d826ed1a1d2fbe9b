"""`afmap noise-bench`: the paper's synthetic pose-noise benchmark."""
from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated, Optional

import typer

from configs.loading import load, parse_settings
from configs.noise_bench import NoiseBenchConfig
from pipeline.cli import options
from pipeline.data.sequence_spec import open_sequence
from pipeline.mapping.ray_workers import ray_options

HELP = ("Perturb the ground-truth relative poses of every frame's window (delta 0, 0.01, "
        "0.025, 0.05: half the samples 1+delta, half 1-delta; and ID: identity poses, sources "
        "replaced by the reference) and report AbsRel of fused, single-view and multi-view "
        "depth, with R-Rel = mean + std over the settings. Writes OUT/report.md, "
        "noise_bench.{csv,json}, and a plot. The config is a noise-bench config "
        "(configs/noise_bench.py: depth.*, protocol, every, seed); the flags override it.")

Out = options.out("report folder")
CheckpointFormat = Annotated[Optional[options.CheckpointFormat], typer.Option(
    "--checkpoint-format", help="format of --checkpoint (default: the config's, auto)")]
ProtocolName = NoiseBenchConfig.model_fields["protocol"].annotation
Protocol = Annotated[Optional[ProtocolName], typer.Option(
    "--protocol", help="evaluation protocol (default: the config's, afnet)")]
Every = Annotated[Optional[int], typer.Option(
    "--every", metavar="N", help="use every N-th frame (default: the config's, 1)")]
Seed = Annotated[Optional[int], typer.Option(
    "--seed", help="seed of the +delta / -delta halves (default: the config's, 0)")]


def register(app: typer.Typer) -> None:
    app.command("noise-bench", help=HELP,
                short_help="the paper's synthetic pose-noise benchmark")(options.deferred(command))


def effective_config(config: str | None, settings: list[str], **flags) -> NoiseBenchConfig:
    """The noise-bench config of --config and --set, the flags given (not None) on top."""
    over = parse_settings(settings)
    over.update({key: value for key, value in flags.items() if value is not None})
    return load(NoiseBenchConfig, config, over)


def command(sequences: options.SequenceList, out: Out, config: options.Config = None,
            checkpoint: options.Checkpoint = None, checkpoint_format: CheckpointFormat = None,
            camera: options.Camera = None, protocol: Protocol = None, every: Every = None,
            seed: Seed = None, settings: options.Settings = [],  # noqa: B006
            print_config: options.PrintConfig = False, quiet: options.Quiet = False,
            ray: options.Ray = False, address: options.Address = None,
            cpus_per_run: options.CpusPerRun = 1.0, gpus_per_run: options.GpusPerRun = 0.0,
            workers: options.Workers = None, retries: options.Retries = 1) -> int:
    cfg = effective_config(config, settings, **{
        "depth.checkpoint": checkpoint, "depth.checkpoint_format": checkpoint_format,
        "depth.camera": camera, "protocol": protocol, "every": every, "seed": seed})
    if print_config:
        return options.print_config(cfg)
    from afmap_core.device import resolve_device
    from afnet.checkpoint import load_depth_model
    from pipeline.experiments.noise_bench import run_noise_bench, run_noise_bench_on_ray
    from pipeline.reports.noise_bench import write_noise_report

    depth_cfg = cfg.depth
    ray_run = ray_options(ray=ray, address=address, cpus_per_run=cpus_per_run,
                          gpus_per_run=gpus_per_run, workers=workers, retries=retries)
    seqs = [open_sequence(s, progress=not quiet) for s in sequences]
    if ray_run is not None:  # one Ray task per sequence, the model loaded once per worker
        result = run_noise_bench_on_ray(depth_cfg, seqs, ray_run, protocol=cfg.protocol,
                                        seed=cfg.seed, every=cfg.every, progress=not quiet,
                                        compare_pose_correction=cfg.compare_pose_correction)
    else:
        model = load_depth_model(depth_cfg, resolve_device(depth_cfg.device))
        result = run_noise_bench(model, seqs, depth_cfg.camera, protocol=cfg.protocol,
                                 seed=cfg.seed, every=cfg.every, progress=not quiet,
                                 compare_pose_correction=cfg.compare_pose_correction)
    report = write_noise_report(Path(out), result, depth_cfg.checkpoint, cfg.protocol,
                                sys.argv)
    print(report.read_text())
    return 0
