"""`afmap synth`: generate a synthetic KITTI-layout sequence."""
from __future__ import annotations

import argparse
import sys

from afmap_core.atomic import write_json
from afmap_core.errors import ConfigError
from configs.synth import load_synth_config, make_synth_config, parse_size, synth_config_to_yaml
from pipeline.data.kitti_raw_writer import write_raw_drive
from pipeline.data.synth import generate_sequence
from pipeline.data.synth.generate import RECORD_NAME, synth_record


def register(sub) -> None:
    p = sub.add_parser(
        "synth", help="generate a synthetic KITTI-layout sequence",
        description="Render a procedural street (buildings, parked and moving cars, trees, "
                    "poles, uneven ground) with KITTI's sensor rig: grey cams 0/1, colour cams "
                    "2/3, a 64-beam LiDAR, at 10 Hz. Writes DIR/sequences/NAME/ "
                    "(calib.txt, times.txt, image_0..3, velodyne, plus depth_2/3 and "
                    "dynamic_2/3 ground truth and synth.json) and DIR/poses/NAME.txt. The same "
                    "seed and options give byte-identical files; re-running a finished "
                    "command does nothing; a folder holding another sequence is an error.",
        epilog="example: afmap synth --seed 0 --frames 100 --size 640x192 --out data/synth")
    p.add_argument("--out", metavar="DIR",
                   help="KITTI root to write (DIR/sequences/NAME, DIR/poses/NAME.txt); "
                        "required unless --print-config")
    p.add_argument("--name", default="00",
                   help="sequence name (default: 00); with --layout raw the drive number")
    p.add_argument("--layout", choices=["odometry", "raw"], default="odometry",
                   help="odometry (default): DIR/sequences/NAME as above; raw: a KITTI raw "
                        "drive DIR/2011_09_26/2011_09_26_drive_NNNN_sync with calib_*.txt in "
                        "the date folder, timestamps and OXTS from the ground truth (no "
                        "depth_2/3 or dynamic_2/3: raw KITTI has no such folders)")
    p.add_argument("--config", metavar="YAML",
                   help="a synth config, e.g. configs/synth_demo.yaml; the options below "
                        "override its keys")
    p.add_argument("--seed", type=int, help="world seed (default: 0, or the config's)")
    p.add_argument("--frames", type=int, help="number of frames at 10 Hz (default: 200)")
    p.add_argument("--size", metavar="WxH",
                   help="image size, e.g. 1241x376 (KITTI, the default) or 640x192")
    p.add_argument("--cameras", metavar="LIST",
                   help="comma-separated cameras to render, e.g. 2,3 (default: 0,1,2,3)")
    p.add_argument("--no-lidar", action="store_true", help="do not render the LiDAR")
    p.add_argument("--moving-cars", type=int, metavar="N", help="cars driving along the road")
    p.add_argument("--print-config", action="store_true",
                   help="print the effective config as YAML and exit")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def effective_config(args: argparse.Namespace):
    """The SynthConfig the arguments ask for (ConfigError naming the bad value otherwise)."""

    overrides: dict = {"seed": args.seed, "frames": args.frames,
                       "moving_cars": args.moving_cars}
    if args.size is not None:
        overrides["width"], overrides["height"] = parse_size(args.size)
    if args.cameras is not None:
        try:
            overrides["cameras"] = [int(c) for c in args.cameras.split(",") if c.strip()]
        except ValueError:
            raise ConfigError(f"--cameras {args.cameras!r} does not parse; expected a "
                              "comma-separated list such as 2,3") from None
    if args.no_lidar:
        overrides["lidar"] = False
    overrides = {k: v for k, v in overrides.items() if v is not None}
    if args.config:
        return load_synth_config(args.config, **overrides)
    return make_synth_config(overrides, "command line")


def run(args: argparse.Namespace) -> int:
    cfg = effective_config(args)
    if args.print_config:
        sys.stdout.write(synth_config_to_yaml(cfg))
        return 0
    if not args.out:
        raise ConfigError("--out DIR is required: the KITTI root to write the sequence into")

    if args.layout == "raw":
        return _run_raw(cfg, args)
    seq = generate_sequence(cfg, args.out, args.name, progress=not args.quiet)
    print(f"wrote {seq.path} ({len(seq)} frames, cameras {list(seq.cameras)}, "
          f"lidar {'yes' if seq.has_lidar else 'no'}) and {seq.poses_path}")
    return 0


def _run_raw(cfg, args: argparse.Namespace) -> int:
    """Generate into a temporary odometry folder, write it as a raw drive, drop the temporary."""
    import json
    import tempfile
    from pathlib import Path

    if not args.name.isdigit() or int(args.name) > 9999:
        raise ConfigError(f"--name {args.name!r}: with --layout raw the name is the drive "
                          "number, 0..9999")
    date, drive = "2011_09_26", int(args.name)
    target = Path(args.out) / date / f"{date}_drive_{drive:04d}_sync"
    record = synth_record(cfg)
    if (target / RECORD_NAME).is_file() and json.loads((target / RECORD_NAME).read_text()) == record:
        print(f"{target} already holds this sequence; nothing to do")
        return 0
    Path(args.out).mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=args.out, prefix=".synth-odometry-") as tmp:
        seq = generate_sequence(cfg, tmp, "00", progress=not args.quiet)
        drive_seq = write_raw_drive(seq, args.out, date, drive, progress=not args.quiet)
    write_json(target / RECORD_NAME, record)
    print(f"wrote {drive_seq.path} ({len(drive_seq)} frames, cameras {list(drive_seq.cameras)}, "
          f"lidar {'yes' if drive_seq.has_lidar else 'no'}, OXTS "
          f"{'yes' if drive_seq.gt_poses is not None else 'no'}) and its calib files in "
          f"{drive_seq.date_dir}")
    return 0
