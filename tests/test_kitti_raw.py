"""KITTI raw drives: the real excerpt in ../shared/data/kitti_raw, a synthetic drive
written in raw layout against its odometry-layout twin, and bad input."""
from __future__ import annotations

import shutil
import warnings

import numpy as np
import pytest

from afmap_core.errors import DataError
from afmap_core.geometry import lidar_depth
from afmap_core.kitti_raw import KittiRawDrive, MissingDataWarning
from pipeline.data.sequence_spec import open_sequence
from tests.conftest import require_shared

DRIVE = ("data", "kitti_raw", "2011_09_26", "2011_09_26_drive_0000_sync")


@pytest.fixture(scope="module")
def excerpt():
    path = require_shared(*DRIVE)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", MissingDataWarning)
        return KittiRawDrive(path)


def _numbers(path, key):
    for line in path.read_text().splitlines():
        k, _, rest = line.partition(":")
        if k.strip() == key:
            return np.array([float(v) for v in rest.split()])
    raise KeyError(key)


# --------------------------------------------------------------------- the real excerpt
def test_excerpt_frames_camera_and_missing_parts(excerpt):
    assert len(excerpt) == 56
    assert excerpt.cameras == (2,)
    assert excerpt.has_lidar
    assert excerpt.gt_poses is None and excerpt.poses_path is None
    # No timestamps in the excerpt: KITTI raw's 10 Hz.
    np.testing.assert_allclose(excerpt.times, np.arange(56) * 0.1, atol=1e-12)
    assert excerpt.image_size(2) == (1242, 375)
    img = excerpt.frame(55).image(2)
    assert img.dtype == np.uint8 and img.shape == (375, 1242, 3) and img.std() > 10
    assert not excerpt.has_dense_depth(2) and not excerpt.has_dynamic_masks(2)
    assert any("timestamps" in m for m in excerpt.missing)
    assert any("oxts" in m for m in excerpt.missing)


def test_excerpt_calibration_is_rectified_cam0(excerpt):
    date = excerpt.path.parent
    P2 = _numbers(date / "calib_cam_to_cam.txt", "P_rect_02").reshape(3, 4)
    np.testing.assert_array_equal(excerpt.calib.P[2], P2)
    R_rect = np.eye(4)
    R_rect[:3, :3] = _numbers(date / "calib_cam_to_cam.txt", "R_rect_00").reshape(3, 3)
    velo = np.eye(4)
    velo[:3, :3] = _numbers(date / "calib_velo_to_cam.txt", "R").reshape(3, 3)
    velo[:3, 3] = _numbers(date / "calib_velo_to_cam.txt", "T")
    np.testing.assert_allclose(excerpt.calib.T_cam0_velo, R_rect @ velo, rtol=0, atol=1e-15)
    # KITTI's figures for this day: fx 721.5377, cam 2 sits 6 cm left of cam 0.
    assert excerpt.calib.K(2)[0, 0] == pytest.approx(721.5377)
    assert excerpt.calib.T_cam_cam0(2)[0, 3] == pytest.approx(0.05985, abs=1e-4)


def test_excerpt_lidar_projected_into_camera_2(excerpt):
    """P_rect_02 R_rect_00 [R|T] puts ~16.4k LiDAR pixels a frame in the image, 2.76-79.7 m
    (the data README says about 16.6k and 2.8-79.7 m)."""
    K, T = excerpt.calib.K(2), excerpt.calib.T_cam_velo(2)
    counts, lo, hi = [], [], []
    for i in range(56):
        scan = excerpt.scan(i)
        assert scan.dtype == np.float32 and scan.shape[1] == 4
        depth = lidar_depth(scan, T, K, (1242, 375))
        valid = depth[depth > 0]
        counts.append(valid.size)
        lo.append(valid.min())
        hi.append(valid.max())
        # The same points through the 3x4 matrix as KITTI's devkit writes it.
        X = np.c_[scan[:, :3].astype(np.float64), np.ones(len(scan))]
        uvw = (excerpt.calib.P[2] @ excerpt.calib.T_cam0_velo @ X.T).T
        front = uvw[:, 2] > 1e-3
        u = np.round(uvw[front, 0] / uvw[front, 2])
        v = np.round(uvw[front, 1] / uvw[front, 2])
        inside = (u >= 0) & (u < 1242) & (v >= 0) & (v < 375)
        assert len(set(zip(u[inside], v[inside]))) == valid.size
    assert 15000 < np.mean(counts) < 17500
    assert min(lo) == pytest.approx(2.76, abs=0.05) and max(hi) == pytest.approx(79.7, abs=0.05)


def test_excerpt_opens_through_open_sequence_and_asks_clearly():
    path = require_shared(*DRIVE)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", MissingDataWarning)
        seq = open_sequence(str(path))
    assert isinstance(seq, KittiRawDrive) and len(seq) == 56
    with pytest.raises(DataError, match=r"image_00/data: camera 0 \(grey\) was asked for but the "
                                        r"drive has no image_00/data/ folder \(it has image_02\)"):
        seq.image(0, 0)
    with pytest.raises(DataError, match=r"frame index 56 is out of range; the drive has 56"):
        seq.frame(56)


# --------------------------------------------------------------------- a synthetic drive
@pytest.fixture(scope="module")
def twins(tmp_path_factory):
    """(odometry-layout sequence, the same written as a raw drive): 5 frames of 160x48."""
    from configs.synth import make_synth_config
    from pipeline.data.kitti_raw_writer import write_raw_drive
    from pipeline.data.synth import generate_sequence

    root = tmp_path_factory.mktemp("raw_twins")
    cfg = make_synth_config({"seed": 11, "frames": 5, "width": 160, "height": 48})
    seq = generate_sequence(cfg, root / "odometry", progress=False)
    with warnings.catch_warnings():
        warnings.simplefilter("error", MissingDataWarning)  # the writer leaves nothing out
        drive = write_raw_drive(seq, root / "raw", date="2011_09_26", drive=7)
    return seq, drive


def test_synthetic_drive_layout(twins):
    _, drive = twins
    assert drive.path.name == "2011_09_26_drive_0007_sync"
    for name in ("calib_cam_to_cam.txt", "calib_velo_to_cam.txt", "calib_imu_to_velo.txt"):
        assert (drive.path.parent / name).is_file()
    for sub in ("image_00/data/0000000004.png", "image_03/timestamps.txt",
                "velodyne_points/data/0000000004.bin", "velodyne_points/timestamps.txt",
                "oxts/data/0000000004.txt", "oxts/timestamps.txt"):
        assert (drive.path / sub).is_file(), sub
    assert not (drive.path / "image_00/data/0000000005.png").exists()
    stamps = (drive.path / "image_02" / "timestamps.txt").read_text().splitlines()
    assert stamps[0] == "2011-09-26 13:02:25.000000000"
    assert stamps[4] == "2011-09-26 13:02:25.400000000"
    first = (drive.path / "oxts/data/0000000000.txt").read_text().split()
    assert len(first) == 30
    # Frame 0 sits at the writer's origin (Karlsruhe), level.
    assert float(first[0]) == pytest.approx(49.011, abs=1e-12)
    assert float(first[1]) == pytest.approx(8.4236, abs=1e-12)
    assert float(first[3]) == pytest.approx(0.0, abs=1e-12)
    assert drive.missing == []


def test_synthetic_drive_reads_back_as_its_odometry_twin(twins):
    seq, drive = twins
    assert len(drive) == len(seq) == 5
    assert drive.cameras == seq.cameras == (0, 1, 2, 3)
    assert drive.has_lidar and seq.has_lidar
    np.testing.assert_allclose(drive.times, seq.times, rtol=0, atol=1e-9)
    for cam in seq.cameras:
        np.testing.assert_array_equal(drive.calib.P[cam], seq.calib.P[cam])
    np.testing.assert_array_equal(drive.calib.T_cam0_velo, seq.calib.T_cam0_velo)
    # Poses through OXTS (Mercator at ~6e5 m from the equator's origin, then back): the
    # float64 round trip costs well under a micrometre.
    assert drive.gt_poses.shape == (5, 4, 4)
    np.testing.assert_allclose(drive.gt_poses[:, :3, 3], seq.gt_poses[:, :3, 3], rtol=0, atol=1e-6)
    np.testing.assert_allclose(drive.gt_poses[:, :3, :3], seq.gt_poses[:, :3, :3], rtol=0,
                               atol=1e-9)
    np.testing.assert_array_equal(drive.gt_poses[:, 3], np.tile([0, 0, 0, 1.0], (5, 1)))
    assert np.linalg.norm(seq.gt_poses[-1, :3, 3]) > 1.0  # the car moved: a real test
    for i in range(5):
        for cam in seq.cameras:
            np.testing.assert_array_equal(drive.frame(i).image(cam), seq.frame(i).image(cam))
        np.testing.assert_array_equal(drive.frame(i).scan(), seq.frame(i).scan())
        np.testing.assert_array_equal(drive.frame(i).gt_pose, drive.gt_poses[i])


def test_synthetic_drive_through_open_sequence_and_pose_sources(twins):
    from slam_adapters.registry import get_pose_source

    seq, drive = twins
    opened = open_sequence(str(drive.path))
    assert isinstance(opened, KittiRawDrive)
    traj = get_pose_source("gt").estimate(opened, progress=False)
    np.testing.assert_allclose(traj.poses[:, :3, 3], seq.gt_poses[:, :3, 3], rtol=0, atol=1e-6)
    get_pose_source("kiss-icp").check(opened)  # finds velodyne_points/ and the extrinsic


def test_writer_refuses_to_overwrite_a_drive(twins, tmp_path):
    from pipeline.data.kitti_raw_writer import write_raw_drive

    seq, drive = twins
    with pytest.raises(DataError, match=r"drive_0007_sync: drive folder already holds files; "
                                        r"nothing was overwritten"):
        write_raw_drive(seq, drive.path.parent.parent, drive=7)


def test_synth_command_writes_a_raw_drive(tmp_path, capsys):
    from pipeline.cli import main

    args = ["synth", "--layout", "raw", "--name", "3", "--seed", "2", "--frames", "2",
            "--size", "96x32", "--quiet", "--out", str(tmp_path)]
    assert main(args) == 0
    path = tmp_path / "2011_09_26" / "2011_09_26_drive_0003_sync"
    drive = KittiRawDrive(path)
    assert len(drive) == 2 and drive.image_size(2) == (96, 32) and drive.gt_poses is not None
    assert [p.name for p in tmp_path.iterdir()] == ["2011_09_26"]  # the temporary is gone
    assert main(args) == 0
    assert "already holds this sequence" in capsys.readouterr().out


# --------------------------------------------------------------------- the OXTS convention
def _oxts_line(lat, lon, alt, roll=0.0, pitch=0.0, yaw=0.0):
    return " ".join(repr(v) for v in [lat, lon, alt, roll, pitch, yaw] + [0.0] * 17 +
                    [0.02, 0.02, 4, 10, 4, 4, 6]) + "\n"


def _small_drive(tmp_path, frames=3, scans=None, calib=("calib_cam_to_cam.txt",
                 "calib_velo_to_cam.txt", "calib_imu_to_velo.txt"), oxts=None):
    """A copy of the excerpt's first frames (camera 2, scans, the chosen calib files)."""
    src = require_shared(*DRIVE)
    date = tmp_path / "2011_09_26"
    path = date / "2011_09_26_drive_0001_sync"
    (path / "image_02" / "data").mkdir(parents=True)
    (path / "velodyne_points" / "data").mkdir(parents=True)
    for name in calib:
        shutil.copy(src.parent / name, date / name)
    for i in range(frames):
        shutil.copy(src / "image_02" / "data" / f"{i:010d}.png", path / "image_02" / "data")
    for i in range(frames if scans is None else scans):
        shutil.copy(src / "velodyne_points" / "data" / f"{i:010d}.bin",
                    path / "velodyne_points" / "data")
    if oxts is not None:
        (path / "oxts" / "data").mkdir(parents=True)
        for i, line in enumerate(oxts):
            (path / "oxts" / "data" / f"{i:010d}.txt").write_text(line)
    return path


def _quiet(path):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", MissingDataWarning)
        return KittiRawDrive(path)


def test_oxts_east_step_and_quarter_turn_in_camera_frame(tmp_path):
    """Independent of the reader's code: 1e-5 deg of longitude east at 49 deg north is
    cos(49 deg) * 6378137 m * 1e-5 * pi / 180 = 0.7303 m along the IMU's x (heading east,
    yaw 0); in cam0 that is R_cam0_imu @ [d, 0, 0]. A yaw of +90 deg then gives
    T_cam0_imu [Rz(90) | (d, 0, 0)] inv(T_cam0_imu)."""
    lat, lon = 49.0, 8.4
    path = _small_drive(tmp_path, oxts=[_oxts_line(lat, lon, 110.0),
                                        _oxts_line(lat, lon + 1e-5, 110.0),
                                        _oxts_line(lat, lon + 1e-5, 110.0, yaw=np.pi / 2)])
    drive = _quiet(path)
    d = np.cos(np.deg2rad(lat)) * 6378137.0 * np.deg2rad(1e-5)
    assert d == pytest.approx(0.7303, abs=1e-4)
    date = path.parent
    velo, imu = np.eye(4), np.eye(4)
    velo[:3, :3] = _numbers(date / "calib_velo_to_cam.txt", "R").reshape(3, 3)
    velo[:3, 3] = _numbers(date / "calib_velo_to_cam.txt", "T")
    imu[:3, :3] = _numbers(date / "calib_imu_to_velo.txt", "R").reshape(3, 3)
    imu[:3, 3] = _numbers(date / "calib_imu_to_velo.txt", "T")
    R_rect = np.eye(4)
    R_rect[:3, :3] = _numbers(date / "calib_cam_to_cam.txt", "R_rect_00").reshape(3, 3)
    T_cam0_imu = R_rect @ velo @ imu
    R = T_cam0_imu[:3, :3]
    np.testing.assert_allclose(drive.gt_poses[0], np.eye(4), atol=1e-12)
    np.testing.assert_allclose(drive.gt_poses[1][:3, :3], np.eye(3), atol=1e-12)
    np.testing.assert_allclose(drive.gt_poses[1][:3, 3], R @ [d, 0, 0], atol=1e-9)
    turned = np.eye(4)
    turned[:3, :3] = [[0.0, -1, 0], [1, 0, 0], [0, 0, 1]]
    turned[0, 3] = d
    # (The calib's 7-digit rotations are not quite orthonormal: inv, not transpose.)
    expected = T_cam0_imu @ turned @ np.linalg.inv(T_cam0_imu)
    np.testing.assert_allclose(drive.gt_poses[2], expected, atol=1e-9)
    assert drive.poses_path == path / "oxts" / "data"


# --------------------------------------------------------------------- bad input
def test_missing_velo_to_cam_is_said_and_the_lidar_stage_names_it(tmp_path):
    path = _small_drive(tmp_path, calib=("calib_cam_to_cam.txt", "calib_imu_to_velo.txt"))
    with pytest.warns(MissingDataWarning, match=r"no calib_velo_to_cam.txt \(needed by the "
                                                r"LiDAR and the OXTS poses\)"):
        drive = KittiRawDrive(path)
    assert not drive.has_lidar and drive.calib.T_cam0_velo is None
    assert drive.image(0, 2).shape == (375, 1242, 3)  # the cameras still work
    with pytest.raises(DataError, match=r"2011_09_26/calib_velo_to_cam.txt: the LiDAR was asked "
                                        r"for but the LiDAR-to-camera calibration file is "
                                        r"missing") as info:
        drive.scan(0)
    assert info.value.path == path.parent / "calib_velo_to_cam.txt"
    from slam_adapters.registry import get_pose_source

    with pytest.raises(DataError, match=r"calib_velo_to_cam.txt: the LiDAR was asked for"):
        get_pose_source("kiss-icp").check(drive)


def test_missing_cam_to_cam_is_an_error_at_open(tmp_path):
    path = _small_drive(tmp_path, calib=("calib_velo_to_cam.txt",))
    with pytest.raises(DataError, match=r"2011_09_26/calib_cam_to_cam.txt: calibration file is "
                                        r"missing; expected it in the drive's date folder"):
        KittiRawDrive(path)


def test_fewer_scans_than_images_is_an_error_at_open(tmp_path):
    path = _small_drive(tmp_path, frames=3, scans=2)
    with pytest.raises(DataError, match=r"velodyne_points/data: folder has 2 scans \(.bin\) but "
                                        r"image_02/data has 3 frames; expected one file per "
                                        r"frame") as info:
        open_sequence(str(path))
    assert info.value.path == path / "velodyne_points" / "data"


def test_malformed_oxts_line_names_file_and_line(tmp_path):
    good = _oxts_line(49.0, 8.4, 110.0)
    short = " ".join(good.split()[:29]) + "\n"
    path = _small_drive(tmp_path, oxts=[good, short, good])
    with pytest.raises(DataError, match=r"oxts/data/0000000001.txt:1: OXTS line has 29 values; "
                                        r"expected 30 numbers \(lat lon alt roll"):
        _quiet(path)
    (path / "oxts" / "data" / "0000000001.txt").write_text(good.replace("110.0", "high", 1))
    with pytest.raises(DataError, match=r"0000000001.txt:1: OXTS line holds a value that is not "
                                        r"a number"):
        _quiet(path)
    (path / "oxts" / "data" / "0000000001.txt").unlink()
    with pytest.raises(DataError, match=r"oxts/data: frame files are not numbered consecutively "
                                        r"from 0000000000.txt: found 0000000002.txt where "
                                        r"0000000001.txt was expected"):
        _quiet(path)


def test_malformed_timestamp_names_file_and_line(tmp_path):
    path = _small_drive(tmp_path)
    stamps = path / "image_02" / "timestamps.txt"
    stamps.write_text("2011-09-26 13:02:25.000000000\n2011-09-26 13:02:25.103\n"
                      "2011-09-26 13:02:25.2x\n")
    with pytest.raises(DataError, match=r"image_02/timestamps.txt:3: timestamp does not parse: "
                                        r"'2011-09-26 13:02:25.2x'"):
        _quiet(path)
    stamps.write_text("2011-09-26 13:02:25.000000000\n2011-09-26 13:02:25.103\n"
                      "2011-09-26 13:02:26.25\n")
    drive = _quiet(path)
    np.testing.assert_allclose(drive.times, [0.0, 0.103, 1.25], rtol=0, atol=1e-12)
    stamps.write_text("2011-09-26 13:02:25.0\n2011-09-26 13:02:25.1\n")
    with pytest.raises(DataError, match=r"timestamps.txt: timestamps file has 2 lines but the "
                                        r"drive has 3 frames"):
        _quiet(path)


def test_missing_parts_are_said_once_per_drive(tmp_path):
    path = _small_drive(tmp_path, calib=("calib_cam_to_cam.txt", "calib_velo_to_cam.txt"),
                        oxts=[_oxts_line(49.0, 8.4, 110.0)] * 3)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        first = KittiRawDrive(path)
        KittiRawDrive(path)
    said = [w for w in caught if issubclass(w.category, MissingDataWarning)]
    assert len(said) == 1
    text = str(said[0].message)
    assert "calib_imu_to_velo.txt (needed by the OXTS poses)" in text
    assert "timestamps.txt (times assume 10 Hz)" in text
    assert first.gt_poses is None
    from slam_adapters.registry import get_pose_source

    with pytest.raises(DataError, match=r"oxts/data: pose source 'gt' needs ground truth but "
                                        r"sequence 2011_09_26_drive_0001_sync has none; .*needs "
                                        r".*calib_imu_to_velo.txt"):
        get_pose_source("gt").check(first)


def test_info_command_describes_a_drive(capsys):
    from pipeline.cli import main

    path = require_shared(*DRIVE)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", MissingDataWarning)
        assert main(["info", str(path)]) == 0
    out = capsys.readouterr().out
    assert "frames     56  (0.000 .. 5.500 s)" in out
    assert "camera 2   1242x375  fx=721.538" in out
    assert "missing    oxts/data/ (no ground-truth poses)" in out
    assert "lidar      yes" in out and "poses      none" in out


def test_an_image_of_another_size_is_named(tmp_path):
    import cv2

    path = _small_drive(tmp_path)
    cv2.imwrite(str(path / "image_02" / "data" / "0000000002.png"), np.zeros((40, 60, 3), np.uint8))
    drive = _quiet(path)
    with pytest.raises(DataError, match=r"0000000002.png: image is 60x40 but frame 0 of camera 2 "
                                        r"is 1242x375"):
        drive.check_image_sizes()
    with pytest.raises(DataError, match=r"0000000002.png: image is 60x40"):
        drive.image(2, 2)
    assert drive.image(1, 2).shape == (375, 1242, 3)


def test_a_mistyped_drive_path_says_a_drive_is_missing(tmp_path):
    with pytest.raises(DataError, match=r"2011_09_26_drive_0099_sync: drive folder is missing; "
                                        r"expected <date>/<date>_drive_NNNN_sync"):
        open_sequence(str(tmp_path / "2011_09_26" / "2011_09_26_drive_0099_sync"))
