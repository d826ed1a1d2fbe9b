"""What a synthetic sequence will take before it is generated: memory and disk.

The generator renders every camera's rays and the LiDAR's of a frame at once and writes
PNGs and scans per frame, so its peak memory grows with the pixels of a frame (times the
cameras) and with the world's length (the frames), and its disk with frames x (pixels +
scan). The rates are those measured by benchmarks/bench_synth.py (RESULTS_synth.md: 418 MB
peak and 3.26 MB a frame at 1241x376 with every sensor), rounded up, so an estimate errs on
the large side. `check_fits` refuses, before the first frame, what will not fit.
"""
from __future__ import annotations

import os
import shutil
from pathlib import Path

from afmap_core.errors import ConfigError
from configs.synth import SynthConfig

BASE_MEMORY = 300e6          # the process, the world and the scene (B)
MEMORY_PER_RAY = 300.0       # a ray's hits, normals, shading temporaries (B)
MEMORY_PER_FRAME = 60e3      # the world's road, props and traffic per frame of drive (B)
DISK_PER_PIXEL = 3.0         # images, dense depth and masks of all cameras, per pixel (B)
DISK_PER_LIDAR_POINT = 16.0  # x, y, z, reflectance float32
MEMORY_SHARE = 0.6           # of the machine's memory, at most
DISK_SHARE = 0.9             # of the free disk, at most


def estimate(cfg: SynthConfig) -> tuple[float, float]:
    """(peak memory, disk) in bytes of generating `cfg`."""
    pixels = cfg.width * cfg.height * len(cfg.cameras)
    lidar = cfg.scanner.beams * cfg.scanner.columns if cfg.lidar else 0
    memory = BASE_MEMORY + MEMORY_PER_RAY * (pixels + lidar) + MEMORY_PER_FRAME * cfg.frames
    disk = cfg.frames * (DISK_PER_PIXEL * pixels + DISK_PER_LIDAR_POINT * lidar)
    return memory, disk


def _physical_memory() -> float:
    try:
        return float(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"))
    except (ValueError, OSError, AttributeError):
        return float("inf")


def _free_disk(path: Path) -> float:
    for p in [path, *path.parents]:
        if p.exists():
            return float(shutil.disk_usage(p).free)
    return float("inf")


def check_fits(cfg: SynthConfig, out_root: str | Path, what: str = "synthetic sequence") -> None:
    """ConfigError, before anything is generated, when `cfg` needs more memory than
    MEMORY_SHARE of this machine's or more disk than DISK_SHARE of what is free at out_root."""
    memory, disk = estimate(cfg)
    size = f"{cfg.frames} frames of {len(cfg.cameras)} cameras at {cfg.width}x{cfg.height}"
    have = _physical_memory()
    if memory > MEMORY_SHARE * have:
        raise ConfigError(f"{what} ({size}) needs about {memory / 1e9:.1f} GB of memory to "
                          f"generate; this machine has {have / 1e9:.1f} GB: expected fewer "
                          "pixels a frame (e.g. 1241x376) or fewer frames")
    free = _free_disk(Path(out_root))
    if disk > DISK_SHARE * free:
        raise ConfigError(f"{what} ({size}) needs about {disk / 1e9:.1f} GB of disk; "
                          f"{Path(out_root)} has {free / 1e9:.1f} GB free: expected fewer frames "
                          "or a smaller size")
