"""`afmap eval`: AFNet depth over a KITTI evaluation split, the paper's table per drive.

Every frame of the split is the reference of its window, with its neighbours in its drive
as sources, exactly as `afmap depth` chooses them over the whole drive
(`afnet.sequence.SequenceDepthEstimator` over every frame of the drive, asked only for
the split's frames): a frame's depth here is the depth `afmap depth` writes for it with the
same checkpoint and poses. Poses come from a pose source run on each drive (`gt`: OXTS
where the drive has it; `file:DIR` reads `DIR/<drive>.txt`, as this command writes them).

Ground truth: KITTI's annotated depth (`--gt annotated`, the paper's) or the raw LiDAR
projected with the project's projection (`--gt lidar`, what `afmap depth` scores against).
The depth is scored as a KITTI depth PNG stores it (the network's depth upsampled to the
image's size, 1/256 m steps) by `pipeline.evaluation.frame_scoring.FrameScorer`: the paper's
protocol (AFNet: 1..60 m, its crop) beside the standard KITTI one (1e-3..80 m, Garg or
Eigen crop; raw and per-image median-scaled).

OUT/ holds `frames/<drive>/<frame>.json` (each frame's scores, written as it is done: a
rerun skips the frames it finds), `poses/<drive>.txt` (the poses used, reused by a rerun),
`depth/<drive>/<frame>.png` with save_depth, `metrics.json`, `metrics.csv` (per drive and
overall), `frames.csv` (per frame), `manifest.json`; `pipeline.reports.split_eval` writes
report.md from metrics.json.
"""
from __future__ import annotations

import csv
import io
import json
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from afmap_core import kitti_io
from afmap_core.atomic import write_json, write_text
from afmap_core.device import describe_device
from afmap_core.errors import ConfigError, DataError
from afmap_core.geometry import bottom_centre_crop_box
from afmap_core.kitti_raw import raw_frame_name
from afmap_core.kitti_splits import SplitDrive, read_annotated_depth, read_split, resolve_split
from afmap_core.provenance import file_sha256, package_versions
from afnet.sequence import FITS, SequenceDepthEstimator
from configs.model import BRANCHES
from pipeline.evaluation.depth_metrics import AFNET_PROTOCOL, METRIC_NAMES, PROTOCOLS, to_image_size
from pipeline.evaluation.frame_scoring import FrameScorer
from pipeline.evaluation.ground_truth import ground_truth_depth
from pipeline.mapping.depth_export import _network_identity, _network_info
from pipeline.mapping.run_outputs import MANIFEST, METRICS, RunFolder, run_key
from slam_adapters.registry import get_pose_source

GROUND_TRUTHS = ("annotated", "lidar")
GT_DESCRIPTION = {
    "annotated": "KITTI's annotated depth (proj_depth/groundtruth), as the paper scores",
    "lidar": "the raw LiDAR projected at the image's full resolution (as afmap depth scores)",
}
#: Groups of metrics.json/csv: the paper's protocol first, then the standard one.
GROUPS = ("afnet", "kitti", "kitti_median")


class EvalFolder(RunFolder):
    """The run folder of an evaluation: its frames/ and poses/ are its results."""

    def stored_anything(self) -> bool:
        return super().stored_anything() or any(
            (self.path / d).is_dir() and any((self.path / d).iterdir())
            for d in ("frames", "poses"))


@dataclass
class EvalSummary:
    out_dir: Path
    frames: int
    resumed: int
    drives: int
    seconds: dict
    metrics: dict


class SplitEvaluation:
    """Depth of every frame of a split, scored per drive and overall.

    cfg: the run config (poses, pose_options, depth); model: AFNet in eval mode; size: the
    network's (width, height); gt: 'annotated' or 'lidar'; protocol: the standard one's
    crop ('kitti' Garg, 'kitti-eigen'); save_depth: keep the depth PNGs; precision: the
    network's ('fp32', or autocast 'bf16' / 'fp16': afnet.precision); fit: 'resize' (each
    image scaled to `size`) or 'crop' (its bottom-centre box of `size`, as the released
    evaluation at 352x1216: the depth covers that box and is scored there); batch: windows
    a network call (`SequenceDepthEstimator.estimate_batch`; the same depth to float
    rounding, so not part of the evaluation's identity: a folder resumes under any batch).
    """

    def __init__(self, cfg, split: str | Path, data_root: str | Path, model, out_dir,
                 size: tuple[int, int], gt: str = "annotated", branch: str = "fuse",
                 protocol: str = "kitti", save_depth: bool = False, progress: bool = True,
                 precision: str = "fp32", fit: str = "resize", batch: int = 1):
        if gt not in GROUND_TRUTHS:
            raise ConfigError(f"--gt {gt!r}: expected one of {', '.join(GROUND_TRUTHS)}")
        if branch not in BRANCHES:
            raise ConfigError(f"branch {branch!r}: expected one of {', '.join(BRANCHES)}")
        if protocol not in ("kitti", "kitti-eigen"):
            raise ConfigError(f"protocol {protocol!r}: expected 'kitti' (Garg crop) or "
                              "'kitti-eigen'")
        if fit not in FITS:
            raise ConfigError(f"--fit {fit!r}: expected one of {', '.join(FITS)}")
        if batch < 1:
            raise ConfigError(f"--batch {batch}: expected at least 1 window a network call")
        self.cfg, self.model, self.size, self.fit, self.batch = cfg, model, size, fit, batch
        self.split, self.data_root = Path(split), Path(data_root)
        self.out = Path(out_dir)
        self.gt, self.branch, self.protocol = gt, branch, PROTOCOLS[protocol]
        self.save_depth, self.progress, self.precision = save_depth, progress, precision
        self.seconds: dict[str, float] = {"poses": 0.0, "network": 0.0, "evaluation": 0.0}

    # ------------------------------------------------------------------ checks
    def check(self) -> None:
        """Every split line, drive, image, ground truth and pose source, before any work."""
        self.entries = read_split(self.split)
        self.drives: list[SplitDrive] = resolve_split(self.entries, self.data_root, self.gt)
        labels = [d.label for d in self.drives]
        if len(set(labels)) != len(labels):
            raise DataError("split names two drives of the same name in different folders; "
                            "expected one folder per drive", self.split)
        spec = self.cfg.poses
        pose_dir = None
        if spec.startswith("file:"):
            path = Path(spec[5:])
            if path.is_dir():
                pose_dir = path
            elif len(self.drives) > 1:
                raise ConfigError(f"--poses {spec}: the split has {len(self.drives)} drives; "
                                  "give file:DIR with one DIR/<drive>.txt per drive (as "
                                  "OUT/poses/ of afmap eval)")
        self.sources = {}
        for d in self.drives:
            d.drive.require_camera(d.camera)
            if len(d.drive) < self.model.config.num_views:
                raise DataError(f"drive has {len(d.drive)} frames, too few for windows of "
                                f"{self.model.config.num_views} frames", d.drive.path)
            name = f"file:{pose_dir / (d.label + '.txt')}" if pose_dir is not None else spec
            source = get_pose_source(name, **self.cfg.pose_options.options_for(spec))
            try:
                source.check(d.drive)
            except DataError as exc:
                raise DataError(f"drive {d.label}: {exc}") from None
            self.sources[d.label] = source

    def identity(self) -> dict:
        return {"command": "eval", "split_sha256": file_sha256(self.split),
                "data_root": str(self.data_root.resolve()), "ground_truth": self.gt,
                "branch": self.branch, "protocol": self.protocol.name,
                "pose_source": self.cfg.poses,
                "pose_options": self.cfg.pose_options.options_for(self.cfg.poses),
                "save_depth": self.save_depth,
                # fp32 left out, so folders evaluated before the option resume as they were.
                **({} if self.precision == "fp32" else {"precision": self.precision}),
                **({} if self.fit == "resize" else {"fit": self.fit}),
                **_network_identity(self.model, self.size, self.cfg.depth.checkpoint)}

    def describe(self) -> dict:
        return {"split": str(self.split), "data_root": str(self.data_root),
                "ground_truth": self.gt, "ground_truth_description": GT_DESCRIPTION[self.gt],
                "branch": self.branch, "pose_source": self.cfg.poses,
                "pose_options": self.cfg.pose_options.options_for(self.cfg.poses),
                "precision": self.precision, "fit": self.fit, "batch": self.batch,
                "device": describe_device(next(self.model.parameters()).device),
                **_network_info(self.model, self.size, self.cfg.depth.checkpoint)}

    # ------------------------------------------------------------------ paths
    def frame_path(self, d: SplitDrive, frame: int) -> Path:
        return self.out / "frames" / d.label / f"{raw_frame_name(frame)}.json"

    def depth_path(self, d: SplitDrive, frame: int) -> Path:
        return self.out / "depth" / d.label / f"{raw_frame_name(frame)}.png"

    def poses_path(self, d: SplitDrive) -> Path:
        return self.out / "poses" / f"{d.label}.txt"

    # ------------------------------------------------------------------ the run
    def run(self) -> EvalSummary:
        """Check everything, claim OUT (a folder of another run is refused, nothing touched),
        then score each frame not done yet and write the tables."""
        self.check()
        identity = self.identity()
        self.key, self._identity = run_key(identity), identity
        folder = EvalFolder(self.out)
        folder.check_usable()
        folder.claim(self.key, identity)
        folder.lock()
        try:
            folder.claim(self.key, identity)
            folder.remove_partials()
            self._write_manifest(0, 0, complete=False)
            return self._evaluate()
        finally:
            folder.unlock()

    def _evaluate(self) -> EvalSummary:
        from tqdm import tqdm

        t_start = time.perf_counter()
        total = sum(len(d.frames) for d in self.drives)
        done = {(d.label, f.entry.frame): self.frame_path(d, f.entry.frame).is_file()
                for d in self.drives for f in d.frames}
        resumed = sum(done.values())
        overall = FrameScorer(self.protocol)
        per_drive: dict[str, FrameScorer] = {}
        bar = tqdm(total=total, initial=resumed, desc=f"eval ({self.branch})", unit="frame",
                   disable=not self.progress, dynamic_ncols=True)
        try:
            for d in self.drives:
                scorer = per_drive[d.label] = FrameScorer(self.protocol)
                rows = {f.entry.frame: self._read_row(self.frame_path(d, f.entry.frame))
                        for f in d.frames if done[(d.label, f.entry.frame)]}
                todo = [f for f in d.frames if f.entry.frame not in rows]
                stage = self._estimator(d) if todo else None
                for i in range(0, len(todo), self.batch):  # `batch` windows a network call
                    chunk = todo[i:i + self.batch]
                    for f, net in zip(chunk, self._network_depth(stage, chunk)):
                        rows[f.entry.frame] = row = self._score(d, f, net)
                        write_json(self.frame_path(d, f.entry.frame), row)
                        bar.update(1)
                for f in d.frames:
                    scorer.rows.append(rows[f.entry.frame])
                    overall.rows.append(rows[f.entry.frame])
        finally:
            bar.close()
        self.seconds["total"] = time.perf_counter() - t_start
        metrics = self._write_metrics(overall, per_drive)
        self._write_manifest(total, resumed, complete=True)
        return EvalSummary(self.out, total, resumed, len(self.drives), dict(self.seconds), metrics)

    def _read_row(self, path: Path) -> dict:
        try:
            row = json.loads(path.read_text())
        except (OSError, ValueError):
            row = None
        if not isinstance(row, dict) or not all(g in row for g in GROUPS):
            raise DataError("a finished frame's scores cannot be read; delete the file to score "
                            "the frame again", path)
        return row

    def _poses(self, d: SplitDrive) -> np.ndarray:
        """(N, 4, 4) T_w_cam0 of every frame of the drive: the stored ones, else the pose
        source's (stored first, so a rerun uses the same)."""
        path = self.poses_path(d)
        if path.is_file():
            return kitti_io.read_poses(path)
        t0 = time.perf_counter()
        traj = self.sources[d.label].estimate(d.drive, progress=self.progress)
        traj.write_kitti(path)
        self.seconds["poses"] += time.perf_counter() - t0
        return kitti_io.read_poses(path)

    def _estimator(self, d: SplitDrive) -> SequenceDepthEstimator:
        poses = self._poses(d)
        drive, cam = d.drive, d.camera
        return SequenceDepthEstimator.for_camera(self.model, drive, cam, poses, size=self.size,
                                                 precision=self.precision, fit=self.fit)

    def _network_depth(self, stage: SequenceDepthEstimator, frames: list) -> list[np.ndarray]:
        """The branch's depth at the network's size of each of `frames` (one drive's), their
        windows through the network as one batch."""
        t0 = time.perf_counter()
        depth = [r.depth(self.branch) for r in stage.estimate_batch([f.index for f in frames])]
        self.seconds["network"] += time.perf_counter() - t0
        return depth

    def _score(self, d: SplitDrive, f, net: np.ndarray) -> dict:
        """The frame's scores (and its depth PNG, with save_depth) from `net`, its depth at the
        network's size."""
        drive, cam = d.drive, d.camera
        size = drive.image_size(cam)
        t0 = time.perf_counter()
        box = None
        if self.fit == "resize":
            full = to_image_size(net, size)
        else:  # the network saw the bottom-centre box: its depth goes there, 0 elsewhere
            box = bottom_centre_crop_box(*size, *self.size)
            full = np.zeros((size[1], size[0]), np.float32)
            full[box[1]:box[1] + box[3], box[0]:box[0] + box[2]] = net
        if self.save_depth:
            kitti_io.write_depth_png(self.depth_path(d, f.entry.frame), full)
        stored = kitti_io.as_stored_depth(full)  # what a depth PNG holds, as afmap depth scores
        t1 = time.perf_counter()
        self.seconds["network"] += t1 - t0
        if self.gt == "annotated":
            gt = read_annotated_depth(f.annotated, size)
        else:
            gt = ground_truth_depth(drive, "lidar", f.index, cam, drive.calib.K(cam), size)
        if box is not None:  # scored where the network looked (the AFNet crop is that box)
            inside = np.zeros(gt.shape, bool)
            inside[box[1]:box[1] + box[3], box[0]:box[0] + box[2]] = True
            gt = np.where(inside, gt, 0.0).astype(gt.dtype)
        row = FrameScorer(self.protocol).score(f.entry.frame, drive.file_name(f.index), stored, gt)
        row.update(drive=d.label, split_line=f.entry.line)
        self.seconds["evaluation"] += time.perf_counter() - t1
        return json.loads(json.dumps(row, default=float))

    # ------------------------------------------------------------------ outputs
    def _write_metrics(self, overall: FrameScorer, per_drive: dict[str, FrameScorer]) -> dict:
        out = {"protocols": {"afnet": AFNET_PROTOCOL.describe(),
                             "kitti": self.protocol.describe()},
               "protocol_note": "afnet: the paper's protocol; kitti: the standard one (raw), "
                                "kitti_median: the standard one with per-image median scaling",
               **self.describe(), "frames": len(overall.rows), "drives": {
                   label: {"frames_in_split": len(s.rows), **s.summary()}
                   for label, s in per_drive.items()},
               "overall": {"frames_in_split": len(overall.rows), **overall.summary()},
               "per_frame": overall.rows}
        out = json.loads(json.dumps(out, default=float))
        write_json(self.out / METRICS, out)
        write_text(self.out / "metrics.csv", table_csv(out))
        write_text(self.out / "frames.csv", overall.csv_text())
        return out

    def _write_manifest(self, frames: int, resumed: int, complete: bool) -> None:
        write_json(self.out / MANIFEST, {
            "run_key": self.key, "identity": self._identity, "complete": complete,
            "command": sys.argv, "frames": frames, "resumed_frames": resumed,
            "drives": [d.label for d in self.drives],
            "outputs": {"frames/<drive>/<frame>.json": "each frame's scores",
                        "poses/<drive>.txt": "T_w_cam0 of every frame of the drive",
                        "depth/<drive>/<frame>.png": "uint16 metres x 256 (--save-depth)"},
            "metrics": "metrics.json" if complete else None, "timings_s": self.seconds,
            "versions": package_versions(), **self.describe()})


def table_csv(metrics: dict) -> str:
    """metrics.csv: one row per drive and one for all, each protocol's metrics side by side."""
    cols = ["drive", "frames", "frames_without_gt"]
    for g in GROUPS:
        cols += [f"{g}_{m}" for m in METRIC_NAMES]
    cols.append("scale_ratio_median")
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(cols)
    rows = [*metrics["drives"].items(), ("overall", metrics["overall"])]
    for label, s in rows:
        line = [label, s["kitti"]["frames"], s["kitti"]["frames_without_gt"]]
        for g in GROUPS:
            line += ["" if s[g][m] is None else repr(float(s[g][m])) for m in METRIC_NAMES]
        r = s["scale_ratio"]["median"]
        line.append("" if r is None else repr(float(r)))
        w.writerow(line)
    return buf.getvalue()
