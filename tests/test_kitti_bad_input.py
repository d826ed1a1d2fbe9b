"""Every kind of bad input raises DataError naming the file, line and expectation."""
from __future__ import annotations

import shutil

import numpy as np
import pytest

from afmap_core import kitti_io
from afmap_core.calibration import Calibration, read_calib
from afmap_core.errors import DataError
from afmap_core.kitti import KittiSequence
from pipeline.data.kitti_writer import SequenceWriter

K = np.array([[100.0, 0, 32], [0, 100.0, 16], [0, 0, 1]])


def _calib():
    P0 = np.hstack([K, np.zeros((3, 1))])
    P1 = np.hstack([K, K @ np.array([[-0.5], [0], [0]])])
    Tr = np.eye(4)
    Tr[:3, :3] = [[0, -1, 0], [0, 0, -1], [1, 0, 0]]
    return Calibration({0: P0, 1: P1}, Tr)


def _write(root, n=3, scans=True, poses=True):
    rng = np.random.default_rng(0)
    with SequenceWriter(root, "00", _calib()) as w:
        for i in range(n):
            pose = np.eye(4)
            pose[2, 3] = float(i)
            w.add_frame(0.1 * i, images={0: rng.integers(0, 255, (32, 64), dtype=np.uint8)},
                        scan=rng.normal(size=(50, 4)).astype(np.float32) if scans else None,
                        pose=pose if poses else None)
    return root / "sequences" / "00"


def test_missing_sequence_folder(tmp_path):
    with pytest.raises(DataError, match=r"sequences/07.*expected the folder"):
        KittiSequence.from_root(tmp_path, "07")
    with pytest.raises(DataError, match="sequence folder is missing"):
        KittiSequence(tmp_path / "nope")


def test_missing_times(tmp_path):
    path = _write(tmp_path)
    (path / "times.txt").unlink()
    with pytest.raises(DataError, match=r"times.txt: times file is missing"):
        KittiSequence(path)


def test_bad_timestamp_line(tmp_path):
    path = _write(tmp_path)
    (path / "times.txt").write_text("0.0\nabc\n0.2\n")
    with pytest.raises(DataError, match=r"times.txt:2: timestamp does not parse"):
        KittiSequence(path)


def test_calib_line_that_does_not_parse(tmp_path):
    path = _write(tmp_path)
    text = (path / "calib.txt").read_text().splitlines()
    text[1] = "P1: 1.0 2.0 three"
    (path / "calib.txt").write_text("\n".join(text) + "\n")
    with pytest.raises(DataError, match=r"calib.txt:2: .*'P1'.*not a number"):
        KittiSequence(path)
    text[1] = "P1: 1 2 3"
    (path / "calib.txt").write_text("\n".join(text) + "\n")
    with pytest.raises(DataError, match=r"calib.txt:2: .*'P1' has 3 numbers; expected 12"):
        read_calib(path / "calib.txt")
    text[1] = "garbage without colon"
    (path / "calib.txt").write_text("\n".join(text) + "\n")
    with pytest.raises(DataError, match=r"calib.txt:2: calibration line does not parse"):
        read_calib(path / "calib.txt")


def test_missing_calib_file(tmp_path):
    path = _write(tmp_path)
    (path / "calib.txt").unlink()
    with pytest.raises(DataError, match="calibration file is missing"):
        KittiSequence(path)


def test_calib_lacking_requested_camera(tmp_path):
    seq = KittiSequence(_write(tmp_path))
    with pytest.raises(DataError, match=r"camera 3 .*no P3 line"):
        seq.image(0, 3)


def test_pose_line_without_12_numbers(tmp_path):
    path = _write(tmp_path)
    poses = tmp_path / "poses" / "00.txt"
    lines = poses.read_text().splitlines()
    lines[2] = " ".join(lines[2].split()[:11])
    poses.write_text("\n".join(lines) + "\n")
    with pytest.raises(DataError, match=r"poses/00.txt:3: pose line has 11 values; expected 12"):
        KittiSequence(path)


def test_pose_with_nan(tmp_path):
    path = _write(tmp_path)
    poses = tmp_path / "poses" / "00.txt"
    lines = poses.read_text().splitlines()
    lines[1] = " ".join(["nan"] + lines[1].split()[1:])
    poses.write_text("\n".join(lines) + "\n")
    with pytest.raises(DataError, match=r"00.txt:2: pose line holds NaN"):
        KittiSequence(path)


def test_pose_count_not_matching_frames(tmp_path):
    path = _write(tmp_path)
    poses = tmp_path / "poses" / "00.txt"
    poses.write_text("".join(poses.read_text().splitlines(keepends=True)[:2]))
    with pytest.raises(DataError, match=r"pose file has 2 poses but the sequence has 3 frames"):
        KittiSequence(path)


def test_image_count_not_matching_frames(tmp_path):
    path = _write(tmp_path)
    (path / "image_0" / "000002.png").unlink()
    with pytest.raises(DataError, match=r"image_0: folder has 2 .png files but times.txt has 3"):
        KittiSequence(path)


def test_truncated_scan(tmp_path):
    path = _write(tmp_path)
    scan = path / "velodyne" / "000001.bin"
    data = scan.read_bytes()
    scan.write_bytes(data[:-6])
    seq = KittiSequence(path)
    with pytest.raises(DataError, match=r"000001.bin: velodyne scan is 794 bytes, not a multiple "
                                        r"of 16.*truncated"):
        seq.scan(1)
    assert seq.scan(0).shape == (50, 4)


def test_unreadable_png(tmp_path):
    path = _write(tmp_path)
    (path / "image_0" / "000001.png").write_bytes(b"not a png at all")
    seq = KittiSequence(path)
    with pytest.raises(DataError, match=r"000001.png: image cannot be read"):
        seq.image(1, 0)


def test_frame_index_out_of_range(tmp_path):
    seq = KittiSequence(_write(tmp_path))
    with pytest.raises(DataError, match=r"frame index 3 is out of range; the sequence has 3 frames"):
        seq.frame(3)
    with pytest.raises(DataError, match="out of range"):
        seq.image(-1, 0)


def test_scanless_sequence_refuses_lidar(tmp_path):
    seq = KittiSequence(_write(tmp_path, scans=False))
    assert not seq.has_lidar
    with pytest.raises(DataError, match="no velodyne/ folder"):
        seq.scan(0)


def test_sequence_without_ground_truth_loads(tmp_path):
    seq = KittiSequence(_write(tmp_path, poses=False))
    assert seq.gt_poses is None and seq.frame(0).gt_pose is None


def test_real_excerpt_copy_with_broken_calib(kitti_root, tmp_path):
    # The real partial calib with its P1 line cut short.
    dst = tmp_path / "sequences" / "06"
    dst.mkdir(parents=True)
    shutil.copy(kitti_root / "sequences" / "06" / "times.txt", dst)
    lines = (kitti_root / "sequences" / "06" / "calib.txt").read_text().splitlines()
    lines[1] = " ".join(lines[1].split()[:8])
    (dst / "calib.txt").write_text("\n".join(lines) + "\n")
    with pytest.raises(DataError, match=r"06/calib.txt:2: calibration line 'P1' has 7 numbers"):
        KittiSequence(dst)


def test_depth_png_bad_format(tmp_path):
    p = tmp_path / "d.png"
    kitti_io.write_image(p, np.zeros((4, 4), np.uint8))
    with pytest.raises(DataError, match="16-bit PNG"):
        kitti_io.read_depth_png(p)


def test_times_out_of_order_or_repeated(tmp_path):
    path = _write(tmp_path)
    (path / "times.txt").write_text("0.0\n0.2\n0.1\n")
    with pytest.raises(DataError, match=r"times.txt:3: timestamp 0.1 is earlier than the "
                                        r"previous one \(0.2\); expected strictly increasing"):
        KittiSequence(path)
    (path / "times.txt").write_text("0.0\n0.1\n0.1\n")
    with pytest.raises(DataError, match=r"times.txt:3: timestamp 0.1 repeats"):
        KittiSequence(path)


def test_sequence_given_as_dot_or_relative_path_finds_its_ground_truth(tmp_path, monkeypatch):
    path = _write(tmp_path)
    monkeypatch.chdir(path)
    here = KittiSequence(".")
    assert here.name == "00" and here.gt_poses is not None and len(here.gt_poses) == 3
    (tmp_path / "sequences" / "01").mkdir()
    monkeypatch.chdir(tmp_path / "sequences" / "01")
    rel = KittiSequence("../00")
    assert rel.name == "00" and rel.gt_poses is not None
    np.testing.assert_array_equal(rel.gt_poses, here.gt_poses)


def test_image_of_another_size_among_the_others(tmp_path):
    path = _write(tmp_path)
    kitti_io.write_image(path / "image_0" / "000002.png", np.zeros((32, 50), np.uint8))
    seq = KittiSequence(path)
    with pytest.raises(DataError, match=r"image_0/000002.png: image is 50x32 but frame 0 of "
                                        r"camera 0 is 64x32"):
        seq.check_image_sizes()
    assert seq.image(1, 0).shape == (32, 64)
    with pytest.raises(DataError, match="image is 50x32"):
        seq.image(2, 0)
