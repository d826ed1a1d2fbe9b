"""Reading a run's rerun recording back (written by pipeline/mapping/recording.py).

`read_frame_images` decodes the images logged per frame (report.html's frames),
`read_final_geometry` what a recording ends with (the last trajectories, ground truth and
map: afmap view's comparison, report.html's top view), `check_recording` whether rerun can
read the file at all, and `rerun_executable` finds the rerun CLI (afmap view's viewer, the
tests' `rerun rrd verify`). The entity paths are pipeline/mapping/recording_layout.py; the
tests' readers and checkers (what a recording lacks) are pipeline/mapping/recording_checks.py.
"""
from __future__ import annotations

import dataclasses
import os
import shutil
import sys
from pathlib import Path
from typing import Iterable

import numpy as np

from afmap_core.errors import DataError
from pipeline.mapping.recording_layout import GROUND_TRUTH_TRAJECTORY, MAP, TRAJECTORY_ROOT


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
