"""Trajectory metrics reproduce published figures; alignment, RPE, segment errors and the
trajectory file formats behave as documented.

Published figures (../shared/data/README.md) are compared at the precision they were
printed with: evo's stored APE results to 5 decimals (they are stored with 16), the
ORB-SLAM2 paper's Table I to its 2 decimals, kiss-icp's logs to their 3 decimals.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from afmap_core import kitti_io
from afmap_core.errors import DataError, PoseError
from slam_adapters.metrics import (align_poses, ate, drift, evaluate, kitti_segment_errors, rpe,
                                   umeyama)
from slam_adapters.rotations import (interpolate_pose, invert, matrix_from_quat, quat_from_matrix,
                                     so3_exp)
from slam_adapters.trajectory import (PoseStatus, Trajectory, read_kitti, read_status, read_tum,
                                      status_path)
from tests.conftest import SHARED

TRAJ = SHARED / "data" / "trajectories"

# Tr (T_cam0_velo) of KITTI odometry sequences 00-02 (one calibration day, 2011-10-03), as in
# their calib.txt. The excerpt's calib has no Tr line, and kiss-icp scored its runs in the
# LiDAR frame, so its logged ATE needs this to be reproduced to the printed digit.
TR_00_02 = np.vstack([np.array([
    4.276802385584e-04, -9.999672484946e-01, -8.084491683471e-03, -1.198459927713e-02,
    -7.210626507497e-03, 8.081198471645e-03, -9.999413164504e-01, -5.403984729748e-02,
    9.999738645903e-01, 4.859485810390e-04, -7.206933692422e-03, -2.921968648686e-01,
]).reshape(3, 4), [0.0, 0.0, 0.0, 1.0]])


def shared_file(*parts: str) -> Path:
    path = TRAJ.joinpath(*parts)
    if not path.exists():
        pytest.skip(f"needs {path} (the project's ../shared data), which is absent")
    return path


# --------------------------------------------------------------------- published figures
def test_evo_ape_of_orbslam2_on_sequence_00():
    gt = kitti_io.read_poses(shared_file("evo_kitti00", "KITTI_00_gt.txt"))
    est = kitti_io.read_poses(shared_file("evo_kitti00", "KITTI_00_ORB.txt"))
    a = ate(est, gt, align="se3")
    assert a.count == 4541
    assert a.rmse == pytest.approx(1.3034497145650266, abs=1e-5)
    assert a.mean == pytest.approx(1.1569971285389768, abs=1e-5)
    assert a.median == pytest.approx(1.065624769555848, abs=1e-5)
    assert a.max == pytest.approx(3.587949120678954, abs=1e-5)


def test_evo_ape_of_sptam_on_sequence_00():
    gt = kitti_io.read_poses(shared_file("evo_kitti00", "KITTI_00_gt.txt"))
    est = kitti_io.read_poses(shared_file("evo_kitti00", "KITTI_00_SPTAM.txt"))
    assert ate(est, gt, align="se3").rmse == pytest.approx(3.738487907582613, abs=1e-5)


def test_orbslam2_paper_segment_errors_on_sequence_00():
    """Table I of Mur-Artal & Tardos 2017, stereo 00: t_rel 0.70 %, r_rel 0.25 deg/100 m."""
    gt = kitti_io.read_poses(shared_file("evo_kitti00", "KITTI_00_gt.txt"))
    est = kitti_io.read_poses(shared_file("evo_kitti00", "KITTI_00_ORB.txt"))
    seg = kitti_segment_errors(est, gt)
    assert f"{seg.translation_percent:.2f}" == "0.70"
    assert f"{seg.rotation_deg_per_100m:.2f}" == "0.25"
    assert set(seg.per_length) == {100.0, 200.0, 300.0, 400.0, 500.0, 600.0, 700.0, 800.0}


@pytest.mark.parametrize("seq, t_percent, deg_per_m, ate_m, are_rad", [
    ("00", "0.527", "0.002", "3.515", "0.019"),
    ("01", "0.786", "0.001", "3.150", "0.016"),
])
def test_kiss_icp_logged_metrics(seq, t_percent, deg_per_m, ate_m, are_rad):
    """kiss-icp's *_result_metrics.log: it scored in the LiDAR frame, and saved the poses in
    the camera frame (*_poses_kitti.txt): taken back to the LiDAR frame with Tr, every
    printed digit comes out; in the camera frame the ATE differs in the third decimal only
    (the lever arm between the velodyne and cam0 enters the alignment)."""
    log = shared_file("kiss_icp_runs", f"{seq}_result_metrics.log").read_text()
    assert t_percent in log and ate_m in log  # the figures this test reproduces
    est_cam = kitti_io.read_poses(shared_file("kiss_icp_runs", f"{seq}_poses_kitti.txt"))
    gt_cam = kitti_io.read_poses(shared_file("kitti_gt", f"{seq}.txt"))
    to_velo = lambda P: invert(TR_00_02) @ P @ TR_00_02  # noqa: E731
    est, gt = to_velo(est_cam), to_velo(gt_cam)
    seg = kitti_segment_errors(est, gt)
    a = ate(est, gt, align="se3")
    assert f"{seg.translation_percent:.3f}" == t_percent
    assert f"{seg.rotation_deg_per_100m / 100:.3f}" == deg_per_m
    assert f"{a.rmse:.3f}" == ate_m
    assert f"{np.radians(a.rotation_rmse_deg):.3f}" == are_rad
    cam = ate(est_cam, gt_cam, align="se3")
    assert cam.rmse == pytest.approx(float(ate_m), abs=2e-3)
    assert f"{kitti_segment_errors(est_cam, gt_cam).translation_percent:.3f}" == t_percent


# --------------------------------------------------------------------- alignment and ATE
def _random_trajectory(n=60, seed=0):
    rng = np.random.default_rng(seed)
    poses = np.tile(np.eye(4), (n, 1, 1))
    for i in range(1, n):
        step = np.eye(4)
        step[:3, :3] = so3_exp(rng.normal(0, 0.02, 3))
        step[:3, 3] = [rng.normal(0, 0.05), rng.normal(0, 0.02), 1.0]
        poses[i] = poses[i - 1] @ step
    return poses


def test_umeyama_recovers_a_similarity():
    rng = np.random.default_rng(1)
    src = rng.normal(size=(50, 3))
    R = so3_exp(np.array([0.3, -0.2, 0.9]))
    dst = 2.5 * src @ R.T + [1.0, -2.0, 3.0]
    S = umeyama(src, dst, with_scale=True)
    assert np.allclose(S[:3, :3], 2.5 * R, atol=1e-10)
    assert np.allclose(S[:3, 3], [1.0, -2.0, 3.0], atol=1e-10)
    S3 = umeyama(src, dst, with_scale=False)
    assert np.allclose(S3[:3, :3], R, atol=1e-10)  # rotation right even without scale


def test_ate_se3_and_sim3_of_a_moved_and_scaled_copy():
    gt = _random_trajectory()
    M = np.eye(4)
    M[:3, :3] = so3_exp(np.array([0.1, 0.5, -0.2]))
    M[:3, 3] = [5.0, 1.0, -3.0]
    moved = M @ gt
    assert ate(moved, gt, align="se3").rmse < 1e-9
    scaled = moved.copy()
    scaled[:, :3, 3] *= 0.5
    assert ate(scaled, gt, align="se3").rmse > 1.0  # a scale error SE(3) cannot hide
    a = ate(scaled, gt, align="sim3")
    assert a.rmse < 1e-9 and a.scale == pytest.approx(2.0, rel=1e-9)
    # 'auto' follows the trajectory's metric flag.
    mono = Trajectory(scaled, source="mono", metric=False)
    assert ate(mono, gt).align == "sim3"
    assert ate(Trajectory(moved), gt).align == "se3"


def test_ate_reports_rmse_mean_median_max_of_known_errors():
    gt = _random_trajectory(n=4)
    est = gt.copy()
    offsets = np.array([0.0, 1.0, 2.0, 3.0])
    est[:, :3, 3] += offsets[:, None] * [1.0, 0.0, 0.0]
    a = ate(est, gt, align="none")
    assert a.rmse == pytest.approx(np.sqrt(np.mean(offsets ** 2)))
    assert (a.mean, a.median, a.max) == pytest.approx((1.5, 1.5, 3.0))


def test_rpe_of_a_constant_step_error():
    gt = _random_trajectory()
    est = gt.copy()
    for i in range(1, len(est)):  # every step 1 % longer
        est[i] = est[i - 1] @ _scaled_step(invert(gt[i - 1]) @ gt[i], 1.01)
    r = rpe(est, gt, 1)
    steps = np.linalg.norm((invert(gt[:-1]) @ gt[1:])[:, :3, 3], axis=1)
    assert r.translation.mean == pytest.approx(0.01 * steps.mean(), rel=1e-6)
    assert r.rotation_deg.max < 1e-6
    with pytest.raises(PoseError, match="delta"):
        rpe(est, gt, len(gt))


def _scaled_step(T, s):
    T = T.copy()
    T[:3, 3] *= s
    return T


def test_segment_errors_follow_the_devkit_definition():
    """Straight drive of 1 m per frame, the estimate 2 % long: every segment errs 2 % of its
    length, no rotation; the end frame is the first beyond start + length."""
    n = 400
    gt = np.tile(np.eye(4), (n, 1, 1))
    gt[:, 2, 3] = np.arange(n, dtype=float)
    est = gt.copy()
    est[:, 2, 3] *= 1.02
    seg = kitti_segment_errors(est, gt)
    # A length-L segment from frame a ends at a + L + 1 (the first frame *beyond* a + L), so
    # it spans L + 1 m and errs 2 % of that, divided by L.
    expected = [2.0 * (L + 1) / L for L in (100, 200, 300) for a in range(0, n, 10)
                if a + L + 1 < n]
    assert seg.translation_percent == pytest.approx(np.mean(expected), rel=1e-9)
    assert seg.count == len(expected)
    assert seg.rotation_deg_per_100m == pytest.approx(0.0, abs=1e-9)
    # Start frames 0, 10, ..., 290 reach 100 m (end frame 101 .. 391 < 400): 30 segments.
    assert seg.per_length[100.0][2] == 30
    assert 400.0 not in seg.per_length  # no 400 m segment fits in 399 m
    with pytest.raises(PoseError, match="shorter than the shortest KITTI segment"):
        kitti_segment_errors(est[:50], gt[:50])


def test_drift_and_evaluate_on_a_monocular_copy():
    gt = _random_trajectory()
    est = gt.copy()
    est[:, :3, 3] *= 0.1  # a monocular map's unit
    traj = Trajectory(est, source="orb-mono", metric=False)
    m = evaluate(traj, gt)
    assert m["ate"]["align"] == "sim3" and m["ate"]["rmse"] < 1e-9
    assert m["ate_se3"]["rmse"] > 1.0
    assert m["drift"]["translation_m"] < 1e-9
    assert m["kitti"] is None  # 59 m of path: shorter than 100 m
    assert drift(gt, gt)["translation_percent"] < 1e-9


def test_alignment_mask_uses_only_the_chosen_frames():
    gt = _random_trajectory()
    est = gt.copy()
    est[40:, :3, 3] += 10.0  # garbage after frame 40
    mask = np.arange(len(gt)) < 40
    aligned, _ = align_poses(est, gt, "se3", mask)
    assert np.allclose(aligned[:40], gt[:40], atol=1e-9)
    assert ate(est, gt, align="se3", mask=mask).rmse < 1e-9


# --------------------------------------------------------------------- rotations and files
def test_quaternions_round_trip_and_slerp_halves_the_angle():
    rng = np.random.default_rng(3)
    R = np.stack([so3_exp(rng.normal(0, 1.5, 3)) for _ in range(200)])
    R2 = matrix_from_quat(quat_from_matrix(R))
    assert np.abs(R - R2).max() < 1e-12
    T0, T1 = np.eye(4), np.eye(4)
    T1[:3, :3] = so3_exp(np.array([0.0, 0.8, 0.0]))
    T1[:3, 3] = [2.0, 0.0, 4.0]
    mid = interpolate_pose(T0, T1, 0.5)
    assert np.allclose(mid[:3, :3], so3_exp(np.array([0.0, 0.4, 0.0])), atol=1e-12)
    assert np.allclose(mid[:3, 3], [1.0, 0.0, 2.0])


def test_kitti_and_status_files_round_trip(tmp_path):
    poses = _random_trajectory(n=10)
    status = np.array([0, 0, 3, 3, 1, 0, 2, 2, 0, 0], np.int8)
    traj = Trajectory(poses, status, np.arange(10) * 0.1, "orb-stereo", True)
    path = tmp_path / "poses.txt"
    traj.write_kitti(path)
    assert status_path(path).name == "poses.status.txt"
    back = read_kitti(path)
    assert np.array_equal(back.poses, poses)
    assert np.array_equal(back.status, status)
    assert PoseStatus(int(back.status[2])) is PoseStatus.LOST
    assert (back.source, back.metric) == ("orb-stereo", True)
    # A monocular trajectory read back is still monocular (and scored with Sim(3)).
    Trajectory(poses, status, source="orb-mono", metric=False).write_kitti(path)
    assert read_kitti(path).metric is False


def test_tum_round_trip(tmp_path):
    poses = _random_trajectory(n=10)
    traj = Trajectory(poses, times=np.linspace(0.0, 0.9, 10))
    path = tmp_path / "poses_tum.txt"
    traj.write_tum(path)
    t, P = read_tum(path)
    assert np.allclose(t, traj.times)
    assert np.abs(P - poses).max() < 1e-12


@pytest.mark.parametrize("text, message", [
    ("0.0 1 2 3 0 0 0 1\n0.1 1 2 3 0 0 1\n", r"poses\.txt:2: TUM line has 7 values; expected 8"),
    ("0.0 1 2 3 0 0 0 1\n0.1 1 2 x 0 0 0 1\n", r"poses\.txt:2: .*not a number"),
    ("0.0 1 2 3 0 0 0 0\n", r"poses\.txt:1: .*zero quaternion"),
    ("0.5 1 2 3 0 0 0 1\n0.4 1 2 3 0 0 0 1\n", r"poses\.txt:2: .*does not increase"),
])
def test_bad_tum_lines_name_file_and_line(tmp_path, text, message):
    path = tmp_path / "poses.txt"
    path.write_text(text)
    with pytest.raises(DataError, match=message):
        read_tum(path)


def test_bad_status_line_names_file_and_line(tmp_path):
    path = tmp_path / "p.status.txt"
    path.write_text("0 TRACKED\n1 WANDERING\n")
    with pytest.raises(DataError, match=r"p\.status\.txt:2: .*TRACKED, RECOVERED"):
        read_status(path)
