"""The files of a mapping run's output folder, and how a run claims a folder.

    DIR/manifest.json            what produced the run (config, checkpoint hash, versions,
                                 timings per stage) and whether it completed
    DIR/poses.txt                T_w_cam0 per frame (KITTI format) + poses.status.txt
    DIR/depth/{fuse,single,multi}/NNNNNN.png   16-bit depth x 256, 0 invalid
    DIR/confidence/NNNNNN.npz    float16 M_single, M_multi, M_warp (the frame's commit mark)
    DIR/map.ply, DIR/mesh.ply    the fused TSDF map and mesh
    DIR/run.rrd                  the rerun recording
    DIR/metrics.json             per-frame and per-sequence depth metrics, trajectory metrics

A folder belongs to one run, identified by `run_key` (sequence, config,
checkpoint hash, code of the stages). Starting the same run again resumes;
a folder holding another run is refused, nothing overwritten, unless that run
stopped before it stored anything (no poses, no frame): such a folder is taken
over, so a command that failed on its inputs can be corrected and rerun.

One process at a time: `lock()` takes `DIR/.afmap.lock` (afmap_core.locks); a
second process is told who holds it. While it holds the lock a process removes
what killed processes left half-written (`.NAME.*` temporary files of
afmap_core.atomic, `.run.rrd.*.partial.rrd` recordings): nobody else can be
writing them.
"""
from __future__ import annotations

import hashlib
import json
import re
from pathlib import Path

import numpy as np

from afmap_core import kitti_io
from afmap_core.atomic import atomic_path, write_json
from afmap_core.errors import DataError
from afmap_core.kitti import frame_name
from afmap_core.locks import FolderLock
from configs.model import BRANCHES

LOCK_NAME = ".afmap.lock"
#: The run folder's files (RunFolder's *_path properties name them for the code).
MANIFEST, POSES, METRICS = "manifest.json", "poses.txt", "metrics.json"
MAP, MESH = "map.ply", "mesh.ply"
RECORDING, INCOMPLETE_RECORDING = "run.rrd", "run.incomplete.rrd"


def safe_name(text: str) -> str:
    """`text` as a folder-name part: runs of other characters become one `_`."""
    return re.sub(r"[^A-Za-z0-9._-]+", "_", text).strip("_") or "x"


def sequence_names(labels: list[str]) -> dict[str, str]:
    """Folder names for the sequences of a table or batch, by label: a synthetic spec's
    own (synth:4300:100 -> synth_4300_100), a folder's last name (.../sequences/06 -> 06,
    .../2011_09_26_drive_0000_sync); where two labels would share a name, the whole label."""
    def short(label: str) -> str:
        if label.startswith("synth:"):
            return safe_name(label)
        return safe_name(Path(label.rstrip("/\\")).name or label)

    names = {label: short(label) for label in labels}
    taken = [n for n in names.values()]
    return {label: (n if taken.count(n) == 1 else safe_name(label)) for label, n in names.items()}


def run_key(identity: dict) -> str:
    return hashlib.sha256(json.dumps(identity, sort_keys=True).encode()).hexdigest()[:20]


#: AFNet-Pose's choice of a frame as the confidence file stores it (keys pose_<field>).
POSE_CHOICE_FIELDS = ("predicted", "ssim_input", "ssim_predicted", "euler", "translation")


class RunFolder:
    def __init__(self, path: str | Path):
        self.path = Path(path)
        self._lock = FolderLock(self.path / LOCK_NAME, "the output folder")

    # ------------------------------------------------------------ the files, named once
    @property
    def manifest_path(self) -> Path:
        return self.path / MANIFEST

    @property
    def poses_path(self) -> Path:
        return self.path / POSES

    @property
    def map_path(self) -> Path:
        return self.path / MAP

    @property
    def mesh_path(self) -> Path:
        return self.path / MESH

    @property
    def metrics_path(self) -> Path:
        return self.path / METRICS

    @property
    def recording_path(self) -> Path:
        return self.path / RECORDING

    @property
    def incomplete_recording_path(self) -> Path:
        """Where a run that stopped or failed leaves what it recorded (never run.rrd)."""
        return self.path / INCOMPLETE_RECORDING

    def output_paths(self) -> dict[str, str]:
        """A finished run's outputs by kind (RunSummary.paths)."""
        return {"map": str(self.map_path), "mesh": str(self.mesh_path),
                "recording": str(self.recording_path), "metrics": str(self.metrics_path)}

    def check_usable(self) -> None:
        """DataError, before anything is written, when the path cannot be a run folder."""
        for p in [self.path, *self.path.parents]:
            if p.exists():
                if not p.is_dir():
                    raise DataError("--out is a file, not a folder; expected a new folder "
                                    "or this run's folder", p)
                break

    def lock(self, wait: bool = False, on_wait=None) -> None:
        """Hold the folder for this process (LockedError naming the holder if taken)."""
        self.check_usable()
        self._lock.acquire(wait=wait, on_wait=on_wait)

    def unlock(self) -> None:
        self._lock.release()

    def read_manifest(self) -> dict | None:
        if not self.manifest_path.exists():
            return None
        try:
            have = json.loads(self.manifest_path.read_text())
        except (OSError, ValueError):
            have = None
        if not isinstance(have, dict):
            raise DataError("the output folder's manifest cannot be read; choose another "
                            "--out or delete the folder", self.manifest_path)
        return have

    def stored_anything(self) -> bool:
        """Whether a run stored results here (poses or frames), not only its manifest."""
        return self.poses_path.exists() or any(
            (self.path / d).is_dir() and any((self.path / d).iterdir())
            for d in ("confidence", "depth"))

    def claim(self, key: str, identity: dict) -> bool:
        """Take the folder for run `key`; True when resuming a run of that key.

        A folder with another run's results, or with files but no manifest, is a
        DataError and nothing in it is touched. Another run's manifest alone (that run
        failed before its first result) is replaced.
        """
        have = self.read_manifest()
        if have is not None:
            if have.get("run_key") == key:
                return True
            if not self.stored_anything() and not have.get("complete"):
                return False
            diff = sorted(k for k in set(identity) | set(have.get("identity", {}))
                          if identity.get(k) != have.get("identity", {}).get(k))
            raise DataError("the output folder holds another run (it differs in: "
                            f"{', '.join(diff) or 'run key'}); nothing was overwritten: "
                            "choose another --out or delete the folder", self.manifest_path)
        if self.path.exists() and any(p.name != LOCK_NAME for p in self.path.iterdir()):
            raise DataError("the output folder holds files but no manifest.json of an afmap run; "
                            "nothing was overwritten: choose another --out or an empty folder",
                            self.path)
        self.path.mkdir(parents=True, exist_ok=True)
        return False

    def remove_partials(self) -> list[Path]:
        """Delete half-written files of killed processes; call while holding the lock."""
        removed = []
        for p in sorted(self.path.rglob(".*")):
            if p.is_file() and p.name != LOCK_NAME and (p.name.count(".") >= 2):
                p.unlink()
                removed.append(p)
        return removed

    def remove_partial_recordings(self) -> list[Path]:
        """Delete the unfinished recordings (run.incomplete.rrd, `.run.rrd.*.partial.rrd`)
        to make room on a full disk; a rerun of the run records anew. Returns them."""
        removed = [p for p in [self.incomplete_recording_path,
                               *self.path.glob(".run.rrd.*.partial.rrd")] if p.is_file()]
        for p in removed:
            p.unlink()
        return removed

    def write_manifest(self, manifest: dict) -> None:
        write_json(self.manifest_path, manifest)

    # ------------------------------------------------------------ per frame
    def depth_path(self, branch: str, t: int) -> Path:
        return self.path / "depth" / branch / f"{frame_name(t)}.png"

    def confidence_path(self, t: int) -> Path:
        return self.path / "confidence" / f"{frame_name(t)}.npz"

    def frame_done(self, t: int) -> bool:
        # The confidence file is written last: its presence means the frame is complete.
        return self.confidence_path(t).exists() and all(
            self.depth_path(b, t).exists() for b in BRANCHES)

    def write_frame(self, t: int, depth) -> None:
        """depth: one frame's afnet.model.DepthResult ((H, W) numpy arrays); AFNet-Pose's
        choice (depth.pose) goes into the confidence file beside the confidences."""
        for b in BRANCHES:
            kitti_io.write_depth_png(self.depth_path(b, t), depth.depth(b))
        pose = {} if depth.pose is None else {
            f"pose_{k}": getattr(depth.pose, k) for k in POSE_CHOICE_FIELDS}
        with atomic_path(self.confidence_path(t)) as tmp:
            with open(tmp, "wb") as f:
                np.savez_compressed(f, M_single=depth.M_single.astype(np.float16),
                                    M_multi=depth.M_multi.astype(np.float16),
                                    M_warp=depth.M_warp.astype(np.float16), **pose)

    def read_frame(self, t: int, size: tuple[int, int] | None = None):
        """The stored DepthResult of frame t ((H, W) numpy arrays, no raw confidences);
        DataError when a file does not read back (truncated, empty, another size than
        `size` = (width, height))."""
        from afnet.model import DepthResult  # torch: `afmap batch` reads folders without it

        d = {b: kitti_io.read_depth_png(self.depth_path(b, t)) for b in BRANCHES}
        try:
            with np.load(self.confidence_path(t)) as z:
                c = {k: z[k].astype(np.float32) for k in ("M_single", "M_multi", "M_warp")}
                pose = {k: z[f"pose_{k}"] for k in POSE_CHOICE_FIELDS} \
                    if "pose_predicted" in z.files else None
        except Exception:  # noqa: BLE001 - a damaged zip raises many kinds; all mean the same
            raise DataError("confidence file of a finished frame cannot be read",
                            self.confidence_path(t)) from None
        shapes = {a.shape for a in (*d.values(), *c.values())}
        if len(shapes) != 1 or (size is not None and shapes != {(size[1], size[0])}):
            raise DataError(f"stored frame has maps of sizes {sorted(shapes)}; expected "
                            f"{size[0] if size else '?'}x{size[1] if size else '?'} for all",
                            self.confidence_path(t))
        out = DepthResult(d["fuse"], d["single"], d["multi"], c["M_single"], c["M_multi"],
                          c["M_warp"])
        if pose is not None:
            from afnet.pose_correction import PoseChoice  # torch, as DepthResult above

            out.pose = PoseChoice(**pose)
        return out
