"""Depth export: AFNet depth per frame as KITTI depth PNGs at the image's size, scored on LiDAR.

The engine of `afmap depth`. Two inputs:

- a sequence (an odometry sequence, a KITTI raw drive or a synthetic spec) with
  a pose source: every frame is the reference of its window, as in a mapping
  run (`afnet.sequence.SequenceDepthEstimator`, each frame encoded once), without
  fusion into a map;
- a folder of unordered images with one intrinsics file: single-view. Images
  without poses have no multi-view geometry, so each image is its own window
  (the reference repeated with its own pose, the "ID" setting of
  afnet.pose_noise) and the network's single-view depth is written.

Outputs in OUT/: `depth/<frame>.png` (16-bit, metres x 256, 0 = no depth) at the
input image's full resolution (the network's depth upsampled bilinearly,
`depth_metrics.to_image_size`), `poses.txt` (+ status) for a sequence,
`metrics.json` / `metrics.csv` where the sequence has LiDAR, and `manifest.json`
(what made them). The metrics score the depth as written (read back from the
PNG, 1/256 m steps) against the LiDAR projected at full resolution: the
standard KITTI protocol (1e-3..80 m, Garg or Eigen crop) raw and with per-image
median scaling, and the AFNet protocol (`pipeline.evaluation.frame_scoring`). An
image folder and its intrinsics file are read by `afmap_core.image_folder`. Every file
is written atomically, and every input is checked before the first one is.
"""
from __future__ import annotations

import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import numpy as np

from afmap_core import kitti_io
from afmap_core.atomic import write_json, write_text
from afmap_core.errors import ConfigError, DataError
from afmap_core.image_folder import list_images, read_image_size, read_intrinsics
from afmap_core.kitti import frame_name
from afmap_core.kitti_raw import KittiRawDrive
from afmap_core.provenance import file_sha256, package_versions
from afnet.sequence import SequenceDepthEstimator, single_view_depth
from configs.model import BRANCHES
from pipeline.evaluation.depth_metrics import AFNET_PROTOCOL, PROTOCOLS, to_image_size
from pipeline.evaluation.frame_scoring import FrameScorer
from pipeline.evaluation.ground_truth import ground_truth_depth, ground_truth_kind
from pipeline.mapping.adaptation_stage import adapt_to_run
from pipeline.mapping.run_outputs import MANIFEST, METRICS, POSES, RunFolder, run_key
from slam_adapters.registry import configured_pose_source

SINGLE_VIEW_NOTE = ("single-view depth: the images have no poses, so each image is its own "
                    "window and the network's single-view branch is written (no multi-view "
                    "matching, no fusion)")


@dataclass
class ExportSummary:
    out_dir: Path
    frames: int
    mode: str
    seconds: dict[str, float]
    metrics: dict | None
    note: str = ""
    adaptation: dict | None = None


class DepthExport:
    """Writes depth PNGs (and metrics) for frames given by `frames()`.

    Subclasses give `frames()` -> iterator of (frame index, name, image size (W, H),
    network depth (h, w) float32, LiDAR depth at image size or None) and `describe()`.
    """

    mode = "abstract"
    note = ""

    def __init__(self, out_dir: str | Path, protocol: str = "kitti", progress: bool = True):
        if protocol not in PROTOCOLS or not protocol.startswith("kitti"):
            raise ConfigError(f"protocol {protocol!r}: expected 'kitti' (Garg crop) or "
                              "'kitti-eigen'")
        self.out = Path(out_dir)
        self.protocol = PROTOCOLS[protocol]
        self.progress = progress
        self.seconds: dict[str, float] = {"network": 0.0, "upsample_write": 0.0,
                                          "evaluation": 0.0}

    def _add(self, key: str, t0: float) -> float:
        now = time.perf_counter()
        self.seconds[key] = self.seconds.get(key, 0.0) + now - t0
        return now

    def check(self) -> None:
        """Fail on what the inputs cannot give, before anything is written."""

    def frames(self) -> Iterator[tuple[int, str, tuple[int, int], np.ndarray, np.ndarray | None]]:
        raise NotImplementedError

    def describe(self) -> dict:
        return {}

    def identity(self) -> dict:
        """What makes this export's files what they are (the folder's run identity)."""
        return {}

    def run(self) -> ExportSummary:
        """Check the inputs, claim OUT (as a mapping run does: a folder holding anything else
        is refused, nothing in it touched), then write every frame and the metrics."""
        self.check()
        identity = {"command": "depth", "mode": self.mode, "protocol": self.protocol.name,
                    **self.identity()}
        self.key, self._identity = run_key(identity), identity
        folder = RunFolder(self.out)
        folder.check_usable()
        folder.claim(self.key, identity)  # refused here: nothing written, not even a lock
        folder.lock()
        try:
            folder.claim(self.key, identity)  # again, now that no one else can write
            folder.remove_partials()
            self._write_manifest(0, None, complete=False)
            return self._export()
        finally:
            folder.unlock()

    def _export(self) -> ExportSummary:
        t_start = time.perf_counter()
        scorer = FrameScorer(self.protocol)
        n = 0
        has_gt = False
        for t, name, size, depth_net, gt in self.frames():
            t0 = time.perf_counter()
            full = to_image_size(depth_net, size)
            path = self.out / "depth" / f"{name}.png"
            kitti_io.write_depth_png(path, full)
            t0 = self._add("upsample_write", t0)
            if gt is not None:
                has_gt = True
                written = kitti_io.read_depth_png(path)  # score what is stored
                scorer.score(t, name, written, gt)
                self._add("evaluation", t0)
            n += 1
        self.seconds["total"] = time.perf_counter() - t_start
        metrics = self._write_metrics(scorer) if has_gt else None
        self._write_manifest(n, metrics, complete=True)
        return ExportSummary(self.out, n, self.mode, dict(self.seconds), metrics, self.note,
                             getattr(self, "adaptation", None))

    def _write_metrics(self, scorer: FrameScorer) -> dict:
        import json

        out = {"ground_truth": "lidar (projected at the image's full resolution)",
               "protocol": self.protocol.describe(),
               "protocol_afnet": AFNET_PROTOCOL.describe(),
               **self.describe(), **scorer.summary(), "per_frame": scorer.rows}
        out = json.loads(json.dumps(out, default=float))
        write_json(self.out / METRICS, out)
        write_text(self.out / "metrics.csv", scorer.csv_text())
        return out

    def _write_manifest(self, frames: int, metrics: dict | None, complete: bool) -> None:
        write_json(self.out / MANIFEST, {
            "run_key": self.key, "identity": self._identity, "complete": complete,
            "command": sys.argv, "mode": self.mode, "note": self.note, "frames": frames,
            "depth_png": "depth/<name>.png: uint16 metres x 256 at the input image's size, "
                         "0 = no depth", "metrics": "metrics.json" if metrics else None,
            "timings_s": self.seconds, "versions": package_versions(), **self.describe()})


def _network_identity(model, size: tuple[int, int], checkpoint: str,
                      precision: str = "fp32") -> dict:
    """The network behind the depth: its checkpoint (by content where it is a file), model
    config, inference size and, other than fp32, its autocast precision."""
    path = Path(str(checkpoint)) if checkpoint else None
    digest = file_sha256(path) if path is not None and path.is_file() else str(checkpoint)
    return {"checkpoint_sha256": digest, "model": model.config.model_dump(mode="json"),
            "inference_size": list(size), **({"precision": precision} if precision != "fp32" else {})}


def _network_info(model, size: tuple[int, int], checkpoint: str) -> dict:
    return {"checkpoint": str(checkpoint), "inference_size": list(size),
            "model_depth_range_m": [model.config.min_depth, model.config.max_depth]}


class SequenceDepthExport(DepthExport):
    """Depth of every frame of a sequence, with the poses of a pose source.

    cfg: the run config (poses, pose_options, depth, first/last frame); model: AFNet in
    eval mode; size: the network's (width, height); branch: which depth is written.
    """

    mode = "sequence"

    def __init__(self, cfg, sequence, model, out_dir, size: tuple[int, int],
                 branch: str = "fuse", protocol: str = "kitti", progress: bool = True):
        super().__init__(out_dir, protocol, progress)
        if branch not in BRANCHES:
            raise ConfigError(f"branch {branch!r}: expected one of {', '.join(BRANCHES)}")
        self.cfg, self.seq, self.model = cfg, sequence, model
        self.size, self.branch = size, branch
        self.cam = cfg.depth.camera
        self.frame_ids = cfg.frame_ids(len(sequence), sequence.path)
        self.note = f"{branch} depth with poses from {cfg.poses}"

    def check(self) -> None:
        self.seq.require_camera(self.cam)
        self.seq.check_image_sizes([self.cam])
        #: scored against the LiDAR at the image's own size, where the sequence has one
        self.gt_kind = ground_truth_kind(self.seq, self.cam, dense=False)
        if len(self.frame_ids) < self.model.config.num_views:
            raise DataError(f"{len(self.frame_ids)} frames are too few for windows of "
                            f"{self.model.config.num_views} frames", self.seq.path)
        self.source = configured_pose_source(self.cfg.poses, self.cfg.pose_options)
        self.source.check(self.seq)

    def identity(self) -> dict:
        return {"sequence": str(Path(self.seq.path).resolve()), "camera": self.cam,
                "branch": self.branch, "frames": [int(self.frame_ids[0]), int(self.frame_ids[-1])],
                "pose_source": self.cfg.poses,
                "pose_options": self.cfg.pose_options.options_for(self.cfg.poses),
                "adapt": self.cfg.adapt.model_dump(mode="json") if self.cfg.adapt.enabled else None,
                **_network_identity(self.model, self.size, self.cfg.depth.checkpoint,
                                    self.cfg.depth.precision)}

    def describe(self) -> dict:
        return {"sequence": str(self.seq.path), "camera": self.cam, "branch": self.branch,
                "pose_source": self.cfg.poses,
                "pose_options": self.cfg.pose_options.options_for(self.cfg.poses),
                "pose_source_info": getattr(self, "pose_info", {}),
                **({"adaptation": self.adaptation} if getattr(self, "adaptation", None) else {}),
                "image_size": list(self.seq.image_size(self.cam)),
                **_network_info(self.model, self.size, self.cfg.depth.checkpoint)}

    def frames(self):
        from tqdm import tqdm

        # PNGs are named like the input images (KITTI raw: 10 digits, odometry: 6).
        name_of = self.seq.file_name if isinstance(self.seq, KittiRawDrive) else frame_name

        t0 = time.perf_counter()
        traj = self.source.estimate(self.seq, progress=self.progress)
        traj.write_kitti(self.out / POSES)
        self.pose_info = traj.info
        self.seconds["poses"] = time.perf_counter() - t0
        if self.cfg.adapt.enabled:  # the network fine-tuned on these images and poses first
            t0 = time.perf_counter()
            report = adapt_to_run(self.model, self.seq, self.cam, self.frame_ids, traj.poses,
                                  self.cfg, self.out, self.gt_kind,
                                  self._identity.get("checkpoint_sha256", ""), self.progress)
            self.adaptation = report.as_dict()
            self.seconds["adaptation"] = time.perf_counter() - t0
        K_img = self.seq.calib.K(self.cam)
        ids = self.frame_ids
        # At the inference size asked for, not the model's training size.
        stage = SequenceDepthEstimator.for_camera(self.model, self.seq, self.cam, traj.poses,
                                                  frames=ids, size=self.size,
                                                  precision=self.cfg.depth.precision)
        size = self.seq.image_size(self.cam)
        for i in tqdm(range(len(ids)), desc=f"depth ({self.branch})", unit="frame",
                      disable=not self.progress, dynamic_ncols=True):
            t0 = time.perf_counter()
            d = stage.estimate(i).depth(self.branch)
            t0 = self._add("network", t0)
            gt = ground_truth_depth(self.seq, self.gt_kind, ids[i], self.cam, K_img, size)
            self._add("evaluation", t0)
            yield ids[i], name_of(ids[i]), size, d, gt


class ImageFolderDepthExport(DepthExport):
    """Single-view depth of each image of a folder, with one intrinsics file for all."""

    mode = "images (single-view)"
    note = SINGLE_VIEW_NOTE

    def __init__(self, images: str | Path, intrinsics: str | Path, model, out_dir,
                 size: tuple[int, int], camera: int | None = None, checkpoint: str = "",
                 progress: bool = True, precision: str = "fp32"):
        super().__init__(out_dir, "kitti", progress)
        self.folder, self.intrinsics_path = Path(images), Path(intrinsics)
        self.model, self.size, self.camera, self.checkpoint = model, size, camera, checkpoint
        self.precision = precision

    def check(self) -> None:
        self.K = read_intrinsics(self.intrinsics_path, self.camera)
        self.paths = list_images(self.folder)
        self.image_size = None
        for p in self.paths:
            if kitti_io.image_is_truncated(p):
                raise DataError("image is truncated (its end marker is missing: a copy cut "
                                "short); expected a whole PNG or JPEG file", p)
            wh = read_image_size(p)
            if self.image_size is None:
                self.image_size = wh
            elif wh != self.image_size:
                raise DataError(f"image is {wh[0]}x{wh[1]} but {self.paths[0].name} is "
                                f"{self.image_size[0]}x{self.image_size[1]}; one intrinsics "
                                "file needs every image at one size", p)

    def identity(self) -> dict:
        return {"images": str(self.folder.resolve()), "image_names": [p.name for p in self.paths],
                "intrinsics": str(self.intrinsics_path.resolve()), "K": self.K.tolist(),
                **_network_identity(self.model, self.size, self.checkpoint, self.precision)}

    def describe(self) -> dict:
        return {"images": str(self.folder), "intrinsics": str(self.intrinsics_path),
                "K": self.K.tolist(), "branch": "single", "single_view": True,
                "image_size": list(self.image_size),
                **_network_info(self.model, self.size, self.checkpoint)}

    def frames(self):
        from tqdm import tqdm

        for i, p in enumerate(tqdm(self.paths, desc="depth (single-view)", unit="image",
                                   disable=not self.progress, dynamic_ncols=True)):
            t0 = time.perf_counter()
            image = kitti_io.read_image(p, colour=True)
            d = single_view_depth(self.model, image, self.K, self.size, self.precision)[0]
            self._add("network", t0)
            yield i, p.stem, self.image_size, d, None

