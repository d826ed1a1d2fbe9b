"""Reading a run's recording back and checking it: what the tests and
benchmarks/kill_resume.py use to see that a recording (pipeline/mapping/recording.py) holds
every entity at every frame, opens with its blueprint, and verifies with rerun's own CLI.

`check_recording` here lists what a recording lacks (entities, components, the blueprint);
`pipeline.mapping.recording_reader.check_recording` only asks whether rerun can read the file.
(Moved from tests/ so that benchmarks import nothing from tests.)"""
from __future__ import annotations

import dataclasses
import subprocess
from pathlib import Path
from typing import Iterable, Mapping, Sequence

import numpy as np
from rerun.chunk import RrdReader

from pipeline.mapping.recording_layout import CAMERA, COMPONENTS_PER_FRAME, ENTITIES_PER_FRAME, MAP
from pipeline.mapping.recording_reader import _norm, rerun_executable


@dataclasses.dataclass
class RecordingIndex:
    """What a recording holds, per entity path (normalised: no leading "/").

    frames      entity -> `frame` values of its rows on the `frame` timeline
    components  (entity, component) -> `frame` values where that component is non-null
    static      entities with static data (visible at every frame)
    static_components  (entity, component) pairs with static data
    """
    frames: dict[str, set[int]]
    components: dict[tuple[str, str], set[int]]
    static: set[str]
    static_components: set[tuple[str, str]]


_ROW_ID = "rerun.controls.RowId"


def read_recording_index(path: str | Path, timeline: str = "frame") -> RecordingIndex:
    """Read every chunk of the first recording store in `path` (not the blueprint)."""
    reader = RrdReader(Path(path))
    frames: dict[str, set[int]] = {}
    components: dict[tuple[str, str], set[int]] = {}
    static: set[str] = set()
    static_components: set[tuple[str, str]] = set()
    for chunk in reader.stream():
        entity = _norm(chunk.entity_path)
        if entity.startswith("__"):          # /__properties (recording properties)
            continue
        if chunk.is_empty:
            continue
        batch = chunk.to_record_batch()
        timelines = set(chunk.timeline_names)
        comp_names = [n for n in batch.schema.names if n != _ROW_ID and n not in timelines]
        if chunk.is_static:
            static.add(entity)
            for name in comp_names:
                if batch.column(name).null_count < batch.num_rows:
                    static_components.add((entity, name))
            continue
        if timeline not in timelines:
            continue
        values = batch.column(timeline).to_numpy(zero_copy_only=False)
        frames.setdefault(entity, set()).update(int(v) for v in values)
        for name in comp_names:
            col = batch.column(name)
            valid = values if col.null_count == 0 else \
                values[~col.is_null().to_numpy(zero_copy_only=False)]
            components.setdefault((entity, name), set()).update(int(v) for v in valid)
    return RecordingIndex(frames, components, static, static_components)


def read_recording(path: str | Path) -> dict[str, set[int]]:
    """Entity path (no leading "/") -> set of `frame` indices at which it holds data.

    Static entities (summary, a once-logged trajectory, ...) are not listed here;
    see `read_recording_index(path).static`.
    """
    return read_recording_index(path).frames


def check_recording(path: str | Path, frames: Iterable[int],
                    required: Iterable[str] = ENTITIES_PER_FRAME, *,
                    components: Mapping[str, Sequence[str]] | None = COMPONENTS_PER_FRAME,
                    require_blueprint: bool = True) -> list[str]:
    """Human-readable problems: required entities (and components) missing at frames.

    An entity with static data counts as present at every frame. `components`
    maps entity -> component names (e.g. "Transform3D:translation"; "A|B" for
    either of two) that must also be present at every frame; entities of it not in `required` are ignored.
    `require_blueprint`: the file must carry a blueprint store (the layout).
    An empty list means the recording is complete.
    """
    path = Path(path)
    if not path.is_file():
        return [f"{path}: no such file"]
    try:
        idx = read_recording_index(path)
    except Exception as exc:  # an unreadable file is a problem to report, not a crash
        return [f"{path}: cannot be read: {exc}"]
    frames = sorted({int(f) for f in frames})
    required = [_norm(e) for e in required]
    problems: list[str] = []

    def missing_msg(what: str, missing: list[int]) -> str:
        shown = ", ".join(str(f) for f in missing[:10]) + (" ..." if len(missing) > 10 else "")
        return f"{what} missing at {len(missing)} of {len(frames)} frames: {shown}"

    for entity in required:
        if entity in idx.static:
            continue
        have = idx.frames.get(entity)
        if not have:
            problems.append(f"entity {entity} never logged on the frame timeline")
            continue
        missing = [f for f in frames if f not in have]
        if missing:
            problems.append(missing_msg(f"entity {entity}", missing))
    for entity, comps in (components or {}).items():
        entity = _norm(entity)
        if entity not in required or entity not in idx.frames:
            continue
        for comp in comps:
            alternatives = comp.split("|")
            if any((entity, c) in idx.static_components for c in alternatives):
                continue
            have = set().union(*(idx.components.get((entity, c), set()) for c in alternatives))
            # Only where the entity has rows: missing rows are reported above.
            missing = [f for f in frames if f in idx.frames[entity] and f not in have]
            if missing:
                problems.append(missing_msg(f"component {comp} of {entity}", missing))
    if require_blueprint and not has_blueprint(path):
        problems.append(f"{path}: no blueprint in the file (it would open without the review layout)")
    return problems


def has_blueprint(path: str | Path) -> bool:
    """Whether the file holds a non-empty blueprint store."""
    reader = RrdReader(Path(path))
    for store in reader.blueprints():
        for chunk in reader.stream(store=store):
            if not chunk.is_empty:
                return True
    return False


def read_blueprint_view_names(path: str | Path) -> set[str]:
    """The display names of the views of the blueprint(s) the file carries (`VIEW_NAMES`)."""
    reader = RrdReader(Path(path))
    names: set[str] = set()
    for store in reader.blueprints():
        for chunk in reader.stream(store=store):
            if not _norm(chunk.entity_path).startswith("view/"):
                continue
            batch = chunk.to_record_batch()
            if "ViewBlueprint:display_name" in batch.schema.names:
                for value in batch.column("ViewBlueprint:display_name").to_pylist():
                    names.update(v for v in (value or []) if v)
    return names


def read_camera_poses(path: str | Path, entity: str = CAMERA) -> dict[int, np.ndarray]:
    """frame -> (4, 4) float64 T_w_cam as logged at `entity` (float32 precision)."""
    trans: dict[int, np.ndarray] = {}
    rots: dict[int, np.ndarray] = {}
    for batch in _frame_batches(path, entity):
        names = batch.schema.names
        if "Transform3D:translation" not in names and "Transform3D:mat3x3" not in names:
            continue
        fr = batch.column("frame").to_pylist()
        t_col = batch.column("Transform3D:translation").to_pylist() if "Transform3D:translation" in names else None
        r_col = batch.column("Transform3D:mat3x3").to_pylist() if "Transform3D:mat3x3" in names else None
        for i, f in enumerate(fr):
            if t_col is not None and t_col[i]:
                trans[int(f)] = np.asarray(t_col[i][0], dtype=np.float64)
            if r_col is not None and r_col[i]:
                # rerun stores Mat3x3 column-major.
                rots[int(f)] = np.asarray(r_col[i][0], dtype=np.float64).reshape(3, 3).T
    poses = {}
    for f in sorted(set(trans) | set(rots)):
        T = np.eye(4)
        T[:3, :3] = rots.get(f, np.eye(3))
        T[:3, 3] = trans.get(f, np.zeros(3))
        poses[f] = T
    return poses


def verify_with_cli(path: str | Path, timeout: float = 120.0) -> tuple[bool, str]:
    """Run `rerun rrd verify path`; (ok, combined output)."""
    exe = rerun_executable()
    if exe is None:
        return False, "rerun executable not found (next to python or on PATH)"
    try:
        proc = subprocess.run([exe, "rrd", "verify", str(path)], capture_output=True, text=True,
                              timeout=timeout)
    except subprocess.TimeoutExpired as exc:
        return False, f"rerun rrd verify timed out after {timeout} s: {exc}"
    output = (proc.stdout or "") + (proc.stderr or "")
    return proc.returncode == 0, output.strip()


def read_point_counts(path: str | Path, entity: str = MAP) -> dict[int, int]:
    """Points logged under `entity` (a Points3D) at each frame of the recording at `path`."""
    counts: dict[int, int] = {}
    for batch in _frame_batches(path, entity):
        if "Points3D:positions" not in batch.schema.names:
            continue
        frames = batch.column("frame").to_pylist()
        positions = batch.column("Points3D:positions").to_pylist()
        for f, p in zip(frames, positions):
            if p is not None:
                counts[int(f)] = len(p)
    return counts


def _column_by_frame(path: str | Path, entity: str, column: str) -> dict[int, object]:
    """frame -> the non-null value of `column` logged under `entity` (the last one per frame)."""
    out: dict[int, object] = {}
    for batch in _frame_batches(path, entity):
        if column not in batch.schema.names:
            continue
        for f, v in zip(batch.column("frame").to_pylist(), batch.column(column).to_pylist()):
            if v is not None:
                out[int(f)] = v
    return out


def read_scalars(path: str | Path, entity: str) -> dict[int, float]:
    """The Scalars logged under `entity` at each frame of the recording at `path`."""
    return {f: float(v[0]) for f, v in _column_by_frame(path, entity, "Scalars:scalars").items()}


def read_text_logs(path: str | Path, entity: str) -> dict[int, str]:
    """The TextLog text logged under `entity` at each frame of the recording at `path`."""
    return {f: v[0] if isinstance(v, list) else v
            for f, v in _column_by_frame(path, entity, "TextLog:text").items()}


def _frame_batches(path: str | Path, entity: str):
    """Record batches of the non-static chunks of `entity` on the `frame` timeline."""
    entity = _norm(entity)
    for chunk in RrdReader(Path(path)).stream():
        if _norm(chunk.entity_path) == entity and not chunk.is_static and "frame" in chunk.timeline_names:
            yield chunk.to_record_batch()
