"""The KITTI odometry reader on the real excerpts in ../shared/data/kitti_odometry."""
from __future__ import annotations

import numpy as np
import pytest

from afmap_core.errors import DataError
from afmap_core.kitti import KittiSequence


def _numbers(path, key=None):
    rows = []
    for line in path.read_text().splitlines():
        if not line.strip():
            continue
        if key is not None:
            k, rest = line.split(":", 1)
            if k.strip() != key:
                continue
            line = rest
        rows.append([float(v) for v in line.split()])
    return np.array(rows)


def test_sequence_06_frames_times_poses(kitti_root):
    seq = KittiSequence.from_root(kitti_root, "06")
    assert len(seq) == 51
    assert seq.cameras == (0, 1)
    assert not seq.has_lidar
    times = _numbers(seq.path / "times.txt")[:, 0]
    np.testing.assert_array_equal(seq.times, times)
    raw = _numbers(kitti_root / "poses" / "06.txt")
    assert seq.gt_poses.shape == (51, 4, 4)
    np.testing.assert_array_equal(seq.gt_poses[:, :3, :].reshape(51, 12), raw)
    np.testing.assert_array_equal(seq.gt_poses[:, 3, :], np.tile([0, 0, 0, 1.0], (51, 1)))
    frame = seq.frame(50)
    assert frame.index == 50 and frame.time == times[50]
    np.testing.assert_array_equal(frame.gt_pose, seq.gt_poses[50])


def test_sequence_06_images_are_grey_1226x370(kitti_root):
    seq = KittiSequence.from_root(kitti_root, "06")
    for cam in (0, 1):
        img = seq.frame(7).image(cam)
        assert img.dtype == np.uint8 and img.shape == (370, 1226)
        assert img.std() > 10  # a real photograph, not a blank
    assert seq.image_size(0) == (1226, 370)


def test_sequence_06_calibration_values(kitti_root):
    seq = KittiSequence.from_root(kitti_root, "06")
    P0 = _numbers(seq.path / "calib.txt", "P0").reshape(3, 4)
    P1 = _numbers(seq.path / "calib.txt", "P1").reshape(3, 4)
    np.testing.assert_array_equal(seq.calib.P[0], P0)
    np.testing.assert_array_equal(seq.calib.P[1], P1)
    K = seq.calib.K(0)
    assert K[0, 0] == pytest.approx(707.0912) and K[0, 2] == pytest.approx(601.8873)
    assert K[1, 2] == pytest.approx(183.1104)
    # The stereo baseline from P1: t_x = P1[0, 3] / fx, 0.537 m within 1 mm.
    assert seq.calib.baseline(1) == pytest.approx(0.537, abs=1e-3)
    T = seq.calib.T_cam_cam0(1)
    assert T[0, 3] == pytest.approx(P1[0, 3] / P1[0, 0], abs=1e-12)
    np.testing.assert_array_equal(T[:3, :3], np.eye(3))


def test_sequence_06_partial_calib_refuses_camera_2_and_lidar(kitti_root):
    seq = KittiSequence.from_root(kitti_root, "06")
    with pytest.raises(DataError, match=r"no P2 line.*P0, P1"):
        seq.calib.K(2)
    with pytest.raises(DataError, match="calib.txt"):
        seq.image(0, 2)
    with pytest.raises(DataError, match="Tr"):
        seq.scan(0)
    with pytest.raises(DataError, match="Tr"):
        seq.calib.T_cam_velo(0)


def test_sequence_00_has_all_four_projections(kitti_root):
    seq = KittiSequence.from_root(kitti_root, "00")
    assert len(seq) == 6
    assert seq.calib.cameras == (0, 1, 2, 3)
    assert seq.cameras == (0, 1)  # only grey images are in the excerpt
    assert seq.image_size(1) == (1241, 376)
    assert seq.calib.baseline(1) == pytest.approx(0.537, abs=1e-3)
    # P2 = K [I | t2] with t2 = inv(K) P2[:, 3]: cam2 sits about 6 cm right of cam0.
    P2 = _numbers(seq.path / "calib.txt", "P2").reshape(3, 4)
    t2 = np.linalg.solve(P2[:, :3], P2[:, 3])
    np.testing.assert_allclose(seq.calib.T_cam_cam0(2)[:3, 3], t2, rtol=0, atol=1e-12)
    assert t2[0] == pytest.approx(0.0599, abs=1e-3)
    raw = _numbers(kitti_root / "poses" / "00.txt")
    np.testing.assert_array_equal(seq.gt_poses[:, :3].reshape(6, 12), raw)
    # Colour camera 2 is calibrated but its images are not in the excerpt.
    with pytest.raises(DataError, match=r"colour.*no image_2/ folder"):
        seq.image(0, 2)
