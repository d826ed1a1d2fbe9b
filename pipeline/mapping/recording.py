"""One rerun recording per mapping run (`run.rrd`).

`RunRecording` writes, per frame of a run, everything a reviewer needs to see
in the rerun viewer: the camera (pose and intrinsics), its image, the three
depth maps of AFNet (fused, single-view, multi-view), the three confidence
maps, the depth error against ground truth, the LiDAR scan, the per-frame
AbsRel, the pose status, the trajectories and the growing TSDF map. The file
carries a blueprint, so it opens laid out for review (`rerun run.rrd`).

Entity layout (entity paths are written without the leading "/"; the viewer
and the chunk reader show them with one):

    world                              ViewCoordinates RDF (static; KITTI cam0 world)
    world/camera                       Transform3D = T_w_cam (camera to world) + Pinhole
    world/camera/image                 EncodedImage JPEG (`jpeg_quality`, the default 90),
                                       or Image (H, W) or (H, W, 3) uint8 (jpeg_quality None)
    world/camera/depth/{fuse,single,multi}
                                       depth, 0 invalid (`depth_encoding`): EncodedDepthImage
                                       16-bit PNG of metres x 256 ("png", the default),
                                       DepthImage uint16 metres x 256 ("uint16") or
                                       DepthImage float32 metres ("float32")
    world/camera/confidence/{single,multi,warp}
                                       Image (H, W) uint8, confidence in [0, 1] x 255 (grey)
    world/camera/depth_error           |d_fuse - gt| metres as the depth maps are stored,
                                       0 where there is no ground truth (colour-mapped)
    world/lidar                        Points3D (N, 3), world frame
    world/map                          Points3D (M, 3) (+ colours), world frame
    world/trajectory/<name>            LineStrips3D of the estimated camera centres
    world/trajectory/ground_truth      LineStrips3D of the ground-truth camera centres
    metrics/abs_rel                    Scalars, per-frame AbsRel of d_fuse
    metrics/pose_status                Scalars, pose status code (PoseStatus values:
                                       0 tracked, 1 recovered, 2 interpolated, 3 lost)
    status/pose                        TextLog, pose status text
    summary                            TextDocument (Markdown), static
    adaptation/loss                    Scalars, the adaptation's loss per step (timeline
                                       `adapt_step`; `log_adaptation`, runs with --adapt)
    adaptation/{before,after}          fused depth of a few frames unadapted / adapted, as
                                       the depth maps are stored

Every per-frame entity is logged on two timelines: `frame` (sequence, the
frame index of the sequence) and `time` (duration, seconds of the sequence's
times.txt).

Conventions (the design notes, DESIGN.md): T_w_cam is a 4x4 float64 camera-to-world
matrix; the camera frame is x right, y down, z forward (rerun's RDF); depth
maps are float32 metres with 0 for invalid.

The file is written atomically: the stream goes to a temporary file beside the
target (through a pipe that a thread of ours copies, `rrd_sink.PipedFile`, so that
a full disk is an OutputError naming the file, never a hang in rerun's writer;
every flush is bounded by FLUSH_TIMEOUT_S), and `close()` finishes it (footer
included) and moves it onto the target with `os.replace`. Until then there is no
file at the target path (or the previous run's file, untouched). If the `with` block raises, the partial
recording is still finished, but is moved to `<stem>.incomplete.rrd` instead,
so `run.rrd` only ever holds a complete run.

`read_final_geometry(rrd)` reads back what a recording ends with (the last
trajectories, ground truth and map: afmap view's comparison, report.html's top
view). The tests' readers and checkers (what a recording lacks) are in
pipeline/mapping/recording_checks.py.
"""
from __future__ import annotations

import contextlib
import dataclasses
import math
import os
import shutil
import sys
import tempfile
from pathlib import Path
from typing import Iterable

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from afmap_core.errors import DataError, OutputError
from pipeline.mapping import rrd_sink
from slam_adapters.trajectory import PoseStatus

#: log_frame waits for the file to catch up every this many frames (bounds the queue).
FLUSH_EVERY_FRAMES = 10
#: The longest a flush of the recording may wait for the file (seconds), then OutputError.
FLUSH_TIMEOUT_S = 120.0

# --------------------------------------------------------------------------------------
# Entity paths
# --------------------------------------------------------------------------------------

WORLD = "world"
CAMERA = "world/camera"
IMAGE = "world/camera/image"
DEPTH_FUSE = "world/camera/depth/fuse"
DEPTH_SINGLE = "world/camera/depth/single"
DEPTH_MULTI = "world/camera/depth/multi"
CONF_SINGLE = "world/camera/confidence/single"
CONF_MULTI = "world/camera/confidence/multi"
CONF_WARP = "world/camera/confidence/warp"
DEPTH_ERROR = "world/camera/depth_error"
LIDAR = "world/lidar"
MAP = "world/map"
TRAJECTORY_ROOT = "world/trajectory"
GROUND_TRUTH_TRAJECTORY = "world/trajectory/ground_truth"
ABS_REL = "metrics/abs_rel"
POSE_STATUS_CODE = "metrics/pose_status"
POSE_STATUS = "status/pose"
#: AFNet-Pose: per frame, the share of its sources that took the module's pose, and the mean
#: SSIM of the warps under the input and under the predicted pose.
POSE_CORRECTION_SHARE = "metrics/pose_correction/predicted_share"
POSE_CORRECTION_SSIM_INPUT = "metrics/pose_correction/ssim_input"
POSE_CORRECTION_SSIM_PREDICTED = "metrics/pose_correction/ssim_predicted"
SUMMARY = "summary"
#: Sequence adaptation: its loss per step and a few frames unadapted / adapted.
ADAPT_LOSS = "adaptation/loss"
ADAPT_BEFORE = "adaptation/before"
ADAPT_AFTER = "adaptation/after"

DEFAULT_TRAJECTORY_NAME = "estimated"

#: The pose status is `PoseStatus` and nothing else: `metrics/pose_status` logs its value
#: and `status/pose` its name in lower case, so the plot reads as poses.status.txt does.
_STATUS_LEVEL = {PoseStatus.TRACKED: "INFO", PoseStatus.RECOVERED: "WARN",
                 PoseStatus.INTERPOLATED: "WARN", PoseStatus.LOST: "ERROR"}
POSE_STATUS_LEGEND = ", ".join(f"{int(s)} {s.name.lower()}" for s in PoseStatus)

#: Every depth view (the three depth maps, in 2D and as the 3D cloud) uses this colour
#: map over this range (metres), so one colour is one depth in every view and every run:
#: a fixed display range, the one AFNet's protocol scores (1..60 m), whatever the model's
#: own depth range (ModelConfig.min_depth/max_depth: 1..80 m for the shipped model).
DEPTH_COLORMAP = "Turbo"
DEPTH_COLORMAP_RANGE = (1.0, 60.0)
#: The error map |d_fuse - gt| (metres), in its own colour map and fixed range.
ERROR_COLORMAP = "Inferno"
ERROR_COLORMAP_RANGE = (0.0, 5.0)

#: How the depth maps and the error map are stored (`RunRecording(depth_encoding=...)`,
#: `record.depth_encoding`): "png" 16-bit PNG (rr.EncodedDepthImage) and "uint16" raw 16-bit
#: (rr.DepthImage) hold metres x DEPTH_UNITS_PER_METRE as KITTI's depth PNGs do (3.9 mm
#: steps, up to 256 m, 0 invalid); "float32" holds the metres as computed.
DEPTH_ENCODINGS = ("png", "uint16", "float32")
DEPTH_UNITS_PER_METRE = 256.0
#: The camera image is stored as JPEG of this quality unless told otherwise (None: raw).
DEFAULT_JPEG_QUALITY = 90


def status_code(status) -> int:
    """`PoseStatus` value of `status`: a `PoseStatus`, its value or its name (any case);
    ValueError for anything else (`PoseStatus.of`)."""
    return int(PoseStatus.of(status))


def trajectory_entity(name: str) -> str:
    """Entity path of the trajectory of pose source `name`: `world/trajectory/<name>`."""
    name = str(name).strip("/")
    if not name or name == "ground_truth":
        raise ValueError(f"trajectory name {name!r} is empty or reserved for the ground truth")
    return f"{TRAJECTORY_ROOT}/{name}"


def entities_per_frame(trajectory_name: str = DEFAULT_TRAJECTORY_NAME, *,
                       depth_error: bool = False, lidar: bool = False,
                       abs_rel: bool = False) -> tuple[str, ...]:
    """Every entity path that must hold data at every frame of a run.

    `log_frame` always logs the camera, image, depth, confidence and pose status
    entities; the error map, the LiDAR points and AbsRel only where they are
    given (pass True when the run has ground truth / LiDAR at every frame).
    The estimated trajectory holds data at every frame when it is logged per
    frame (or once, statically: static data counts for every frame).
    """
    paths = [CAMERA, IMAGE, DEPTH_FUSE, DEPTH_SINGLE, DEPTH_MULTI,
             CONF_SINGLE, CONF_MULTI, CONF_WARP, POSE_STATUS, POSE_STATUS_CODE,
             trajectory_entity(trajectory_name)]
    if depth_error:
        paths.append(DEPTH_ERROR)
    if lidar:
        paths.append(LIDAR)
    if abs_rel:
        paths.append(ABS_REL)
    return tuple(paths)


#: The entities that hold data at every frame of every run (default trajectory name).
ENTITIES_PER_FRAME: tuple[str, ...] = entities_per_frame()

#: Components that must be present, per entity, at every frame (finer than entity paths).
#: "A|B" means either component will do.
COMPONENTS_PER_FRAME: dict[str, tuple[str, ...]] = {
    CAMERA: ("Transform3D:translation", "Transform3D:mat3x3",
             "Pinhole:image_from_camera", "Pinhole:resolution"),
    IMAGE: ("Image:buffer|EncodedImage:blob",),     # raw, or JPEG (jpeg_quality)
    DEPTH_FUSE: ("DepthImage:buffer|EncodedDepthImage:blob",),   # raw, or PNG (depth_encoding)
    DEPTH_SINGLE: ("DepthImage:buffer|EncodedDepthImage:blob",),
    DEPTH_MULTI: ("DepthImage:buffer|EncodedDepthImage:blob",),
    CONF_SINGLE: ("Image:buffer",),
    CONF_MULTI: ("Image:buffer",),
    CONF_WARP: ("Image:buffer",),
}


# --------------------------------------------------------------------------------------
# Blueprint
# --------------------------------------------------------------------------------------

#: The review layout's views by name, in reading order: what a reviewer looks for.
VIEW_MAP = "Map and trajectories"
VIEW_IMAGE = "Image"
VIEW_DEPTH_FUSE = "Depth fused (m)"
VIEW_DEPTH_SINGLE = "Depth single-view (m)"
VIEW_DEPTH_MULTI = "Depth multi-view (m)"
VIEW_CONF_SINGLE = "Confidence single-view"
VIEW_CONF_MULTI = "Confidence multi-view"
VIEW_CONF_WARP = "Fusion warp confidence"
VIEW_ERROR = "Depth error |d_fuse - gt| (m)"
VIEW_ABS_REL = "AbsRel (fused) per frame"
VIEW_POSE_STATUS = f"Pose status ({POSE_STATUS_LEGEND})"
VIEW_SUMMARY = "Run summary"
VIEW_STATUS_LOG = "Pose status log"
VIEW_NAMES: tuple[str, ...] = (
    VIEW_MAP, VIEW_IMAGE, VIEW_DEPTH_FUSE, VIEW_DEPTH_SINGLE, VIEW_DEPTH_MULTI,
    VIEW_CONF_SINGLE, VIEW_CONF_MULTI, VIEW_CONF_WARP, VIEW_ERROR, VIEW_ABS_REL,
    VIEW_POSE_STATUS, VIEW_SUMMARY, VIEW_STATUS_LOG)
#: The views a run that adapted adds (`make_blueprint(adaptation=True)`). The loss is on
#: its own timeline, so its plot fills when the time panel shows `adapt_step`.
VIEW_ADAPT_LOSS = "Adaptation loss per step (timeline adapt_step)"
VIEW_ADAPT_BEFORE = "Fused depth unadapted (m)"
VIEW_ADAPT_AFTER = "Fused depth adapted (m)"
ADAPTATION_VIEW_NAMES: tuple[str, ...] = (VIEW_ADAPT_LOSS, VIEW_ADAPT_BEFORE, VIEW_ADAPT_AFTER)


def adaptation_views() -> rrb.Horizontal:
    """The adaptation row (`ADAPTATION_VIEW_NAMES`): the loss over the steps, then the
    compared frames' fused depth unadapted and adapted side by side (the depth colour map
    and range of every depth view)."""
    return rrb.Horizontal(
        rrb.TimeSeriesView(name=VIEW_ADAPT_LOSS, origin=f"/{ADAPT_LOSS}",
                           plot_legend=rrb.PlotLegend(visible=False)),
        rrb.Spatial2DView(name=VIEW_ADAPT_BEFORE, origin=f"/{ADAPT_BEFORE}"),
        rrb.Spatial2DView(name=VIEW_ADAPT_AFTER, origin=f"/{ADAPT_AFTER}"),
        column_shares=[2, 2, 2],
        name="Adaptation",
    )


def make_blueprint(adaptation: bool = False) -> rrb.Blueprint:
    """The review layout (`VIEW_NAMES`), usable without touching it; with `adaptation`, a
    last row of `adaptation_views()` (`ADAPTATION_VIEW_NAMES`).

    Top left, the 3D map: the growing TSDF map, the estimated and ground-truth
    trajectories, the LiDAR scan and the current camera (frustum, image, fused
    depth cloud). Top right, the current frame's 2D maps: image, the three depth
    maps (one colour map, one range: `DEPTH_COLORMAP` over `DEPTH_COLORMAP_RANGE`), the
    three confidences (grey, 0..1) and the depth error (`ERROR_COLORMAP_RANGE`). Bottom:
    AbsRel and the pose status over the frames, the run's summary (shown first)
    and the pose-status log.
    """

    def view2d(name: str, entity: str) -> rrb.Spatial2DView:
        # Origin at the pinhole so every 2D view lives in the camera's image space.
        return rrb.Spatial2DView(name=name, origin=CAMERA, contents=f"/{entity}")

    world = rrb.Spatial3DView(
        name=VIEW_MAP,
        origin=WORLD,
        contents=[
            "+ $origin/**",
            # One depth cloud in 3D (the fused one); the other 2D maps stay out of
            # the frustum so it shows only the image.
            f"- /{DEPTH_SINGLE}",
            f"- /{DEPTH_MULTI}",
            f"- /{CAMERA}/confidence/**",
            f"- /{DEPTH_ERROR}",
        ],
    )
    frame = rrb.Grid(
        view2d(VIEW_IMAGE, IMAGE),
        view2d(VIEW_DEPTH_FUSE, DEPTH_FUSE),
        view2d(VIEW_DEPTH_SINGLE, DEPTH_SINGLE),
        view2d(VIEW_DEPTH_MULTI, DEPTH_MULTI),
        view2d(VIEW_CONF_SINGLE, CONF_SINGLE),
        view2d(VIEW_CONF_MULTI, CONF_MULTI),
        view2d(VIEW_CONF_WARP, CONF_WARP),
        view2d(VIEW_ERROR, DEPTH_ERROR),
        grid_columns=2,
        name="Current frame",
    )
    codes = [int(s) for s in PoseStatus]
    plots = rrb.Horizontal(
        rrb.TimeSeriesView(name=VIEW_ABS_REL, origin=f"/{ABS_REL}",
                           plot_legend=rrb.PlotLegend(visible=False)),
        rrb.TimeSeriesView(name=VIEW_POSE_STATUS, origin=f"/{POSE_STATUS_CODE}",
                           axis_y=rrb.ScalarAxis(range=(min(codes) - 0.5, max(codes) + 0.5)),
                           plot_legend=rrb.PlotLegend(visible=False)),
        rrb.Tabs(
            rrb.TextDocumentView(name=VIEW_SUMMARY, origin=f"/{SUMMARY}"),
            rrb.TextLogView(name=VIEW_STATUS_LOG, origin=f"/{POSE_STATUS}"),
            active_tab=0,
        ),
        column_shares=[2, 2, 2],
    )
    rows = [rrb.Horizontal(world, frame, column_shares=[3, 2]), plots]
    if adaptation:
        rows.append(adaptation_views())
    return rrb.Blueprint(
        rrb.Vertical(*rows, row_shares=[3, 1, 1][:len(rows)]),
        # The recordings list stays open (several runs are compared by switching
        # there); the selection panel would only take room from the views.
        rrb.BlueprintPanel(state="expanded"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(state="collapsed"),
    )


# --------------------------------------------------------------------------------------
# Validation helpers
# --------------------------------------------------------------------------------------

def _pose(T, what: str) -> np.ndarray:
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4):
        raise ValueError(f"{what}: expected a (4, 4) camera-to-world matrix, got shape {T.shape}")
    if not np.all(np.isfinite(T)):
        raise ValueError(f"{what}: pose has non-finite values")
    return T


def _poses(T, what: str) -> np.ndarray:
    T = np.asarray(T, dtype=np.float64)
    if T.ndim != 3 or T.shape[1:] != (4, 4):
        raise ValueError(f"{what}: expected (N, 4, 4) poses, got shape {T.shape}")
    return T


def _map2d(a, shape: tuple[int, int], what: str) -> np.ndarray:
    a = np.asarray(a)
    if a.shape != shape:
        raise ValueError(f"{what}: expected shape {shape} (the image's H, W), got {a.shape}")
    return np.ascontiguousarray(a, dtype=np.float32)


def _points(p, what: str) -> np.ndarray:
    p = np.asarray(p)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"{what}: expected (N, 3) points, got shape {p.shape}")
    return np.ascontiguousarray(p, dtype=np.float32)


# --------------------------------------------------------------------------------------
# Writer
# --------------------------------------------------------------------------------------

class RunRecording:
    """A rerun recording of one mapping run, written atomically to `path`.

    Use as a context manager, or call `close()`; nothing is at `path` before.

    path            target `.rrd` file (its folder is created)
    application_id  rerun application id ("afmap")
    recording_id    rerun recording id; None for a random one
    blueprint       True: the default review layout (`make_blueprint()`, sent again with
                    the adaptation views by `log_adaptation`);
                    a `rerun.blueprint.Blueprint`: that one; False/None: none
    jpeg_quality    1..100 stores the camera image as JPEG (`DEFAULT_JPEG_QUALITY`);
                    None stores it losslessly (raw pixels)
    depth_encoding  how the depth maps and the error map are stored (`DEPTH_ENCODINGS`):
                    "png" (the default), "uint16" or "float32"

    `RecordConfig` (configs/run.py, `record.*` of `afmap run`) carries the same options.
    """

    def __init__(self, path: str | Path, application_id: str = "afmap",
                 recording_id: str | None = None, blueprint: bool | rrb.Blueprint | None = True,
                 *, jpeg_quality: int | None = DEFAULT_JPEG_QUALITY,
                 depth_encoding: str = "png"):
        if depth_encoding not in DEPTH_ENCODINGS:
            raise ValueError(f"depth_encoding {depth_encoding!r}: expected one of "
                             f"{', '.join(DEPTH_ENCODINGS)}")
        if jpeg_quality is not None and not 1 <= int(jpeg_quality) <= 100:
            raise ValueError(f"jpeg_quality {jpeg_quality}: expected 1..100, or None (lossless)")
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{self.path.name}.", suffix=".partial.rrd",
                                   dir=self.path.parent)
        os.close(fd)
        self._tmp = Path(tmp)
        self._closed = False
        self._jpeg_quality = jpeg_quality
        self._depth_encoding = depth_encoding
        self._times: dict[int, float] = {}
        self._frames_logged = 0
        self._gt_logged: np.ndarray | None = None
        self._default_blueprint = blueprint is True
        self._pipe: rrd_sink.PipedFile | None = None
        try:
            self.rec = rr.RecordingStream(application_id=application_id,
                                          recording_id=recording_id)
            # The sink is set before anything is logged, so the file holds everything.
            if rrd_sink.available():
                self._pipe = rrd_sink.PipedFile(self._tmp, name=self.path)
                self.rec.save(self._pipe.sink)
            else:
                self.rec.save(self._tmp)
            if blueprint is True:
                blueprint = make_blueprint()
            if blueprint:
                self.rec.send_blueprint(blueprint, make_active=True, make_default=True)
            self.rec.log(WORLD, rr.ViewCoordinates.RDF, static=True)
        except BaseException:
            if self._pipe is not None:
                self._pipe.close_write_end()
            with contextlib.suppress(FileNotFoundError):
                self._tmp.unlink()
            raise

    # -- lifecycle ---------------------------------------------------------------------

    @property
    def recording_id(self) -> str:
        return str(self.rec.get_recording_id())

    def __enter__(self) -> "RunRecording":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            # Another error is on its way: a recording that cannot be finished is dropped
            # without a second error.
            self.abandon()

    def close(self) -> Path:
        """Flush, finish the file (footer) and move it onto `path`. Idempotent."""
        if not self._closed:
            self._finish(self.path)
        return self.path

    def abandon(self) -> None:
        """Finish what was logged as `<stem>.incomplete.rrd` (a run that stopped before its
        end), or drop it when it cannot be finished; `path` is left as it was. Idempotent;
        what the `with` block does when it raises."""
        with contextlib.suppress(Exception):
            self._finish(self.path.with_name(self.path.stem + ".incomplete.rrd"))

    def _finish(self, target: Path) -> None:
        if self._closed:
            return
        self._closed = True
        try:
            self._flush()
            # Closes the file sink: writes the footer (chunk manifest) and the file.
            self.rec.disconnect()
            if self._pipe is not None:
                self._pipe.finish(FLUSH_TIMEOUT_S)
        except BaseException:
            with contextlib.suppress(FileNotFoundError):
                self._tmp.unlink()
            raise
        os.replace(self._tmp, target)

    def _flush(self) -> None:
        """Wait (at most FLUSH_TIMEOUT_S) for what was logged to reach the file; OutputError
        naming the file when it did not, or when writing it failed (a full disk)."""
        try:
            self.rec.flush(timeout_sec=FLUSH_TIMEOUT_S)
        except RuntimeError as exc:  # rerun's timeout, or its file writer gone
            if self._pipe is not None:
                self._pipe.check()
            raise OutputError(f"the recording could not be written ({exc})", self.path) from None
        if self._pipe is not None:
            self._pipe.check()

    def _check_open(self) -> None:
        if self._closed:
            raise RuntimeError(f"recording {self.path} is already closed")

    def _set_time(self, index: int, time: float | None) -> None:
        index = int(index)
        self.rec.set_time("frame", sequence=index)
        if time is None:
            time = self._times.get(index)
        if time is None:
            self.rec.disable_timeline("time")
        else:
            self.rec.set_time("time", duration=float(time))

    # -- per frame ---------------------------------------------------------------------

    def log_frame(self, index: int, time: float, *, image: np.ndarray, K: np.ndarray,
                  T_w_cam: np.ndarray, d_fuse: np.ndarray, d_single: np.ndarray,
                  d_multi: np.ndarray, m_single: np.ndarray, m_multi: np.ndarray,
                  m_warp: np.ndarray, depth_error: np.ndarray | None = None,
                  lidar_points: np.ndarray | None = None, abs_rel: float | None = None,
                  status: PoseStatus | int | str = PoseStatus.TRACKED,
                  pose_choice: dict | None = None) -> None:
        """Log one frame at `frame=index`, `time=time` (seconds).

        image        (H, W) or (H, W, 3) uint8, the camera's image
        K            (3, 3) intrinsics of that image (pixels)
        T_w_cam      (4, 4) float64 camera-to-world pose
        d_fuse, d_single, d_multi
                     (H, W) float32 depth, metres, 0 invalid
        m_single, m_multi, m_warp
                     (H, W) float32 confidences in [0, 1]
        depth_error  (H, W) float32 |d_fuse - gt| where gt exists, 0 elsewhere; or None
        lidar_points (N, 3) LiDAR points in the world frame; or None
        abs_rel      AbsRel of d_fuse for this frame; None (or NaN) when there is no gt
        status       pose status: a `PoseStatus`, its value or its name in any case
                     ("tracked", "recovered", "interpolated", "lost")
        pose_choice  AFNet-Pose's choice (`PoseChoice.summary()`: per source "predicted",
                     "ssim_input", "ssim_predicted"), or None without the module
        """
        self._check_open()
        image = np.asarray(image)
        if image.dtype != np.uint8 or not (image.ndim == 2 or (image.ndim == 3 and image.shape[2] == 3)):
            raise ValueError(f"frame {index}: image must be (H, W) or (H, W, 3) uint8, "
                             f"got {image.dtype} {image.shape}")
        H, W = image.shape[:2]
        K = np.asarray(K, dtype=np.float64)
        if K.shape != (3, 3):
            raise ValueError(f"frame {index}: K must be (3, 3), got {K.shape}")
        T = _pose(T_w_cam, f"frame {index}: T_w_cam")
        depths = {e: _map2d(d, (H, W), f"frame {index}: {n}") for e, n, d in (
            (DEPTH_FUSE, "d_fuse", d_fuse), (DEPTH_SINGLE, "d_single", d_single),
            (DEPTH_MULTI, "d_multi", d_multi))}
        confs = {e: _map2d(m, (H, W), f"frame {index}: {n}") for e, n, m in (
            (CONF_SINGLE, "m_single", m_single), (CONF_MULTI, "m_multi", m_multi),
            (CONF_WARP, "m_warp", m_warp))}
        err = None if depth_error is None else _map2d(depth_error, (H, W), f"frame {index}: depth_error")
        lidar = None if lidar_points is None else _points(lidar_points, f"frame {index}: lidar_points")

        self._times[int(index)] = float(time)
        self._set_time(index, time)
        rec = self.rec
        rec.log(CAMERA, rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3]))
        rec.log(CAMERA, rr.Pinhole(image_from_camera=K, resolution=[W, H],
                                   camera_xyz=rr.ViewCoordinates.RDF))
        img = rr.Image(image, color_model="L" if image.ndim == 2 else "RGB")
        if self._jpeg_quality is not None:
            img = img.compress(jpeg_quality=int(self._jpeg_quality))
        rec.log(IMAGE, img)
        for entity, d in depths.items():
            rec.log(entity, self._depth(d, DEPTH_COLORMAP, DEPTH_COLORMAP_RANGE))
        for entity, m in confs.items():
            # 8 bits are all a grey view can show, and a quarter of float32's bytes.
            grey = np.round(np.clip(np.nan_to_num(m), 0.0, 1.0) * 255).astype(np.uint8)
            rec.log(entity, rr.Image(grey, color_model="L"))
        if err is not None:
            # A depth image only for its colour map; it is kept out of the 3D view.
            rec.log(DEPTH_ERROR, self._depth(err, ERROR_COLORMAP, ERROR_COLORMAP_RANGE))
        if lidar is not None:
            rec.log(LIDAR, rr.Points3D(lidar, radii=rr.Radius.ui_points(1.0)))
        if abs_rel is not None and math.isfinite(float(abs_rel)):
            rec.log(ABS_REL, rr.Scalars(float(abs_rel)))
        pose_status = PoseStatus.of(status)
        rec.log(POSE_STATUS, rr.TextLog(pose_status.name.lower(), level=_STATUS_LEVEL[pose_status]))
        rec.log(POSE_STATUS_CODE, rr.Scalars(float(pose_status)))
        if pose_choice is not None:
            rec.log(POSE_CORRECTION_SHARE, rr.Scalars(float(np.mean(pose_choice["predicted"]))))
            rec.log(POSE_CORRECTION_SSIM_INPUT, rr.Scalars(float(np.mean(pose_choice["ssim_input"]))))
            rec.log(POSE_CORRECTION_SSIM_PREDICTED,
                    rr.Scalars(float(np.mean(pose_choice["ssim_predicted"]))))
        self._frames_logged += 1
        if self._frames_logged % FLUSH_EVERY_FRAMES == 0:
            # Wait for the file sink to catch up: on busy cores its encoder falls
            # behind and the queued chunks would pile up in memory.
            self._flush()

    def _depth(self, d: np.ndarray, colormap: str, metres: tuple[float, float]):
        """The depth image archetype of `d` (float32 metres, 0 invalid) as `depth_encoding`
        says; the colour map's range is given in the stored unit, so it is `metres` in all."""
        if self._depth_encoding == "float32":
            return rr.DepthImage(d, meter=1.0, colormap=colormap, depth_range=metres)
        u = DEPTH_UNITS_PER_METRE
        q = np.round(np.clip(np.nan_to_num(d, nan=0.0, posinf=0.0, neginf=0.0), 0.0,
                             65535.0 / u) * u).astype(np.uint16)
        rng = (metres[0] * u, metres[1] * u)
        if self._depth_encoding == "uint16":
            return rr.DepthImage(q, meter=u, colormap=colormap, depth_range=rng)
        import cv2

        ok, png = cv2.imencode(".png", q, [cv2.IMWRITE_PNG_COMPRESSION, 1])
        if not ok:
            raise ValueError("the depth map could not be encoded as a 16-bit PNG")
        return rr.EncodedDepthImage(blob=png.tobytes(), media_type=rr.MediaType.PNG, meter=u,
                                    colormap=colormap, depth_range=rng)

    def log_trajectories(self, estimated: np.ndarray, ground_truth: np.ndarray | None = None,
                         name: str = DEFAULT_TRAJECTORY_NAME, *, index: int | None = None,
                         time: float | None = None) -> None:
        """Log trajectories as line strips of camera centres (T[:3, 3] of each pose).

        estimated     (N, 4, 4) T_w_cam poses of source `name`, under
                      `world/trajectory/<name>`.
                      With `index`: the growing prefix up to this frame, logged at
                      `frame=index` (call it every frame; each frame then shows the
                      trajectory so far). Without `index`: the whole trajectory,
                      logged once, statically (visible at every frame).
        ground_truth  (N, 4, 4) or None, under `world/trajectory/ground_truth`;
                      logged statically, and again only when it changes (so it can
                      be passed in full at every call at no cost).
        time          seconds for the `time` timeline; defaults to the time given to
                      `log_frame` for this index.
        """
        self._check_open()
        entity = trajectory_entity(name)
        est = _poses(estimated, f"trajectory {name!r}")
        if index is None:
            self.rec.log(entity, self._strip(est, [230, 90, 30]), static=True)
        else:
            self._set_time(index, time)
            self.rec.log(entity, self._strip(est, [230, 90, 30]))
        if ground_truth is not None:
            gt = _poses(ground_truth, "ground-truth trajectory")
            if self._gt_logged is None or self._gt_logged.shape != gt.shape \
                    or not np.array_equal(self._gt_logged, gt):
                self.rec.log(GROUND_TRUTH_TRAJECTORY, self._strip(gt, [40, 200, 80]), static=True)
                self._gt_logged = gt.copy()

    @staticmethod
    def _strip(T: np.ndarray, colour) -> rr.LineStrips3D:
        centres = np.ascontiguousarray(T[:, :3, 3], dtype=np.float32)
        return rr.LineStrips3D([centres], colors=[colour], radii=rr.Radius.ui_points(2.0))

    def log_map(self, index: int, points: np.ndarray, colours: np.ndarray | None = None,
                *, time: float | None = None) -> None:
        """Log the fused map so far, (M, 3) world points and (M, 3) uint8 colours, at `frame=index`."""
        self._check_open()
        pts = _points(points, "map points")
        cols = None
        if colours is not None:
            cols = np.asarray(colours)
            if cols.shape != pts.shape or cols.dtype != np.uint8:
                raise ValueError(f"map colours: expected {pts.shape} uint8, got {cols.dtype} {cols.shape}")
        self._set_time(index, time)
        self.rec.log(MAP, rr.Points3D(pts, colors=cols, radii=rr.Radius.ui_points(1.5)))

    def log_adaptation(self, losses: list[float], frames: dict[int, tuple[np.ndarray, np.ndarray]]
                       ) -> None:
        """Sequence adaptation (afnet/adaptation.py): the loss of each step on its own
        `adapt_step` timeline under `adaptation/loss`, and for a few frames the fused depth
        unadapted against adapted, (H, W) float32 metres each, under
        `adaptation/before` and `adaptation/after` at `frame=index`.

        A recording with the default layout gets it again with the adaptation views
        (`make_blueprint(adaptation=True)`, the newest blueprint is the one the viewer
        opens): the run only knows whether it adapted after the recording is open."""
        self._check_open()
        if self._default_blueprint and (losses or frames):
            self.rec.send_blueprint(make_blueprint(adaptation=True), make_active=True,
                                    make_default=True)
        for step, value in enumerate(losses):
            self.rec.set_time("adapt_step", sequence=step)
            self.rec.log(ADAPT_LOSS, rr.Scalars(float(value)))
        self.rec.disable_timeline("adapt_step")
        for index, (before, after) in sorted(frames.items()):
            self._set_time(index, None)
            self.rec.log(ADAPT_BEFORE, self._depth(np.asarray(before, np.float32), DEPTH_COLORMAP,
                                                   DEPTH_COLORMAP_RANGE))
            self.rec.log(ADAPT_AFTER, self._depth(np.asarray(after, np.float32), DEPTH_COLORMAP,
                                                  DEPTH_COLORMAP_RANGE))

    def log_summary(self, text: str) -> None:
        """Log the run's summary as a Markdown document (static: shown at every frame)."""
        self._check_open()
        self.rec.log(SUMMARY, rr.TextDocument(str(text), media_type=rr.MediaType.MARKDOWN),
                     static=True)


# --------------------------------------------------------------------------------------
# Reading frames back (report.html's frames)
# --------------------------------------------------------------------------------------

def _norm(entity_path: str) -> str:
    return "/".join(p for p in str(entity_path).split("/") if p)


_CHANNEL_DTYPES = {6: np.uint8, 7: np.int8, 8: np.uint16, 9: np.int16, 10: np.uint32,
                   11: np.int32, 33: np.float16, 34: np.float32, 35: np.float64}
_CHANNELS = {1: 1, 2: 3, 3: 4, 4: 3, 5: 4}      # ColorModel: L, RGB, RGBA, BGR, BGRA


def _raw_image(buf: bytes, fmt: dict) -> np.ndarray:
    dtype = _CHANNEL_DTYPES.get(fmt.get("channel_datatype") or 6, np.uint8)
    channels = _CHANNELS.get(fmt.get("color_model") or 1, 1)
    a = np.frombuffer(buf, dtype=dtype)
    shape = (fmt["height"], fmt["width"]) + ((channels,) if channels > 1 else ())
    a = a.reshape(shape)
    if fmt.get("color_model") in (4, 5):              # BGR(A) -> RGB(A)
        a = a[..., [2, 1, 0] + ([3] if channels == 4 else [])]
    return a


def _first(value):
    return value[0] if isinstance(value, list) else value


def read_frame_images(path: str | Path, entities: Iterable[str]) -> dict[str, dict[int, np.ndarray]]:
    """entity -> frame -> the image logged there, decoded whatever its encoding: an
    Image (raw pixels) or EncodedImage (JPEG) as uint8 (H, W) or (H, W, 3) RGB; a
    DepthImage (any channel type) or EncodedDepthImage (16-bit PNG) as float32 metres
    (the stored value / its meter; 0 invalid)."""
    import cv2
    from rerun.chunk import RrdReader

    wanted = {_norm(e) for e in entities}
    out: dict[str, dict[int, np.ndarray]] = {e: {} for e in wanted}
    for chunk in RrdReader(Path(path)).stream():
        entity = _norm(chunk.entity_path)
        if entity not in wanted or chunk.is_static or "frame" not in chunk.timeline_names:
            continue
        batch = chunk.to_record_batch()
        names = batch.schema.names
        col = {n: batch.column(n).to_pylist() for n in names if ":" in n}
        frames = batch.column("frame").to_pylist()
        for row, f in enumerate(frames):
            def get(name):
                v = col.get(name)
                return None if v is None or v[row] is None else _first(v[row])
            img = None
            for arch in ("DepthImage", "Image"):
                buf, fmt = get(f"{arch}:buffer"), get(f"{arch}:format")
                if buf is not None and fmt is not None:
                    img = _raw_image(bytes(buf), fmt)
                    if arch == "DepthImage":
                        img = img.astype(np.float32) / np.float32(get("DepthImage:meter") or 1.0)
                    break
            for arch in ("EncodedDepthImage", "EncodedImage"):
                blob = get(f"{arch}:blob")
                if img is None and blob is not None:
                    a = cv2.imdecode(np.frombuffer(bytes(blob), np.uint8), cv2.IMREAD_UNCHANGED)
                    if a is None:
                        raise ValueError(f"{path}: {entity} at frame {f}: the {arch} blob "
                                         "does not decode")
                    if arch == "EncodedDepthImage":
                        img = a.astype(np.float32) / np.float32(get(f"{arch}:meter") or 1.0)
                    else:
                        img = cv2.cvtColor(a, cv2.COLOR_BGR2RGB) if a.ndim == 3 else a
            if img is not None:
                out[entity][int(f)] = img
    return out


# --------------------------------------------------------------------------------------
# The rerun CLI (afmap view's viewer, the tests' `rerun rrd verify`)
# --------------------------------------------------------------------------------------

def rerun_executable() -> str | None:
    """The `rerun` CLI of this Python environment, else the one on PATH, else None."""
    beside = Path(sys.executable).parent / "rerun"
    if beside.is_file() and os.access(beside, os.X_OK):
        return str(beside)
    return shutil.which("rerun")


# --------------------------------------------------------------------------------------
# Reading a run's final geometry back (afmap view's comparison, report.html's top view)
@dataclasses.dataclass
class FinalGeometry:
    """What a run's recording ends with (world frame, metres)."""

    trajectories: dict[str, np.ndarray]      # source name -> (N, 3) camera centres
    ground_truth: np.ndarray | None          # (N, 3)
    map_points: np.ndarray | None            # (M, 3)
    map_colours: np.ndarray | None           # (M, 3) uint8


def check_recording(rrd: str | Path) -> None:
    """DataError naming `rrd` unless rerun can read it as a recording: its header and its
    footer's table of contents (fast), or every chunk where there is no footer (a
    truncated file, or one of an older rerun)."""
    import warnings

    from rerun.chunk import RrdReader

    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            reader = RrdReader(Path(rrd))
            stores = reader.recordings
        if any("footer" in str(w.message) for w in caught):  # truncated, or older: read it all
            for _ in reader.stream():
                pass
    except Exception as exc:  # noqa: BLE001 - rerun raises RuntimeError or worse on garbage
        why = " ".join(str(exc).split()).replace(f"Failed to read RRD file at {rrd}: ", "")
        raise DataError(f"cannot be read as a rerun recording ({why}); expected a complete "
                        ".rrd written by afmap run (run the run again to write it anew)",
                        rrd) from None
    if not stores:
        raise DataError("a rerun file without a recording in it; expected the .rrd of an "
                        "afmap run", rrd)


def read_final_geometry(rrd: Path) -> FinalGeometry:
    """The last trajectory, ground truth and map logged in the recording `rrd`."""
    from rerun.chunk import RrdReader

    last: dict[str, tuple[int, object]] = {}     # entity -> (frame, row batch, row index)
    trajectories: dict[str, np.ndarray] = {}
    gt = None
    try:
        chunks = list(RrdReader(rrd).stream())
    except Exception as exc:  # a damaged file is the user's to know about, in one line
        raise DataError(f"cannot be read as a rerun recording: {exc}", rrd) from None
    for chunk in chunks:
        entity = chunk.entity_path.strip("/")
        is_traj = entity.startswith(TRAJECTORY_ROOT + "/")
        if not (is_traj or entity == MAP):
            continue
        batch = chunk.to_record_batch()
        column = "LineStrips3D:strips" if is_traj else "Points3D:positions"
        if column not in batch.schema.names:
            continue
        if chunk.is_static:
            frames = [np.iinfo(np.int64).max] * batch.num_rows
        elif "frame" in chunk.timeline_names:
            frames = batch.column("frame").to_pylist()
        else:
            continue
        values = batch.column(column).to_pylist()
        for row, (f, v) in enumerate(zip(frames, values)):
            if v is None:
                continue
            if entity not in last or f >= last[entity][0]:
                last[entity] = (f, batch, row)
    for entity, (_, batch, row) in last.items():
        if entity == MAP:
            continue
        strips = batch.column("LineStrips3D:strips").to_pylist()[row]
        centres = np.asarray(strips[0], dtype=np.float64).reshape(-1, 3)
        if entity == GROUND_TRUTH_TRAJECTORY:
            gt = centres
        else:
            trajectories[entity.removeprefix(TRAJECTORY_ROOT + "/")] = centres
    pts = cols = None
    if MAP in last:
        _, batch, row = last[MAP]
        pts = np.asarray(batch.column("Points3D:positions").to_pylist()[row], np.float32)
        if "Points3D:colors" in batch.schema.names:
            c = batch.column("Points3D:colors").to_pylist()[row]
            if c:
                rgba = np.asarray(c, dtype=np.uint32)
                cols = np.stack([(rgba >> 24) & 255, (rgba >> 16) & 255, (rgba >> 8) & 255],
                                axis=1).astype(np.uint8)
    return FinalGeometry(trajectories, gt, pts, cols)
