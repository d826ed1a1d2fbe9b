"""The options the `afmap` commands share, declared once as typed (typer) parameters.

A command's signature says `config: options.Config = None`, `settings: options.Settings
= []`, `quiet: options.Quiet = False` and so on, so every command spells them, parses
them and explains them the same way:

  --config YAML        the command's config file (the keys --print-config shows)
  --set KEY=VALUE ...  dotted overrides of that config, values as YAML (tsdf.voxel_size=0.05)
  --print-config       print the effective config as YAML (loadable with --config) and exit
  --quiet              no progress bars
  --poses SOURCE       pose source: gt, orb-stereo, orb-mono, kiss-icp or file:PATH
  --sequence SEQ       sequence folder, KITTI raw drive or synth:SEED[:FRAMES[:WxH]]
  --out PATH           where the command writes (its help says what)

Options that take several values (`--set a=1 b=2`, `--sequences A B`) are typer lists;
`pipeline.cli.main` lets several values follow one flag, as they always have.
"""
from __future__ import annotations

import functools
import sys
from typing import Annotated, Callable, Literal, Optional

import typer
import yaml
from pydantic import BaseModel

from configs.poses import OPTION_MODELS
from configs.run import DepthStageConfig

#: Pose-source names (configs.poses' option models, plus gt, which has none).
POSE_SOURCE_NAMES: tuple[str, ...] = ("gt", *OPTION_MODELS)
POSE_SOURCE_METAVAR = "|".join(n if n != "file" else "file:PATH" for n in POSE_SOURCE_NAMES)
#: The choice sets of the run config, as the CLI's types.
Fusion = DepthStageConfig.model_fields["fusion"].annotation
CheckpointFormat = DepthStageConfig.model_fields["checkpoint_format"].annotation

#: Old spellings still accepted (not in --help): {command or "*": {old: new}}.
DEPRECATED_ALIASES: dict[str, dict[str, str]] = {
    "*": {"--no-progress": "--quiet"},
    "poses": {"--source": "--poses"},
}


def pose_source(value: str) -> str:
    """A pose-source spec from the command line (typer's parser for --poses)."""
    name, sep, arg = value.partition(":")
    if name not in POSE_SOURCE_NAMES or (name == "file") != bool(sep):
        raise typer.BadParameter(f"{value!r}: expected one of {POSE_SOURCE_METAVAR}")
    if name == "file" and not arg:
        raise typer.BadParameter("file: needs a path, e.g. file:results/00.txt")
    return value


# ---------------------------------------------------------------- the shared options
Config = Annotated[Optional[str], typer.Option(
    "--config", metavar="YAML",
    help="the command's config as YAML (the keys --print-config shows); --set and the flags "
         "override its values")]
Settings = Annotated[list[str], typer.Option(
    "--set", metavar="KEY=VALUE",
    help="override a config value by its dotted key, e.g. tsdf.voxel_size=0.05; the value is "
         "YAML (true, 3, [2,3]); several may follow one --set")]
PrintConfig = Annotated[bool, typer.Option(
    "--print-config", help="print the effective config as YAML (loadable with --config) and exit")]
Quiet = Annotated[bool, typer.Option("--quiet", help="no progress bars")]
Adapt = Annotated[bool, typer.Option(
    "--adapt", help="fine-tune the network on this sequence's own images under the run's poses "
                    "before predicting (self-supervised; adapt.* in the config: steps, "
                    "max_minutes, lr, layers, the losses' weights)")]
Poses = Annotated[Optional[str], typer.Option(
    "--poses", metavar=POSE_SOURCE_METAVAR, parser=pose_source,
    help="pose source (default: the config's, gt)")]
PoseList = Annotated[list[str], typer.Option(
    "--poses", metavar=POSE_SOURCE_METAVAR, parser=pose_source,
    help="pose sources; several may follow one --poses")]
def _sequence_option():
    return typer.Option("--sequence", metavar="SEQ",
                        help="sequence folder <root>/sequences/NN, KITTI raw drive folder "
                             "<date>/<date>_drive_NNNN_sync, or synth:SEED[:FRAMES[:WxH]]")


Sequence = Annotated[str, _sequence_option()]
#: --sequence where another input can stand in for it (`afmap depth --images`).
SequenceOrNone = Annotated[Optional[str], _sequence_option()]
SequenceList = Annotated[list[str], typer.Option(
    "--sequences", "--sequence", metavar="SEQ",
    help="sequence folders, KITTI raw drives or synth:SEED[:FRAMES[:WxH]] specs; several "
         "may follow one --sequences")]
Checkpoint = Annotated[Optional[str], typer.Option(
    "--checkpoint", metavar="FILE", help="AFNet checkpoint (default: the shipped one)")]
Camera = Annotated[Optional[int], typer.Option(
    "--camera", metavar="N", help="camera fed to the network (default: the config's, 2)")]
FusionOption = Annotated[Optional[Fusion], typer.Option(
    "--fusion", help="fusion of the two branches (default: the checkpoint's own)")]
PosesConfig = Annotated[Optional[str], typer.Option(
    "--poses-config", metavar="YAML",
    help="pose-source options: a YAML file, or the YAML itself, e.g. 'deskew: true' or "
         "'orb-mono: {camera: 2}' (see below)")]


# Ray (afmap table --ray, batch, noise-bench --ray; pipeline.mapping.ray_workers.ray_options reads them)
Ray = Annotated[bool, typer.Option(
    "--ray", help="run on Ray (a local Ray in this process unless --address or RAY_ADDRESS "
                  "names a cluster); one Ray task per run")]
Address = Annotated[Optional[str], typer.Option(
    "--address", metavar="HOST:PORT",
    help="an existing Ray cluster, HOST:PORT of its head (implies --ray; default: RAY_ADDRESS, "
         "else a local Ray)")]
CpusPerRun = Annotated[float, typer.Option(
    "--cpus-per-run", metavar="N", help="CPUs Ray reserves for each run; torch uses that many threads")]
GpusPerRun = Annotated[float, typer.Option(
    "--gpus-per-run", metavar="N", help="GPUs Ray reserves for each run (0.5 puts two runs on a GPU)")]
Workers = Annotated[Optional[int], typer.Option(
    "--workers", metavar="N",
    help="local Ray only: runs at once (default: this machine's CPUs / --cpus-per-run)")]
Retries = Annotated[int, typer.Option(
    "--retries", metavar="N", help="reruns of a run whose worker process died (the rerun resumes from the "
                      "run's last finished frame)")]


def out(help: str, required: bool = True):
    """--out, with what this command writes there."""
    return Annotated[str if required else Optional[str],
                     typer.Option("--out", metavar="PATH", help=help)]


POSE_OPTIONS_HELP = (
    "Pose-source options (the fields of each source's model in configs/poses.py): "
    "--set poses.KEY=VALUE sets KEY on the pose source(s) that have it, "
    "poses.SOURCE.KEY=VALUE on that source only, e.g. poses.deskew=true "
    "poses.kitti_scan_correction=true (kiss-icp), poses.camera=2 poses.scale_policy=none "
    "(orb-mono), poses.orb-stereo.cameras=[2,3]; --poses-config FILE holds the same as YAML "
    "(deskew: true, or kiss-icp: {deskew: true}), and --poses-config 'deskew: true' gives "
    "that YAML inline. --print-config shows every option.")


# ---------------------------------------------------------------- helpers
Precision = Annotated[Optional[Literal["fp32", "bf16", "fp16"]], typer.Option(
    "--precision", help="the network in fp32, or under autocast in bf16 (CPU or CUDA) or fp16 "
                        "(CUDA); the run config's depth.precision")]


def config_yaml(cfg: BaseModel | dict) -> str:
    """The effective config as --print-config prints it (and --config reads it back)."""
    data = cfg.model_dump(mode="json") if isinstance(cfg, BaseModel) else cfg
    return yaml.safe_dump(data, sort_keys=False)


def print_config(cfg: BaseModel | dict) -> int:
    sys.stdout.write(config_yaml(cfg))
    return 0


class CommandRun:
    """A command bound to its parsed arguments, called by `pipeline.cli.main` once the whole
    line has parsed (so errors, Ctrl-C and exit codes are reported the same way for every
    command: click turns a Ctrl-C inside its own `main` into Abort)."""

    def __init__(self, command: Callable[..., int], params: dict):
        self.command, self.params = command, params

    def __call__(self) -> int:
        return self.command(**self.params)


def deferred(command: Callable[..., int]) -> Callable[..., CommandRun]:
    """What typer registers for the typed command function `command`: the same signature (typer
    reads it through `__wrapped__`), and a call that binds the arguments into a CommandRun
    instead of running the command."""

    @functools.wraps(command)
    def bind(**params) -> CommandRun:
        return CommandRun(command, params)

    return bind


__all__ = ["Config", "Settings", "PrintConfig", "Quiet", "Poses", "PoseList", "Sequence",
           "SequenceOrNone", "SequenceList", "Adapt", "Checkpoint", "Camera", "FusionOption", "PosesConfig",
           "Precision", "out",
           "print_config", "config_yaml", "deferred", "CommandRun"]
