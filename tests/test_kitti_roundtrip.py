"""Writers and reader are inverses: write a sequence, read it back, identical values."""
from __future__ import annotations

import numpy as np

from afmap_core import kitti_io
from afmap_core.calibration import Calibration, format_calib, read_calib
from afmap_core.kitti import KittiSequence
from pipeline.data.kitti_writer import SequenceWriter


def _random_pose(rng):
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    w, x, y, z = q
    R = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                  [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                  [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = rng.normal(scale=50, size=3)
    return T


def test_round_trip_all_sensors(tmp_path):
    rng = np.random.default_rng(42)
    K = np.array([[718.856, 0, 607.1928], [0, 718.856, 185.2157], [0, 0, 1]])
    P = {c: np.hstack([K, K @ np.array([[tx], [ty], [tz]])])
         for c, (tx, ty, tz) in {0: (0, 0, 0), 1: (-0.537, 0, 0), 2: (0.06, -0.001, 0.004),
                                 3: (-0.47, 0.002, 0.003)}.items()}
    calib = Calibration(P, _random_pose(rng))
    frames = []
    with SequenceWriter(tmp_path, "05", calib) as w:
        for i in range(4):
            f = {
                "time": 0.1036 * i + 1e-7 * i,
                "images": {0: rng.integers(0, 256, (20, 30), dtype=np.uint8),
                           1: rng.integers(0, 256, (20, 30), dtype=np.uint8),
                           2: rng.integers(0, 256, (20, 30, 3), dtype=np.uint8),
                           3: rng.integers(0, 256, (20, 30, 3), dtype=np.uint8)},
                "scan": rng.normal(scale=20, size=(100 + i, 4)).astype(np.float32),
                "pose": _random_pose(rng),
                "dense_depth": {2: np.round(rng.uniform(1, 80, (20, 30)) * 256) / 256},
                "dynamic_mask": {2: rng.random((20, 30)) > 0.5},
            }
            w.add_frame(**f)
            frames.append(f)
    seq = KittiSequence.from_root(tmp_path, "05")
    assert len(seq) == 4 and seq.cameras == (0, 1, 2, 3) and seq.has_lidar
    for c in P:
        np.testing.assert_array_equal(seq.calib.P[c], P[c])
    np.testing.assert_array_equal(seq.calib.T_cam0_velo, calib.T_cam0_velo)
    for i, f in enumerate(frames):
        fr = seq.frame(i)
        assert abs(fr.time - f["time"]) < 1e-6 * max(1.0, f["time"])  # times.txt keeps 7 digits
        for c, img in f["images"].items():
            np.testing.assert_array_equal(fr.image(c), img)
        np.testing.assert_array_equal(fr.scan(), f["scan"])
        np.testing.assert_array_equal(fr.gt_pose, f["pose"])
        np.testing.assert_array_equal(fr.dense_depth(2), f["dense_depth"][2].astype(np.float32))
        np.testing.assert_array_equal(fr.dynamic_mask(2), f["dynamic_mask"][2])


def test_calib_text_round_trip_is_exact(tmp_path):
    rng = np.random.default_rng(1)
    calib = Calibration({0: rng.normal(size=(3, 4)) + np.hstack([np.eye(3), np.zeros((3, 1))]) * 5},
                        np.vstack([rng.normal(size=(3, 4)), [0, 0, 0, 1]]))
    p = tmp_path / "calib.txt"
    p.write_text(format_calib(calib))
    back = read_calib(p)
    np.testing.assert_array_equal(back.P[0], calib.P[0])
    np.testing.assert_array_equal(back.T_cam0_velo, calib.T_cam0_velo)


def test_poses_round_trip_real_file(kitti_root, tmp_path):
    poses = kitti_io.read_poses(kitti_root / "poses" / "06.txt")
    kitti_io.write_poses(tmp_path / "p.txt", poses)
    np.testing.assert_array_equal(kitti_io.read_poses(tmp_path / "p.txt"), poses)
