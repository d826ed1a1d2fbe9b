"""The one cache of generated synthetic sequences: `cached_sequence(cfg, cache_dir)`.

A SynthConfig is generated once into `<cache_dir>/<name>/` (a KITTI root, the sequence
`00`), the name made from the config by `cache_root`:

    seed{S}_{W}x{H}_f{F}_all         every camera and the LiDAR (`synth:` specs of a run)
    seed{S}_{W}x{H}_f{F}             the colour cameras 2 and 3, no LiDAR (training)
    ..._sensors{hash}                any other set of sensors
    ..._world{hash}                  a world other than the default one
    ..._embreex                      drawn with embreex, where open3d is missing
                                     (pipeline.data.synth.raycast)

Every process goes through one lock per entry: a second process that asks for the same
entry while the first generates it waits for it (`wait`) or is told who holds it (a
LockedError), instead of writing the same files beside it. A finished entry is read
without the lock. The generator itself refuses a folder that holds another sequence.
"""
from __future__ import annotations

import hashlib
import json
import sys
from pathlib import Path

from afmap_core.kitti import KittiSequence
from afmap_core.locks import FolderLock
from configs.synth import SynthConfig, WorldConfig
from pipeline.data.synth import generate_sequence, raycast
from pipeline.data.synth.generate import RECORD_NAME

DEFAULT_CACHE = Path("cache") / "synth"


def _digest(data) -> str:
    return hashlib.sha256(json.dumps(data, sort_keys=True).encode()).hexdigest()[:8]


def cache_root(cfg: SynthConfig, cache_dir: str | Path = DEFAULT_CACHE) -> Path:
    """The cache folder (a KITTI root) of `cfg`."""
    name = f"seed{cfg.seed}_{cfg.width}x{cfg.height}_f{cfg.frames}"
    sensors = (tuple(cfg.cameras), bool(cfg.lidar))
    if sensors == ((0, 1, 2, 3), True):
        name += "_all"
    elif sensors != ((2, 3), False):
        name += f"_sensors{_digest([list(sensors[0]), sensors[1]])}"
    if cfg.world != WorldConfig():
        name += f"_world{hashlib.sha256(cfg.world.model_dump_json().encode()).hexdigest()[:8]}"
    caster = raycast.backend()
    if caster != "open3d":  # not open3d's sequence bit for bit: an entry of its own
        name += f"_{caster}"
    return Path(cache_dir) / name


def is_generated(root: Path) -> bool:
    """Whether the cache entry at `root` holds a finished sequence."""
    return (Path(root) / "sequences" / "00" / RECORD_NAME).is_file()


def cached_sequence(cfg: SynthConfig, cache_dir: str | Path = DEFAULT_CACHE,
                    progress: bool = True, wait: bool = False) -> KittiSequence:
    """The sequence of `cfg`, generated into the cache the first time. wait: when another
    process is generating the same entry, wait for it (else a LockedError names it)."""
    root = cache_root(cfg, cache_dir)
    if is_generated(root):  # generated: read it, no lock
        return generate_sequence(cfg, root, "00", progress=progress)
    lock = FolderLock(root.with_name(root.name + ".lock"), "the synthetic cache entry")
    lock.acquire(wait=wait, on_wait=lambda msg: print(msg, file=sys.stderr))
    try:
        return generate_sequence(cfg, root, "00", progress=progress)
    finally:
        lock.release()
