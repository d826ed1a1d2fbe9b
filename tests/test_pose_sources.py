"""Pose sources: every source by name, on the real KITTI excerpt and on a synthetic street
with a stop and turns; losses flagged and recovered; a stopped car holds still; bad input
named.

Bounds are stated where they are checked, with what was measured when they were set
(benchmarks/RESULTS_poses.md has the current figures); they leave room for the run-to-run
spread of other OpenCV builds, not for a change of behaviour.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from afmap_core.errors import ConfigError, DataError
from afmap_core.kitti import KittiSequence
from pipeline.cli import main as afmap
from pipeline.data.kitti_writer import SequenceWriter
from slam_adapters.metrics import ate, drift
from slam_adapters.registry import available_sources, get_pose_source
from slam_adapters.rotations import invert
from slam_adapters.trajectory import PoseStatus, Trajectory, format_tum, read_kitti
from tests.conftest import SHARED

KITTI = SHARED / "data" / "kitti_odometry"


def kitti_06() -> KittiSequence:
    path = KITTI / "sequences" / "06"
    if not path.is_dir():
        pytest.skip(f"needs {path} (the project's ../shared data), which is absent")
    return KittiSequence(path)


@pytest.fixture(scope="module")
def seq06() -> KittiSequence:
    return kitti_06()


def copy_of_06(root: Path, black=(), stop: tuple[int, int] | None = None) -> KittiSequence:
    """The 06 excerpt rewritten under `root`: frames in `black` all black (a loss), and with
    `stop=(a, n)` frame a repeated n more times (the car standing still, ground truth held)."""
    src = kitti_06()
    order = list(range(len(src)))
    if stop:
        a, n = stop
        order = order[:a] + [a] * n + order[a:]
    with SequenceWriter(root, "06", src.calib) as w:
        for k, i in enumerate(order):
            images = {c: src.image(i, c) for c in (0, 1)}
            if k in black:
                images = {c: np.zeros_like(v) for c, v in images.items()}
            w.add_frame(0.1 * k, images=images, pose=src.gt_poses[i])
    return KittiSequence(root / "sequences" / "06")


# --------------------------------------------------------------------- registry
def test_registry_names_every_source():
    assert available_sources() == ["gt", "orb-stereo", "orb-mono", "kiss-icp", "file:PATH"]
    for spec in ("gt", "orb-stereo", "orb-mono", "kiss-icp", "file:x.txt"):
        src = get_pose_source(spec)
        assert src.name == spec
    assert get_pose_source("orb-mono").metric is False
    assert get_pose_source("file:x.txt", metric=False).metric is False


@pytest.mark.parametrize("spec, kwargs, message", [
    ("orb2", {}, r"unknown pose source 'orb2'; expected one of gt, orb-stereo"),
    ("file:", {}, r"needs a path"),
    ("gt", {"seed": 1}, r"'gt' takes no options"),
    ("orb-mono", {"scale_polcy": "none"}, r"scale_polcy: Extra inputs are not permitted"),
    ("orb-mono", {"scale_policy": "magic"}, r"scale_policy: Input should be"),
])
def test_registry_rejects_unknown_sources_and_options(spec, kwargs, message):
    with pytest.raises(ConfigError, match=message):
        get_pose_source(spec, **kwargs)


# --------------------------------------------------------------------- real KITTI excerpt
def test_gt_source_is_the_ground_truth(seq06):
    traj = get_pose_source("gt").estimate(seq06, progress=False)
    assert np.array_equal(traj.poses, seq06.gt_poses)
    assert traj.count(PoseStatus.TRACKED) == len(seq06)


def test_orb_stereo_on_kitti_06(seq06):
    """Measured: ATE 0.17 m (0.28 % of 59.9 m), end drift 1.1 %, 1.3 deg (the excerpt's
    ground truth itself turns 0.5 deg less than the images in its first 5 frames)."""
    traj = get_pose_source("orb-stereo").estimate(seq06, progress=False)
    length = traj.path_length
    assert traj.count(PoseStatus.TRACKED) == len(seq06)
    a = ate(traj, seq06.gt_poses)
    assert a.align == "se3"
    assert a.rmse < 0.01 * length  # the aim: ATE under 1 % of the path
    d = drift(traj, seq06.gt_poses)
    assert d["translation_percent"] < 2.0
    assert d["rotation_deg"] < 2.5
    assert abs(length / d["path_length_m"] - 1) < 0.02  # metric scale from the stereo rig


def test_orb_mono_sim3_to_gt_on_kitti_06(seq06):
    """Measured: Sim(3) ATE 0.044 m (0.07 % of the path); 2.6 m without the windowed
    bundle adjustment."""
    traj = get_pose_source("orb-mono", scale_policy="sim3-to-gt").estimate(seq06, progress=False)
    assert traj.metric is False
    assert traj.count(PoseStatus.LOST) == 0
    a = ate(traj, seq06.gt_poses)
    assert a.align == "sim3"
    assert a.rmse < 0.01 * drift(traj, seq06.gt_poses)["path_length_m"]
    assert a.scale == pytest.approx(1.0, abs=0.01)  # already aligned by the policy


def test_orb_mono_ground_height_scale_on_kitti_06(seq06):
    """Metres without ground truth, from the 1.65 m camera height. Measured: the scale comes
    out 6 % long on this excerpt (its road lies 1.57 m below cam0 when measured with the
    ground-truth poses, not the nominal 1.65 m), the shape as good as with sim3-to-gt."""
    traj = get_pose_source("orb-mono", scale_policy="ground-height").estimate(
        seq06, progress=False)
    a = ate(traj, seq06.gt_poses, align="sim3")
    assert 0.85 < a.scale < 1.15  # the Sim(3) fit's correction of our scale
    assert a.rmse < 0.01 * drift(traj, seq06.gt_poses)["path_length_m"]


def test_stream_yields_poses_as_frames_come(seq06):
    stream = get_pose_source("orb-stereo").stream(seq06)
    first = [next(stream) for _ in range(3)]
    assert [e.index for e in first] == [0, 1, 2]
    assert np.allclose(first[0].T_w_cam0, np.eye(4))
    assert first[2].T_w_cam0[2, 3] > 1.5  # 2.4 m forward by frame 2
    stream.close()


@pytest.mark.parametrize("spec", ["orb-stereo", "orb-mono"])
def test_stopped_car_holds_the_pose(tmp_path, spec):
    """Frame 15 repeated 10 times: the source must see no parallax and hold the pose."""
    seq = copy_of_06(tmp_path, stop=(15, 10))
    traj = get_pose_source(spec, **({"scale_policy": "sim3-to-gt"} if spec == "orb-mono" else {})
                           ).estimate(seq, progress=False)
    still = traj.positions[15:26]
    assert np.abs(still - still[0]).max() < 1e-9  # not a millimetre of drift: held
    assert traj.info["held"] >= 10
    assert traj.count(PoseStatus.LOST) == 0
    assert ate(traj, seq.gt_poses).rmse < 0.01 * traj.path_length


@pytest.mark.parametrize("spec", ["orb-stereo", "orb-mono"])
def test_lost_frames_are_flagged_and_tracking_recovers(tmp_path, spec):
    """Frames 20-22 black (a tunnel exit, a covered lens): LOST, predicted with the constant
    velocity model, then RECOVERED and tracked again, the trajectory still metric-accurate."""
    seq = copy_of_06(tmp_path, black=(20, 21, 22))
    opts = {"scale_policy": "sim3-to-gt"} if spec == "orb-mono" else {}
    traj = get_pose_source(spec, **opts).estimate(seq, progress=False)
    status = traj.status
    assert all(status[i] == PoseStatus.LOST for i in (20, 21, 22))
    assert np.all(status[:20] == PoseStatus.TRACKED)
    recovered = np.nonzero(status == PoseStatus.RECOVERED)[0]
    assert len(recovered) == 1 and 22 < recovered[0] <= 26
    assert np.all(status[recovered[0] + 1:] == PoseStatus.TRACKED)
    # Predictions through the gap keep going forward, at about the right speed.
    steps = np.linalg.norm(np.diff(traj.positions[19:24], axis=0), axis=1)
    assert np.all(np.abs(steps - 1.2) < 0.3)
    assert ate(traj, seq.gt_poses).rmse < 0.01 * traj.path_length


# --------------------------------------------------------------------- trajectory files
def test_file_source_tum_keyframes_are_interpolated(tmp_path, seq06):
    keys = np.arange(0, 46, 5)  # ORB-SLAM2 mono style: keyframes only, the last at frame 45
    path = tmp_path / "keyframes_tum.txt"
    # Stamps 2 ms late (within the association tolerance, half a frame interval).
    path.write_text(format_tum(seq06.times[keys] + 0.002, seq06.gt_poses[keys]))
    traj = get_pose_source(f"file:{path}").estimate(seq06, progress=False)
    status = traj.status
    assert np.all(status[keys] == PoseStatus.TRACKED)
    between = np.setdiff1d(np.arange(46), keys)
    assert np.all(status[between] == PoseStatus.INTERPOLATED)
    assert np.all(status[46:] == PoseStatus.LOST)  # after the last keyframe: held, not made up
    err = np.linalg.norm(traj.positions[:46] - seq06.gt_poses[:46, :3, 3], axis=1)
    # 10 Hz driving is smooth: SLERP + linear in time is within 3 cm, 2.4 cm of it the 2 ms
    # stamp offset at 12 m/s.
    assert err.max() < 0.03


def test_file_source_kitti_round_trip(tmp_path, seq06):
    path = tmp_path / "06.txt"
    Trajectory(seq06.gt_poses).write_kitti(path)
    traj = get_pose_source(f"file:{path}").estimate(seq06, progress=False)
    assert np.array_equal(traj.poses, seq06.gt_poses)


def test_file_source_with_the_wrong_number_of_poses(tmp_path, seq06):
    path = tmp_path / "short.txt"
    Trajectory(seq06.gt_poses[:40]).write_kitti(path, with_status=False)
    with pytest.raises(DataError, match=r"short\.txt: KITTI trajectory has 40 poses but "
                                         r"sequence 06 has 51 frames"):
        get_pose_source(f"file:{path}").estimate(seq06, progress=False)


def test_file_source_with_a_bad_line(tmp_path, seq06):
    path = tmp_path / "bad.txt"
    lines = [" ".join(str(v) for v in T[:3].ravel()) for T in seq06.gt_poses]
    lines[6] = lines[6].rsplit(" ", 1)[0]  # 11 numbers
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(DataError, match=r"bad\.txt:7: pose line has 11 values; expected 12"):
        get_pose_source(f"file:{path}").estimate(seq06, progress=False)


def test_file_source_for_another_sequence(tmp_path, seq06):
    path = tmp_path / "other_tum.txt"
    path.write_text(format_tum(seq06.times + 100.0, seq06.gt_poses))
    with pytest.raises(DataError, match=r"other_tum\.txt: pose 1 has timestamp 100\.0+ s.*is "
                                         r"the file for this sequence"):
        get_pose_source(f"file:{path}").estimate(seq06, progress=False)


def test_missing_file(tmp_path, seq06):
    with pytest.raises(DataError, match=r"nothing\.txt: trajectory file is missing"):
        get_pose_source(f"file:{tmp_path / 'nothing.txt'}").stream(seq06)


# --------------------------------------------------------------------- missing sensors
def test_kiss_icp_on_a_sequence_without_scans(seq06):
    with pytest.raises(DataError, match=r"'kiss-icp' needs LiDAR scans but sequence 06 has no "
                                        r"velodyne/ folder"):
        get_pose_source("kiss-icp").stream(seq06)


def test_kiss_icp_without_the_lidar_extrinsic(tmp_path, seq06):
    with SequenceWriter(tmp_path, "00", seq06.calib) as w:  # scans, but calib has no Tr
        for i in range(2):
            w.add_frame(0.1 * i, scan=np.zeros((10, 4), np.float32))
    seq = KittiSequence(tmp_path / "sequences" / "00")
    with pytest.raises(DataError, match=r"calib\.txt: pose source 'kiss-icp' needs the "
                                        r"LiDAR-to-camera extrinsic but .* has no 'Tr:' line"):
        get_pose_source("kiss-icp").stream(seq)


@pytest.mark.parametrize("spec, opts", [("orb-stereo", {"cameras": (2, 3)}),
                                        ("orb-mono", {"camera": 2})])
def test_colour_camera_on_a_grey_only_sequence(seq06, spec, opts):
    with pytest.raises(DataError, match=r"camera 2 was asked for but the calibration has no P2 "
                                        r"line \(it has P0, P1\)"):
        get_pose_source(spec, **opts).stream(seq06)


def test_gt_and_sim3_need_ground_truth(tmp_path, seq06):
    with SequenceWriter(tmp_path, "11", seq06.calib) as w:
        for i in range(3):
            w.add_frame(0.1 * i, images={0: seq06.image(i, 0)})
    seq = KittiSequence(tmp_path / "sequences" / "11")
    with pytest.raises(DataError, match=r"'gt' needs ground truth but sequence 11 has none"):
        get_pose_source("gt").stream(seq)
    with pytest.raises(DataError, match=r"'sim3-to-gt' needs ground truth"):
        get_pose_source("orb-mono", scale_policy="sim3-to-gt").stream(seq)


# --------------------------------------------------------------------- command line
def test_afmap_poses_writes_trajectory_status_and_metrics(tmp_path, seq06, capsys):
    out = tmp_path / "06_orb2.txt"
    rc = afmap(["poses", "--poses", "orb-stereo", "--sequence", str(seq06.path), "--out",
                str(out), "--quiet"])
    assert rc == 0
    text = capsys.readouterr().out
    assert "ATE (se3)" in text and "drift (end point)" in text
    traj = read_kitti(out)
    assert len(traj) == 51 and traj.count(PoseStatus.TRACKED) == 51
    assert (tmp_path / "06_orb2.metrics.json").is_file()


def test_afmap_poses_reports_bad_input(tmp_path, seq06, capsys):
    rc = afmap(["poses", "--poses", "kiss-icp", "--sequence", str(seq06.path), "--out",
                str(tmp_path / "x.txt")])
    assert rc == 1
    assert "velodyne/" in capsys.readouterr().err
    rc = afmap(["poses", "--poses", "orb-stereo", "--scale-policy", "none", "--sequence",
                str(seq06.path), "--out", str(tmp_path / "x.txt")])
    assert rc == 1
    assert "--scale-policy is an option of orb-mono" in capsys.readouterr().err


# --------------------------------------------------------------------- synthetic street
@pytest.fixture(scope="module")
def street(tmp_path_factory) -> KittiSequence:
    """Seed 3 of the generator: 120 frames (62 m), a 50 deg turn, a 9-frame stop at frame 54,
    moving cars; half KITTI resolution (620 x 188) to keep the render under a minute."""
    synth = pytest.importorskip("pipeline.data.synth")
    from configs.synth import SynthConfig

    cfg = SynthConfig(seed=3, frames=120, width=620, height=188, cameras=(0, 1),
                      dense_depth=False, dynamic_masks=False)
    return synth.generate_sequence(cfg, tmp_path_factory.mktemp("street"), "00", progress=False)


def _stop_window(seq: KittiSequence) -> np.ndarray:
    steps = np.linalg.norm(np.diff(seq.gt_poses[:, :3, 3], axis=0), axis=1)
    return np.nonzero(steps < 1e-4)[0] + 1  # frames that did not move since the previous


@pytest.mark.slow
@pytest.mark.parametrize("spec, opts, bound", [
    ("kiss-icp", {}, 0.01),                            # ground: split; measured 0.030 %
    ("kiss-icp", {"ground": "keep"}, 0.01),            # measured 0.05 %
    ("kiss-icp", {"ground": "drop"}, 0.01),            # measured 0.045 %
    ("orb-stereo", {}, 0.02),                          # measured 0.10 %
    ("orb-mono", {"scale_policy": "sim3-to-gt"}, 0.02),  # measured 0.23 %
    ("orb-mono", {"scale_policy": "ground-height"}, 0.02),  # measured 0.18 %
])
@pytest.mark.slow
def test_every_source_tracks_the_synthetic_street(street, spec, opts, bound):
    gt = street.gt_poses
    stop = _stop_window(street)
    assert len(stop) >= 5  # the street has its stop
    traj = get_pose_source(spec, **opts).estimate(street, progress=False)
    length = float(np.linalg.norm(np.diff(gt[:, :3, 3], axis=0), axis=1).sum())
    # No frame is left unflagged: every frame is TRACKED, and each is close to the truth.
    assert traj.count(PoseStatus.TRACKED) == len(street)
    a = ate(traj, gt)
    assert a.rmse < bound * length
    aligned = (a.alignment @ traj.poses) if a.align == "se3" else None
    if aligned is not None:
        err = np.linalg.norm(aligned[:, :3, 3] - gt[:, :3, 3], axis=1)
        assert err.max() < 3 * bound * length
    # While the car stands, the pose stands too (no drift from noise or moving cars).
    # kiss-icp without the road's returns moves up to 1.66 cm a frame here as the cars pass
    # (0.86 cm with the road, which holds a standing car in place), with its horizontal
    # motion from the registration without them (ground: split, the default) 1.39 cm:
    # 2 cm for those two.
    moved = np.linalg.norm(np.diff(traj.positions[stop[0] - 1:stop[-1] + 1], axis=0), axis=1)
    kiss_without_road = spec == "kiss-icp" and opts.get("ground", "split") in ("split", "drop")
    assert moved.max() < (0.02 if kiss_without_road else 0.01)
    if spec == "orb-mono" and opts["scale_policy"] == "ground-height":
        assert 0.9 < a.scale < 1.1  # measured 0.98 on this street: metres without ground truth


@pytest.mark.slow
def test_gt_and_file_sources_on_the_synthetic_street(street, tmp_path):
    traj = get_pose_source("gt").estimate(street, progress=False)
    path = tmp_path / "street.txt"
    traj.write_kitti(path)
    back = get_pose_source(f"file:{path}").estimate(street, progress=False)
    assert np.array_equal(back.poses, street.gt_poses)
    # kiss-icp poses are T_w_cam0: frame 0 is the identity, like the ground truth's.
    kiss = get_pose_source("kiss-icp").estimate(street, progress=False)
    assert np.allclose(kiss.poses[0], np.eye(4), atol=1e-9)
    assert np.allclose(invert(kiss.poses[1]) @ kiss.poses[2],
                       invert(street.gt_poses[1]) @ street.gt_poses[2], atol=0.02)
