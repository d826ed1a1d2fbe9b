"""A sequence named on the command line: a folder, or a synthetic spec.

    data/sequences/00                         a KITTI-layout sequence folder
    raw/2011_09_26/2011_09_26_drive_0001_sync  a KITTI raw drive folder (calib in its parent)
    synth:SEED[:FRAMES[:WIDTHxHEIGHT]]        the generator's sequence of that seed,
                                              generated once into the cache folder
                                              (pipeline.data.synth_cache)
"""
from __future__ import annotations

import re
from pathlib import Path

from afmap_core.errors import ConfigError
from afmap_core.kitti import KittiSequence
from afmap_core.kitti_raw import KittiRawDrive, is_raw_drive
from configs.synth import make_synth_config
from pipeline.data.synth_cache import DEFAULT_CACHE, cached_sequence


def open_sequence(spec: str, cache_dir: str | Path = DEFAULT_CACHE, progress: bool = True,
                  wait: bool = False) -> KittiSequence:
    """The sequence of `spec`. wait: when another process is generating the same synthetic
    sequence, wait for it (else a LockedError names that process)."""
    if not spec.startswith("synth:"):
        if is_raw_drive(spec):
            return KittiRawDrive(spec)
        return KittiSequence(spec)

    return cached_sequence(parse_synth_spec(spec), cache_dir, progress=progress, wait=wait)


_SPEC_HELP = "expected synth:SEED[:FRAMES[:WIDTHxHEIGHT]], e.g. synth:7:100:1241x376"
_INT = re.compile(r"[0-9]{1,12}")
_SIZE = re.compile(r"([0-9]{1,6})[xX]([0-9]{1,6})")


def parse_synth_spec(spec: str):
    """The SynthConfig of `synth:SEED[:FRAMES[:WIDTHxHEIGHT]]`; ConfigError naming the spec."""

    parts = spec.split(":")
    if parts[0] != "synth" or not 2 <= len(parts) <= 4:
        raise ConfigError(f"synthetic spec {spec!r} does not parse; {_SPEC_HELP}")
    seed, frames, size = parts[1], parts[2] if len(parts) > 2 else "", \
        parts[3] if len(parts) > 3 else ""
    if not _INT.fullmatch(seed) or (frames and not _INT.fullmatch(frames)):
        raise ConfigError(f"synthetic spec {spec!r}: seed and frame count must be whole "
                          f"non-negative numbers; {_SPEC_HELP}")
    data = {"seed": int(seed), "frames": int(frames) if frames else 100}
    if size:
        m = _SIZE.fullmatch(size)
        if not m:
            raise ConfigError(f"synthetic spec {spec!r}: size {size!r} does not parse; "
                              f"expected WIDTHxHEIGHT, e.g. 1241x376")
        data.update(width=int(m.group(1)), height=int(m.group(2)))
    else:
        data.update(width=1241, height=376)
    return make_synth_config(data, source=f"synthetic spec {spec!r}")
