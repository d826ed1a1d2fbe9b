"""`afmap synth`: generate a synthetic KITTI-layout sequence."""
from __future__ import annotations

from typing import Annotated, Literal, Optional

import typer

from afmap_core.atomic import write_json
from afmap_core.errors import ConfigError
from configs.loading import load, parse_settings
from configs.synth import SynthConfig, parse_size
from pipeline.cli import options
from pipeline.data.kitti_raw_writer import write_raw_drive
from pipeline.data.synth import generate_sequence
from pipeline.data.synth.generate import RECORD_NAME, synth_record

HELP = ("Render a procedural street (buildings, parked and moving cars, trees, poles, uneven "
        "ground) with KITTI's sensor rig: grey cams 0/1, colour cams 2/3, a 64-beam LiDAR, at "
        "10 Hz. Writes DIR/sequences/NAME/ (calib.txt, times.txt, image_0..3, velodyne, plus "
        "depth_2/3 and dynamic_2/3 ground truth and synth.json) and DIR/poses/NAME.txt. The "
        "same seed and options give byte-identical files; re-running a finished command does "
        "nothing; a folder holding another sequence is an error. The config is a synth config "
        "(configs/synth_*.yaml); --set (e.g. world.trees=0.2) and the options override its keys.")

Out = options.out("KITTI root to write (DIR/sequences/NAME, DIR/poses/NAME.txt); required "
                  "unless --print-config", required=False)
Name = Annotated[str, typer.Option(
    "--name", help="sequence name; with --layout raw the drive number")]
Layout = Annotated[Literal["odometry", "raw"], typer.Option(
    "--layout", help="odometry: DIR/sequences/NAME as above; raw: a KITTI raw drive "
                     "DIR/2011_09_26/2011_09_26_drive_NNNN_sync with calib_*.txt in the date "
                     "folder, timestamps and OXTS from the ground truth (no depth_2/3 or "
                     "dynamic_2/3: raw KITTI has no such folders)")]
Seed = Annotated[Optional[int], typer.Option("--seed", help="world seed (default: 0, or the config's)")]
Frames = Annotated[Optional[int], typer.Option(
    "--frames", help="number of frames at 10 Hz (default: 200)")]
Size = Annotated[Optional[str], typer.Option(
    "--size", metavar="WxH", help="image size, e.g. 1241x376 (KITTI, the default) or 640x192")]
Cameras = Annotated[Optional[str], typer.Option(
    "--cameras", metavar="LIST",
    help="comma-separated cameras to render, e.g. 2,3 (default: 0,1,2,3)")]
NoLidar = Annotated[bool, typer.Option("--no-lidar", help="do not render the LiDAR")]
MovingCars = Annotated[Optional[int], typer.Option(
    "--moving-cars", metavar="N", help="cars driving along the road")]


def register(app: typer.Typer) -> None:
    app.command("synth", help=HELP,
                epilog="example: afmap synth --seed 0 --frames 100 --size 640x192 --out data/synth",
                short_help="generate a synthetic KITTI-layout sequence")(options.deferred(command))


def effective_config(config: str | None, settings: list[str], *, seed: int | None = None,
                     frames: int | None = None, size: str | None = None,
                     cameras: str | None = None, no_lidar: bool = False,
                     moving_cars: int | None = None) -> SynthConfig:
    """The SynthConfig the options ask for (ConfigError naming the bad value otherwise)."""

    overrides: dict = parse_settings(settings)
    flags: dict = {"seed": seed, "frames": frames, "moving_cars": moving_cars}
    if size is not None:
        flags["width"], flags["height"] = parse_size(size)
    if cameras is not None:
        try:
            flags["cameras"] = [int(c) for c in cameras.split(",") if c.strip()]
        except ValueError:
            raise ConfigError(f"--cameras {cameras!r} does not parse; expected a "
                              "comma-separated list such as 2,3") from None
    if no_lidar:
        flags["lidar"] = False
    overrides.update({k: v for k, v in flags.items() if v is not None})
    return load(SynthConfig, config, overrides, source="command line")


def command(out: Out = None, name: Name = "00", layout: Layout = "odometry",
            config: options.Config = None, seed: Seed = None, frames: Frames = None,
            size: Size = None, cameras: Cameras = None, no_lidar: NoLidar = False,
            moving_cars: MovingCars = None, settings: options.Settings = [],  # noqa: B006
            print_config: options.PrintConfig = False, quiet: options.Quiet = False) -> int:
    cfg = effective_config(config, settings, seed=seed, frames=frames, size=size,
                           cameras=cameras, no_lidar=no_lidar, moving_cars=moving_cars)
    if print_config:
        return options.print_config(cfg)
    if not out:
        raise ConfigError("--out DIR is required: the KITTI root to write the sequence into")

    if layout == "raw":
        return _write_raw(cfg, out, name, progress=not quiet)
    seq = generate_sequence(cfg, out, name, progress=not quiet)
    print(f"wrote {seq.path} ({len(seq)} frames, cameras {list(seq.cameras)}, "
          f"lidar {'yes' if seq.has_lidar else 'no'}) and {seq.poses_path}")
    return 0


def _write_raw(cfg: SynthConfig, out: str, name: str, progress: bool) -> int:
    """Generate into a temporary odometry folder, write it as a raw drive, drop the temporary."""
    import json
    import tempfile
    from pathlib import Path

    if not name.isdigit() or int(name) > 9999:
        raise ConfigError(f"--name {name!r}: with --layout raw the name is the drive "
                          "number, 0..9999")
    date, drive = "2011_09_26", int(name)
    target = Path(out) / date / f"{date}_drive_{drive:04d}_sync"
    record = synth_record(cfg)
    if (target / RECORD_NAME).is_file() and json.loads((target / RECORD_NAME).read_text()) == record:
        print(f"{target} already holds this sequence; nothing to do")
        return 0
    Path(out).mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=out, prefix=".synth-odometry-") as tmp:
        seq = generate_sequence(cfg, tmp, "00", progress=progress)
        drive_seq = write_raw_drive(seq, out, date, drive, progress=progress)
    write_json(target / RECORD_NAME, record)
    print(f"wrote {drive_seq.path} ({len(drive_seq)} frames, cameras {list(drive_seq.cameras)}, "
          f"lidar {'yes' if drive_seq.has_lidar else 'no'}, OXTS "
          f"{'yes' if drive_seq.gt_poses is not None else 'no'}) and its calib files in "
          f"{drive_seq.date_dir}")
    return 0
