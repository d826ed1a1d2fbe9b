"""What makes two mapping runs the same run: `run_identity(cfg, sequence)`.

A run folder is resumed only by a run of the same identity (run_outputs.RunFolder.claim,
keyed by run_outputs.run_key): the sequence, the run config, the checkpoint's sha256 and
the sha256 of the code that can change a run's outputs (`STAGE_MODULES`). The identity
is pure: it reads files, builds nothing and loads no model, so `afmap batch` can tell a
finished run from its folder without starting one.
"""
from __future__ import annotations

import hashlib
import importlib.util
import subprocess
from pathlib import Path

from afmap_core.kitti import KittiSequence
from afmap_core.provenance import file_sha256
from configs.run import RunConfig, resolve_checkpoint

REPO = Path(__file__).resolve().parents[2]

#: The code whose change can change a run's outputs (packages and modules, by import
#: name): part of the run's identity.
STAGE_MODULES = ("afnet", "slam_adapters", "configs", "afmap_core.geometry",
                 "pipeline.mapping.tsdf", "pipeline.evaluation.depth_metrics",
                 "afmap_core.kitti", "afmap_core.kitti_io", "afmap_core.calibration",
                 "pipeline.mapping.dynamic_regions", "pipeline.mapping.recording",
                 "pipeline.mapping.recording_layout",
                 "pipeline.mapping.mapping_run", "pipeline.mapping.frame_stages",
                 "pipeline.mapping.run_outputs", "pipeline.mapping.run_identity")


def _module_path(name: str) -> Path:
    """The file of module `name`, or the folder of package `name` (found, not imported)."""
    spec = importlib.util.find_spec(name)
    if spec is None or spec.origin is None:
        raise ImportError(f"stage module {name!r} not found")
    origin = Path(spec.origin)
    return origin.parent if spec.submodule_search_locations else origin


def code_sha256() -> str:
    """sha256 over the source files of the stage modules (STAGE_MODULES), in a fixed order."""
    h = hashlib.sha256()
    for name in STAGE_MODULES:
        p = _module_path(name)
        for f in sorted(p.rglob("*.py")) if p.is_dir() else [p]:
            if f.is_file():
                h.update(str(f.relative_to(REPO)).encode() + b"\0" + f.read_bytes() + b"\0")
    return h.hexdigest()


def git_commit() -> str | None:
    """The checkout's commit (with '-dirty' when files differ from it), or None."""
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=REPO, capture_output=True,
                              text=True, timeout=10)
        if head.returncode:
            return None
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"],
                               cwd=REPO, capture_output=True, text=True, timeout=10)
        return head.stdout.strip() + ("-dirty" if dirty.stdout.strip() else "")
    except (OSError, subprocess.SubprocessError):
        return None


def run_identity(cfg: RunConfig, sequence: KittiSequence) -> dict:
    """What makes two runs the same run (and so resumable into one folder): the sequence
    (its path and length), the config, the checkpoint's sha256 (None for depth source
    'ground-truth') and the stage code's sha256."""
    ckpt = None
    if cfg.depth.source == "network":
        ckpt = file_sha256(resolve_checkpoint(cfg.depth.checkpoint))
    return {"sequence": str(sequence.path.resolve()), "frames": len(sequence),
            "config": cfg.model_dump(mode="json"), "checkpoint_sha256": ckpt,
            "code_sha256": code_sha256()}
