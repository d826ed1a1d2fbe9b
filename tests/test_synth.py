"""Synthetic KITTI-layout sequences: determinism, layout, ground truth, trajectory, bad input.

Sizes are small so the module runs in seconds; the one full-resolution check
(LiDAR against dense depth) renders two frames of two cameras.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from afmap_core.errors import ConfigError, DataError
from afmap_core.geometry import lidar_depth, scale_intrinsics
from afmap_core.kitti import KittiSequence
from configs.loading import load
from configs.synth import SynthConfig, make_synth_config
from pipeline.cli import main
from pipeline.data.synth import build_world, generate_sequence, synth_record
from pipeline.data.synth.world import ego_heights

ROOT = Path(__file__).resolve().parents[1]
SMALL = dict(frames=4, width=160, height=64)


def _files(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def _stamps(root: Path) -> dict[str, int]:
    return {str(p.relative_to(root)): p.stat().st_mtime_ns for p in root.rglob("*") if p.is_file()}


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    """A 4-frame, 160x64 sequence with every sensor, and its config."""
    cfg = SynthConfig(seed=7, **SMALL)
    root = tmp_path_factory.mktemp("synth_small")
    seq = generate_sequence(cfg, root, progress=False)
    return cfg, root, seq


# ---------------------------------------------------------------------- config
@pytest.mark.parametrize("data, key", [
    ({"frames": 0}, "frames"), ({"frames": -3}, "frames"), ({"width": 0}, "width"),
    ({"height": 5000}, "height"), ({"cameras": [4]}, "cameras"), ({"cameras": [2, 2]}, "cameras"),
    ({"cameras": [], "lidar": False}, "sensor"), ({"colour": True}, "colour"),
    ({"scanner": {"beams": 2}}, "beams"),
])
def test_config_rejects_impossible_values(data, key):
    with pytest.raises(ConfigError, match=key):
        make_synth_config(data)


def test_yaml_configs_load():
    paths = sorted((ROOT / "configs").glob("synth_*.yaml"))
    assert paths
    for path in paths:
        cfg = load(SynthConfig, path)
        assert cfg.frames > 0


# ---------------------------------------------------------------------- determinism
def test_same_seed_gives_byte_identical_files(small, tmp_path):
    cfg, root, _ = small
    again = tmp_path / "again"
    generate_sequence(cfg, again, progress=False)
    a, b = _files(root), _files(again)
    assert sorted(a) == sorted(b)
    assert len(a) > 4 * 9          # 4 images, scan, 2 depths, 2 masks per frame, and more
    different = [name for name in a if a[name] != b[name]]
    assert different == []


def test_fewer_cameras_give_the_same_files_for_the_sensors_kept(tmp_path):
    # Each sensor's rays are cast and shaded on their own, so leaving a camera out changes no
    # other sensor's files (tests/test_shipped_slam_table.py renders only what the table
    # reads). 416x160 puts more pixels in a camera than the renderer shades at once, so the
    # shading chunks fall elsewhere once camera 3 is gone.
    cfg = SynthConfig(seed=7, frames=2, width=416, height=160)
    generate_sequence(cfg, tmp_path / "all", progress=False)
    generate_sequence(cfg.model_copy(update={"cameras": (0, 1, 2)}), tmp_path / "kept",
                      progress=False)
    a, b = _files(tmp_path / "all"), _files(tmp_path / "kept")
    gone = {n for n in a if n.split("/")[2:3] in (["image_3"], ["depth_3"], ["dynamic_3"])}
    assert gone and sorted(b) == sorted(set(a) - gone)
    assert [n for n in b if a[n] != b[n]] == ["sequences/00/synth.json"]


def test_different_seeds_give_different_worlds(small, tmp_path):
    cfg, root, _ = small
    other = cfg.model_copy(update={"seed": 8})
    generate_sequence(other, tmp_path, progress=False)
    img = "sequences/00/image_2/000000.png"
    assert (root / img).read_bytes() != (tmp_path / img).read_bytes()
    a, b = build_world(cfg), build_world(other)
    assert a.static.vertices.shape != b.static.vertices.shape or \
        not np.allclose(a.static.vertices, b.static.vertices)


# ---------------------------------------------------------------------- layout
def test_reads_back_as_kitti_with_no_special_case(small):
    cfg, root, seq = small
    seq = KittiSequence.from_root(root, "00")
    assert len(seq) == cfg.frames
    assert seq.cameras == (0, 1, 2, 3) and seq.has_lidar
    np.testing.assert_allclose(np.diff(seq.times), 0.1, atol=1e-6)       # KITTI's 10 Hz
    np.testing.assert_array_equal(seq.gt_poses[0], np.eye(4))            # cam0 of frame 0 = world
    for cam, baseline in ((1, 0.537), (2, 0.06), (3, 0.47)):
        assert seq.calib.baseline(cam) == pytest.approx(baseline, abs=1e-9)
    K = scale_intrinsics(np.array([[718.856, 0, 607.1928], [0, 718.856, 185.2157], [0, 0, 1]]),
                         160 / 1241, 64 / 376)
    np.testing.assert_allclose(seq.calib.K(2), K, atol=1e-9)
    frame = seq.frame(2)
    assert frame.image(0).shape == (64, 160) and frame.image(2).shape == (64, 160, 3)
    scan = frame.scan()
    assert scan.dtype == np.float32 and scan.shape[1] == 4 and len(scan) > 50_000
    rng = np.linalg.norm(scan[:, :3], axis=1)
    assert rng.max() <= cfg.scanner.max_range + 0.1 and rng.min() >= cfg.scanner.min_range - 0.1
    assert 0.0 <= scan[:, 3].min() and scan[:, 3].max() <= 1.0 and scan[:, 3].std() > 0.02
    depth = frame.dense_depth(2)
    assert depth.shape == (64, 160) and (depth > 0).mean() > 0.5 and (depth == 0).any()  # sky
    assert frame.dynamic_mask(3).dtype == bool
    record = json.loads((seq.path / "synth.json").read_text())
    assert record == synth_record(cfg) and record["seed"] == 7


# ---------------------------------------------------------------------- ground truth
def test_lidar_agrees_with_dense_depth_at_full_resolution(tmp_path):
    """Median relative difference < 1% between projected LiDAR points and dense depth.

    A projected point lands on pixel round(u, v), up to half a pixel from the
    pixel-centre ray the dense depth was cast along; on the ground 20 m ahead
    that moves depth by up to 0.9%, on facades far less. With 1 cm range noise
    the median sits near 0.1%.
    """
    cfg = SynthConfig(seed=3, frames=2, cameras=(2, 3))
    seq = generate_sequence(cfg, tmp_path, progress=False)
    for k in range(len(seq)):
        scan = seq.scan(k)
        for cam in (2, 3):
            dense = seq.dense_depth(k, cam)
            sparse = lidar_depth(scan, seq.calib.T_cam_velo(cam), seq.calib.K(cam),
                                 seq.image_size(cam))
            both = (sparse > 0) & (dense > 0)
            assert both.sum() > 10_000
            assert both.sum() > 0.95 * (sparse > 0).sum()
            rel = np.abs(sparse[both] - dense[both]) / dense[both]
            assert np.median(rel) < 0.01, (k, cam, np.median(rel))


def _backproject(seq: KittiSequence, k: int, cam: int, mask: np.ndarray) -> np.ndarray:
    """World points (n, 3) of the dense-depth pixels in `mask`."""
    depth = seq.dense_depth(k, cam)
    K = seq.calib.K(cam)
    v, u = np.nonzero(mask & (depth > 0))
    z = depth[v, u].astype(np.float64)
    p = np.column_stack([(u - K[0, 2]) / K[0, 0] * z, (v - K[1, 2]) / K[1, 1] * z, z])
    T_w_cam = seq.gt_poses[k] @ np.linalg.inv(seq.calib.T_cam_cam0(cam))
    return p @ T_w_cam[:3, :3].T + T_w_cam[:3, 3]


def _distance(mesh, points: np.ndarray) -> np.ndarray:
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(mesh)
    return scene.compute_distance(o3d.core.Tensor(points.astype(np.float32))).numpy()


def test_static_mesh_is_the_surface_the_cameras_see(small):
    """Static pixels back-projected with the gt pose lie on `World.static_mesh()`, within
    the 1/256 m depth quantisation of the PNGs (and far within 1 cm at the median)."""
    cfg, _, seq = small
    world = build_world(cfg)
    mesh = world.static_mesh()
    assert mesh.triangle.indices.shape[0] == len(world.static.triangles)
    pts = _backproject(seq, 1, 2, ~seq.dynamic_mask(1, 2))
    d = _distance(mesh, pts)
    assert np.median(d) < 0.01 and np.percentile(d, 90) < 0.05


def test_dynamic_masks_mark_the_moving_cars(small):
    cfg, _, seq = small
    world = build_world(cfg)
    masked = [(k, seq.dynamic_mask(k, 2)) for k in range(len(seq))]
    k, mask = max(masked, key=lambda km: km[1].sum())
    assert mask.sum() > 20, "no moving car in view in any frame"
    d = _distance(world.dynamic_mesh(k), _backproject(seq, k, 2, mask))
    assert np.median(d) < 0.01
    poses = [world.dynamic_poses(i) for i in range(len(seq))]
    moved = [np.linalg.norm(poses[-1][o][:3, 3] - poses[0][o][:3, 3])
             for o in poses[0] if o in poses[-1]]
    assert moved and min(moved) > 1.0        # 0.3 s at >= 5 m/s


# ---------------------------------------------------------------------- trajectory
def test_ego_turns_changes_speed_and_stops():
    cfg = SynthConfig(seed=0, frames=300, cameras=(0,))
    world = build_world(cfg)
    poses = world.poses()
    step = np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=1)
    speed = step * cfg.fps
    still = step == 0.0
    runs = np.diff(np.flatnonzero(np.diff(np.concatenate([[0], still.astype(int), [0]]))))[::2]
    assert runs.max() >= 3, "no full stop of a few frames"
    assert speed.max() > 5.0 and speed[~still].std() > 1.0
    heading = np.unwrap(np.arctan2(poses[:, 0, 2], poses[:, 2, 2]))
    assert np.ptp(np.rad2deg(heading)) > 30.0, "no turn"
    np.testing.assert_allclose(ego_heights(world), 1.65, atol=0.05)


def test_exposure_changes_mildly_between_frames():
    world = build_world(SynthConfig(seed=0, frames=100, cameras=(2,)))
    gain = world.exposure
    assert gain.std() > 0.01 and np.abs(gain - 1).max() <= 0.08 + 1e-9


# ---------------------------------------------------------------------- bad input and re-runs
def test_a_different_sequence_is_not_overwritten(small, tmp_path):
    cfg, root, _ = small
    before = _stamps(root)
    with pytest.raises(DataError, match="different synthetic sequence"):
        generate_sequence(cfg.model_copy(update={"seed": 99}), root, progress=False)
    with pytest.raises(DataError, match="different synthetic sequence"):
        generate_sequence(cfg.model_copy(update={"frames": 5}), root, progress=False)
    assert _stamps(root) == before


def test_rerunning_the_same_sequence_skips(small):
    cfg, root, _ = small
    before = _stamps(root)
    seq = generate_sequence(cfg, root, progress=False)
    assert len(seq) == cfg.frames and _stamps(root) == before


def test_foreign_folders_are_not_touched(tmp_path):
    cfg = SynthConfig(seed=1, frames=1, width=32, height=16, lidar=False, cameras=(2,))
    seq_dir = tmp_path / "sequences" / "00"
    seq_dir.mkdir(parents=True)
    (seq_dir / "notes.txt").write_text("real data")
    with pytest.raises(DataError, match="did not write"):
        generate_sequence(cfg, tmp_path, progress=False)
    assert [p.name for p in seq_dir.iterdir()] == ["notes.txt"]
    (tmp_path / "poses").mkdir()
    (tmp_path / "poses" / "01.txt").write_text("1 0 0 0 0 1 0 0 0 0 1 0\n")
    with pytest.raises(DataError, match="pose file"):
        generate_sequence(cfg, tmp_path, name="01", progress=False)
    assert not (tmp_path / "sequences" / "01").exists()


def test_an_interrupted_run_is_generated_again(tmp_path):
    cfg = SynthConfig(seed=1, frames=2, width=32, height=16, lidar=False, cameras=(2,))
    seq_dir = tmp_path / "sequences" / "00"
    seq_dir.mkdir(parents=True)
    (seq_dir / ".synth-partial.json").write_text(json.dumps(synth_record(cfg)))
    seq = generate_sequence(cfg, tmp_path, progress=False)
    assert len(seq) == 2 and not (seq_dir / ".synth-partial.json").exists()


# ---------------------------------------------------------------------- command line
def test_cli_generates_a_sequence(tmp_path, capsys):
    rc = main(["synth", "--seed", "2", "--frames", "2", "--size", "96x32", "--out",
               str(tmp_path), "--no-lidar", "--quiet"])
    assert rc == 0
    seq = KittiSequence.from_root(tmp_path, "00")
    assert len(seq) == 2 and seq.image_size(2) == (96, 32) and not seq.has_lidar
    assert "wrote" in capsys.readouterr().out


@pytest.mark.parametrize("args, message", [
    (["--size", "0x10"], "width 0 is impossible"),
    (["--size", "big"], "WIDTHxHEIGHT"),
    (["--frames", "-1"], "frames must be a positive count"),
    (["--cameras", "5"], "do not exist"),
])
def test_cli_explains_bad_input(tmp_path, capsys, args, message):
    rc = main(["synth", "--out", str(tmp_path / "out"), "--quiet"] + args)
    assert rc == 1
    assert message in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_cli_prints_the_effective_config(capsys):
    assert main(["synth", "--config", str(ROOT / "configs/synth_demo.yaml"), "--frames", "7",
                 "--print-config"]) == 0
    out = capsys.readouterr().out
    assert "frames: 7" in out and "width: 640" in out
    assert main(["synth", "--frames", "7"]) == 1
    assert "--out DIR is required" in capsys.readouterr().err
