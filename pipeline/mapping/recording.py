"""One rerun recording per mapping run (`run.rrd`): the writer, `RunRecording`.

`RunRecording` writes, per frame of a run, everything a reviewer needs to see
in the rerun viewer: the camera (pose and intrinsics), its image, the three
depth maps of AFNet (fused, single-view, multi-view), the three confidence
maps, the depth error against ground truth, the LiDAR scan, the per-frame
AbsRel, the pose status, the trajectories and the growing TSDF map. The file
carries a blueprint, so it opens laid out for review (`rerun run.rrd`). Where each
of them goes (the entity paths) and the blueprint are pipeline/mapping/recording_layout.py.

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

Reading a recording back (its frames' images, its final geometry, whether rerun can read
it) is pipeline/mapping/recording_reader.py; the tests' readers and checkers (what a
recording lacks) are pipeline/mapping/recording_checks.py.
"""
from __future__ import annotations

import contextlib
import math
import os
import tempfile
from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from afmap_core.errors import OutputError
from pipeline.mapping import rrd_sink
from pipeline.mapping.recording_layout import (
    ABS_REL, ADAPT_AFTER, ADAPT_BEFORE, ADAPT_LOSS, CAMERA, CONF_MULTI, CONF_SINGLE, CONF_WARP,
    DEFAULT_TRAJECTORY_NAME, DEPTH_COLORMAP, DEPTH_COLORMAP_RANGE, DEPTH_ERROR, DEPTH_FUSE,
    DEPTH_MULTI, DEPTH_SINGLE, ERROR_COLORMAP, ERROR_COLORMAP_RANGE, GROUND_TRUTH_TRAJECTORY,
    IMAGE, LIDAR, MAP, POSE_CORRECTION_SHARE, POSE_CORRECTION_SSIM_INPUT,
    POSE_CORRECTION_SSIM_PREDICTED, POSE_STATUS, POSE_STATUS_CODE, SUMMARY, WORLD,
    make_blueprint, trajectory_entity)
from slam_adapters.trajectory import PoseStatus

#: log_frame waits for the file to catch up every this many frames (bounds the queue).
FLUSH_EVERY_FRAMES = 10
#: The longest a flush of the recording may wait for the file (seconds), then OutputError.
FLUSH_TIMEOUT_S = 120.0

#: The pose status is `PoseStatus` and nothing else: `metrics/pose_status` logs its value
#: and `status/pose` its name in lower case, so the plot reads as poses.status.txt does.
_STATUS_LEVEL = {PoseStatus.TRACKED: "INFO", PoseStatus.RECOVERED: "WARN",
                 PoseStatus.INTERPOLATED: "WARN", PoseStatus.LOST: "ERROR"}

#: How the depth maps and the error map are stored (`RunRecording(depth_encoding=...)`,
#: `record.depth_encoding`): "png" 16-bit PNG (rr.EncodedDepthImage) and "uint16" raw 16-bit
#: (rr.DepthImage) hold metres x DEPTH_UNITS_PER_METRE as KITTI's depth PNGs do (3.9 mm
#: steps, up to 256 m, 0 invalid); "float32" holds the metres as computed.
DEPTH_ENCODINGS = ("png", "uint16", "float32")
DEPTH_UNITS_PER_METRE = 256.0
#: The camera image is stored as JPEG of this quality unless told otherwise (None: raw).
DEFAULT_JPEG_QUALITY = 90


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
        rec.log(POSE_STATUS, rr.TextLog(pose_status.label, level=_STATUS_LEVEL[pose_status]))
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
