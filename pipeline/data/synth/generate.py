"""Writing a synthetic sequence to disk in the KITTI odometry layout.

`generate_sequence(cfg, out_root, name)` writes, through `SequenceWriter`::

    <out_root>/sequences/<name>/calib.txt, times.txt, image_0..3/, velodyne/
    <out_root>/sequences/<name>/depth_2/, depth_3/       dense depth (16-bit x256 PNG)
    <out_root>/sequences/<name>/dynamic_2/, dynamic_3/   moving-car pixel masks
    <out_root>/sequences/<name>/synth.json               generator, version and config
    <out_root>/poses/<name>.txt                          T_w_cam0 (cam0 of frame 0 = world)

`synth.json` is written last and says which sequence the folder holds. Before
anything is written, the target is checked: a folder holding a different
sequence, or files the generator did not write, is an error and nothing is
touched; the same sequence already complete is returned as it is (a re-run is
a no-op); a run interrupted part-way (`.synth-partial.json` left behind) with
the same config is generated again from the start.
"""
from __future__ import annotations

import json
import os
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from afmap_core.atomic import write_json
from afmap_core.errors import DataError
from afmap_core.kitti import KittiSequence
from configs.synth import SynthConfig, make_synth_config
from pipeline.data.kitti_writer import SequenceWriter
from pipeline.data.synth import raycast
from pipeline.data.synth.footprint import check_fits
from pipeline.data.synth.render import Renderer
from pipeline.data.synth.world import build_world

GENERATOR = "afmap.synth"
VERSION = 1          # bump when the same config would give different files
RECORD_NAME = "synth.json"
PARTIAL_NAME = ".synth-partial.json"


def synth_record(cfg: SynthConfig) -> dict:
    """What `synth.json` holds: enough to tell whether a folder holds this sequence (and,
    when it was not open3d, the ray caster that drew it: pipeline.data.synth.raycast)."""
    record = {"generator": GENERATOR, "version": VERSION, "seed": cfg.seed,
              "config": cfg.model_dump(mode="json")}
    caster = raycast.backend()
    if caster != "open3d":
        record["raycast"] = caster
    return record


def _read_record(path: Path) -> dict | None:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def _describe(record: dict | None) -> str:
    if not record or "config" not in record:
        return "an unreadable synth.json"
    c = record["config"]
    return (f"seed {c.get('seed')}, {c.get('frames')} frames, {c.get('width')}x{c.get('height')}, "
            f"generator version {record.get('version')}"
            + (f", drawn with {record['raycast']}" if record.get("raycast") else ""))


def check_target(out_root: str | Path, name: str, cfg: SynthConfig) -> str:
    """'new', 'done' (this very sequence is there, complete) or 'redo' (an interrupted
    run of it); DataError, touching nothing, when the folder holds something else."""
    seq = Path(out_root) / "sequences" / name
    poses = Path(out_root) / "poses" / f"{name}.txt"
    want = synth_record(cfg)
    hint = "choose another --out or --name, or delete that folder first"
    if (seq / RECORD_NAME).exists():
        have = _read_record(seq / RECORD_NAME)
        if have == want:
            return "done"
        raise DataError(f"the folder already holds a different synthetic sequence "
                        f"({_describe(have)}; asked for {_describe(want)}); nothing was "
                        f"overwritten: {hint}", seq / RECORD_NAME)
    if (seq / PARTIAL_NAME).exists():
        have = _read_record(seq / PARTIAL_NAME)
        if have == want:
            return "redo"
        raise DataError(f"the folder holds an unfinished synthetic sequence of another config "
                        f"({_describe(have)}; asked for {_describe(want)}); nothing was "
                        f"overwritten: {hint}", seq / PARTIAL_NAME)
    if seq.exists() and (not seq.is_dir() or any(seq.iterdir())):
        raise DataError(f"the folder holds files that afmap synth did not write (no "
                        f"{RECORD_NAME}); nothing was overwritten: {hint}", seq)
    if poses.exists():
        raise DataError(f"a pose file for sequence {name!r} already exists but its sequence "
                        f"folder does not; nothing was overwritten: {hint}", poses)
    return "new"


def generate_sequence(cfg: SynthConfig | dict, out_root: str | Path, name: str = "00",
                      progress: bool = True) -> KittiSequence:
    """Generate the sequence of `cfg` under `out_root` and return it opened for reading.

    cfg: a SynthConfig, or a mapping of its keys (ConfigError when one is wrong).
    out_root: the KITTI root (`<out_root>/sequences/<name>`, `<out_root>/poses/<name>.txt`).
    Re-running with the same config returns the existing sequence; a different
    sequence already in the folder is a DataError and nothing is overwritten.
    """
    from tqdm import tqdm

    if not isinstance(cfg, SynthConfig):
        cfg = make_synth_config(dict(cfg))
    if not name or "/" in name or name in (".", ".."):
        raise DataError(f"sequence name {name!r} is not a folder name; expected e.g. 00")
    state = check_target(out_root, name, cfg)
    seq_dir = Path(out_root) / "sequences" / name
    if state == "done":
        return KittiSequence(seq_dir)
    check_fits(cfg, out_root)
    world = build_world(cfg)
    seq_dir.mkdir(parents=True, exist_ok=True)
    write_json(seq_dir / PARTIAL_NAME, synth_record(cfg))
    poses = world.poses()
    times = world.times
    writer = SequenceWriter(out_root, name, world.calibration)
    # PNG encoding and file writes of frame k run on a background thread (they release
    # the GIL) while frame k + 1 renders; one frame at a time waits to be written.
    with Renderer(world) as renderer, ThreadPoolExecutor(1) as io:
        pending = None
        for k in tqdm(range(cfg.frames), desc=f"synth {name}", unit="frame",
                      disable=not progress, dynamic_ncols=True):
            frame = renderer.render(k)
            if pending is not None:
                pending.result()
            pending = io.submit(writer.add_frame, times[k], images=frame.images, scan=frame.scan,
                                pose=poses[k], dense_depth=frame.depth, dynamic_mask=frame.dynamic)
        if pending is not None:
            pending.result()
    writer.close()
    write_json(seq_dir / RECORD_NAME, synth_record(cfg))
    os.remove(seq_dir / PARTIAL_NAME)
    return KittiSequence(seq_dir)
