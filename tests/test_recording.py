"""The run recording (pipeline/mapping/recording.py writes it, recording_layout.py lays it out,
recording_reader.py reads it back): written, read back, verified, checked."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from pipeline.mapping import recording as R
from pipeline.mapping import recording_layout as RL
from pipeline.mapping import recording_reader as RR
from pipeline.mapping import recording_checks as RC

H, W = 32, 64
N = 5
K = np.array([[50.0, 0.0, 32.0], [0.0, 48.0, 16.0], [0.0, 0.0, 1.0]])


def _pose(i: int) -> np.ndarray:
    """A camera driving forward (+z) while yawing a little: not symmetric, so a
    transposed rotation would show."""
    a = 0.1 * i
    T = np.eye(4)
    T[:3, :3] = [[np.cos(a), 0.0, np.sin(a)], [0.0, 1.0, 0.0], [-np.sin(a), 0.0, np.cos(a)]]
    T[:3, 3] = [0.2 * i, -0.05 * i, 1.5 * i]
    return T


def _frame(i: int, rng: np.random.Generator) -> dict:
    d = rng.uniform(1.0, 60.0, (H, W)).astype(np.float32)
    d[0, :] = 0.0                                        # invalid row
    gt = d * rng.uniform(0.9, 1.1, (H, W)).astype(np.float32)
    err = np.abs(d - gt).astype(np.float32)
    return dict(
        image=rng.integers(0, 256, (H, W, 3), dtype=np.uint8),
        K=K, T_w_cam=_pose(i),
        d_fuse=d, d_single=d * 1.05, d_multi=d * 0.95,
        m_single=rng.uniform(0, 1, (H, W)).astype(np.float32),
        m_multi=rng.uniform(0, 1, (H, W)).astype(np.float32),
        m_warp=rng.uniform(0, 1, (H, W)).astype(np.float32),
        depth_error=err,
        lidar_points=rng.normal(size=(100, 3)) + _pose(i)[:3, 3],
        abs_rel=float(np.mean(err[1:] / gt[1:])),
        status="lost" if i == 3 else "tracked",
    )


def _write(path: Path, skip: dict | None = None, n: int = N, **kwargs) -> list[dict]:
    """Write an n-frame recording; `skip` maps frame -> what to leave out there."""
    skip = skip or {}
    rng = np.random.default_rng(0)
    frames = []
    with R.RunRecording(path, recording_id="test-run", **kwargs) as rec:
        for i in range(n):
            f = _frame(i, rng)
            frames.append(f)
            args = dict(f)
            for key in skip.get(i, ()):
                if key in args:
                    args[key] = None
            rec.log_frame(i, 0.1 * i, **args)
            if "trajectory" not in skip.get(i, ()):
                est = np.stack([_pose(j) for j in range(i + 1)])
                gt = np.stack([_pose(j) for j in range(n)])
                rec.log_trajectories(est, gt, name="orb_stereo", index=i)
            if i % 2 == 0:
                pts = rng.normal(size=(50 * (i + 1), 3))
                rec.log_map(i, pts, rng.integers(0, 256, pts.shape, dtype=np.uint8))
        rec.log_summary("# Run\n\n| AbsRel | 0.05 |\n|---|---|\n")
    return frames


REQUIRED = RL.entities_per_frame("orb_stereo", depth_error=True, lidar=True, abs_rel=True)


@pytest.fixture(scope="module")
def run(tmp_path_factory) -> tuple[Path, list[dict]]:
    path = tmp_path_factory.mktemp("rec") / "out" / "run.rrd"
    frames = _write(path)
    return path, frames


def test_every_entity_at_every_frame(run):
    path, _ = run
    got = RC.read_recording(path)
    for entity in REQUIRED:
        assert got.get(entity) == set(range(N)), entity
    assert got[RL.MAP] == {0, 2, 4}
    assert RC.check_recording(path, range(N), REQUIRED) == []
    # The default list is a subset of what is logged at every frame.
    assert set(RL.ENTITIES_PER_FRAME) - {RL.trajectory_entity("estimated")} <= set(REQUIRED)
    idx = RC.read_recording_index(path)
    assert {RL.SUMMARY, RL.GROUND_TRUTH_TRAJECTORY, RL.WORLD} <= idx.static


def test_camera_poses_read_back_equal(run):
    path, _ = run
    poses = RC.read_camera_poses(path)
    assert sorted(poses) == list(range(N))
    for i in range(N):
        np.testing.assert_allclose(poses[i], _pose(i), atol=1e-6)   # float32 storage


def test_values_and_time_timeline_read_back(run):
    from rerun.chunk import RrdReader

    path, frames = run
    abs_rel, times, pinhole, depth = {}, {}, {}, {}
    for chunk in RrdReader(path).stream():
        ent = chunk.entity_path.strip("/")
        if chunk.is_static or "frame" not in chunk.timeline_names:
            continue
        b = chunk.to_record_batch()
        fr = b.column("frame").to_pylist()
        names = b.schema.names
        if ent == RL.ABS_REL:
            for f, v, t in zip(fr, b.column("Scalars:scalars").to_pylist(), b.column("time").to_pylist()):
                abs_rel[f] = v[0][0] if isinstance(v[0], list) else v[0]
                times[f] = t
        if ent == RL.CAMERA and "Pinhole:image_from_camera" in names:
            for f, k, res in zip(fr, b.column("Pinhole:image_from_camera").to_pylist(),
                                 b.column("Pinhole:resolution").to_pylist()):
                pinhole[f] = (np.asarray(k[0]).reshape(3, 3).T, list(res[0]))
    depth = RR.read_frame_images(path, [RL.DEPTH_FUSE])[RL.DEPTH_FUSE]
    assert sorted(abs_rel) == list(range(N))
    for i in range(N):
        assert abs_rel[i] == pytest.approx(frames[i]["abs_rel"])
        t = times[i]
        seconds = t.total_seconds() if hasattr(t, "total_seconds") else t / 1e9
        assert seconds == pytest.approx(0.1 * i, abs=1e-6)
        np.testing.assert_allclose(pinhole[i][0], K, rtol=1e-6)
        assert pinhole[i][1] == [W, H]
        # The default 16-bit PNG holds metres x 256: within half a step of what was logged.
        np.testing.assert_allclose(depth[i], frames[i]["d_fuse"], rtol=0, atol=0.5 / 256 + 1e-6)


@pytest.mark.parametrize("encoding", ["png", "uint16", "float32"])
def test_depth_encodings_read_back_with_one_colour_map_and_range(tmp_path, encoding):
    """Every encoding stores the depth maps and the error map with the colour map and a range
    that is DEPTH_COLORMAP_RANGE / ERROR_COLORMAP_RANGE in metres (given in the stored unit), and reads back
    as metres: exactly for float32, to 1/512 m for the 16-bit ones."""
    from rerun.chunk import RrdReader

    path = tmp_path / "run.rrd"
    frames = _write(path, n=2, depth_encoding=encoding, jpeg_quality=None)
    assert RC.check_recording(path, range(2), REQUIRED) == []
    got = RR.read_frame_images(path, [RL.DEPTH_FUSE, RL.DEPTH_SINGLE, RL.DEPTH_ERROR, RL.IMAGE])
    tol = 0.0 if encoding == "float32" else 0.5 / R.DEPTH_UNITS_PER_METRE + 1e-6
    for i in range(2):
        for entity, key in ((RL.DEPTH_FUSE, "d_fuse"), (RL.DEPTH_SINGLE, "d_single"),
                            (RL.DEPTH_ERROR, "depth_error")):
            np.testing.assert_allclose(got[entity][i], frames[i][key], rtol=0, atol=tol)
        np.testing.assert_array_equal(got[RL.IMAGE][i], frames[i]["image"])   # lossless
    arch = "EncodedDepthImage" if encoding == "png" else "DepthImage"
    unit = 1.0 if encoding == "float32" else R.DEPTH_UNITS_PER_METRE
    seen = {}
    for chunk in RrdReader(path).stream():
        entity = chunk.entity_path.strip("/")
        if entity in (RL.DEPTH_FUSE, RL.DEPTH_ERROR) and not chunk.is_static:
            b = chunk.to_record_batch()
            seen[entity] = (b.column(f"{arch}:meter").to_pylist()[0][0],
                            b.column(f"{arch}:depth_range").to_pylist()[0][0],
                            b.column(f"{arch}:colormap").to_pylist()[0][0])
    turbo, inferno = seen[RL.DEPTH_FUSE][2], seen[RL.DEPTH_ERROR][2]
    assert turbo != inferno
    assert seen[RL.DEPTH_FUSE][:2] == (unit, [RL.DEPTH_COLORMAP_RANGE[0] * unit, RL.DEPTH_COLORMAP_RANGE[1] * unit])
    assert seen[RL.DEPTH_ERROR][:2] == (unit, [RL.ERROR_COLORMAP_RANGE[0] * unit, RL.ERROR_COLORMAP_RANGE[1] * unit])


def test_compact_defaults_are_smaller(tmp_path):
    """The defaults (JPEG image, PNG depth) take less room than raw pixels and float32."""
    small, big = tmp_path / "small.rrd", tmp_path / "big.rrd"
    _write(small)
    _write(big, depth_encoding="float32", jpeg_quality=None)
    assert small.stat().st_size < big.stat().st_size
    with pytest.raises(ValueError, match="depth_encoding"):
        R.RunRecording(tmp_path / "x.rrd", depth_encoding="jpeg")
    with pytest.raises(ValueError, match="jpeg_quality"):
        R.RunRecording(tmp_path / "y.rrd", jpeg_quality=0)


def test_cli_verify_accepts_file(run):
    path, _ = run
    ok, out = RC.verify_with_cli(path)
    assert ok, out


def test_blueprint_is_in_file(run, tmp_path):
    path, _ = run
    assert RC.has_blueprint(path)
    bare = tmp_path / "bare.rrd"
    _write(bare, n=2, blueprint=False)
    assert not RC.has_blueprint(bare)
    problems = RC.check_recording(bare, range(2), REQUIRED)
    assert len(problems) == 1 and "blueprint" in problems[0]


def test_incomplete_recording_is_reported(tmp_path):
    path = tmp_path / "run.rrd"
    _write(path, skip={2: ("depth_error", "lidar_points"), 3: ("trajectory",)})
    problems = RC.check_recording(path, range(N), REQUIRED)
    text = "\n".join(problems)
    assert len(problems) == 3, text
    assert any(RL.DEPTH_ERROR in p and p.endswith(": 2") for p in problems), text
    assert any(RL.LIDAR in p and p.endswith(": 2") for p in problems), text
    assert any(RL.trajectory_entity("orb_stereo") in p and p.endswith(": 3") for p in problems), text
    # Frames the run never logged are reported too.
    problems = RC.check_recording(path, range(N + 1), RL.entities_per_frame("orb_stereo"))
    assert problems and all(p.endswith(f" {N}") for p in problems), problems
    # Finer: a component missing at a frame where the entity has rows.
    problems = RC.check_recording(path, range(N), [RL.CAMERA],
                                 components={RL.CAMERA: ("Transform3D:scale",)})
    assert len(problems) == 1 and "Transform3D:scale" in problems[0]


def test_static_trajectory_counts_for_every_frame(tmp_path):
    path = tmp_path / "run.rrd"
    rng = np.random.default_rng(1)
    with R.RunRecording(path) as rec:
        for i in range(3):
            rec.log_frame(i, 0.1 * i, **_frame(i, rng))
        rec.log_trajectories(np.stack([_pose(j) for j in range(3)]))
        rec.log_map(7, rng.normal(size=(10, 3)))          # no time known for frame 7
    assert RC.check_recording(path, range(3)) == []
    assert RC.read_recording(path)[RL.MAP] == {7}


def test_written_atomically(tmp_path):
    path = tmp_path / "run.rrd"
    rng = np.random.default_rng(2)
    rec = R.RunRecording(path)
    rec.log_frame(0, 0.0, **_frame(0, rng))
    rec.log_trajectories(_pose(0)[None], index=0)
    rec.rec.flush()
    assert not path.exists()
    partial = [p for p in tmp_path.iterdir() if p != path]
    assert len(partial) == 1 and partial[0].name.startswith(".run.rrd.")
    rec.close()
    assert sorted(tmp_path.iterdir()) == [path]
    rec.close()                                          # idempotent
    assert RC.check_recording(path, [0]) == []
    with pytest.raises(RuntimeError):
        rec.log_summary("too late")


def test_failed_run_does_not_replace_target(tmp_path):
    path = tmp_path / "run.rrd"
    path.write_bytes(b"previous run")
    rng = np.random.default_rng(3)
    with pytest.raises(KeyError):
        with R.RunRecording(path) as rec:
            rec.log_frame(0, 0.0, **_frame(0, rng))
            raise KeyError("boom")
    assert path.read_bytes() == b"previous run"
    incomplete = tmp_path / "run.incomplete.rrd"
    assert sorted(tmp_path.iterdir()) == sorted([path, incomplete])
    assert RC.verify_with_cli(incomplete)[0]
    assert RC.read_recording(incomplete)[RL.CAMERA] == {0}


def test_bad_input_and_bad_files(tmp_path):
    rng = np.random.default_rng(4)
    f = _frame(0, rng)
    with R.RunRecording(tmp_path / "run.rrd") as rec:
        with pytest.raises(ValueError, match="d_single"):
            rec.log_frame(0, 0.0, **{**f, "d_single": np.zeros((H, W + 1), np.float32)})
        with pytest.raises(ValueError, match="T_w_cam"):
            rec.log_frame(0, 0.0, **{**f, "T_w_cam": np.eye(3)})
        with pytest.raises(ValueError, match="image"):
            rec.log_frame(0, 0.0, **{**f, "image": f["image"].astype(np.float32)})
        with pytest.raises(ValueError, match="reserved"):
            rec.log_trajectories(_pose(0)[None], name="ground_truth", index=0)
    assert "no such file" in RC.check_recording(tmp_path / "nope.rrd", [0])[0]
    junk = tmp_path / "junk.rrd"
    junk.write_bytes(b"not an rrd file at all")
    assert RC.check_recording(junk, [0])
    assert not RC.verify_with_cli(junk)[0]


def test_greyscale_image_and_jpeg(tmp_path):
    path = tmp_path / "run.rrd"
    rng = np.random.default_rng(5)
    with R.RunRecording(path, jpeg_quality=80) as rec:
        for i in range(2):
            f = _frame(i, rng)
            f["image"] = f["image"][..., 0] if i == 0 else f["image"]
            f.update(depth_error=None, lidar_points=None, abs_rel=None, status="interpolated")
            rec.log_frame(i, 0.1 * i, **f)
            rec.log_trajectories(np.stack([_pose(j) for j in range(i + 1)]), index=i)
    assert RC.check_recording(path, range(2)) == []
    assert RL.ABS_REL not in RC.read_recording(path)
    assert RC.verify_with_cli(path)[0]
