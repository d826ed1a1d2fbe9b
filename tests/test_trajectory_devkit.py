"""Trajectory files as other tools write them, scored as the KITTI devkit scores them.

- The `convention="devkit"` metrics agree with a direct transcription, written below, of
  the devkit's `evaluate_odometry.cpp` (as kitti-odom-eval runs it in Python: poses keyed
  by frame number, segments of 100..800 m starting at frame numbers divisible by 10,
  rotation error acos((trace - 1) / 2)), on the ground truth in ../shared with
  perturbations this test makes, indexed files starting at frames 2 and 4 included.
  Tolerance 1e-9 relative: both sides compute in float64; they differ in the order of a
  few products (our rigid inverse is a transpose, the transcription's np.linalg.inv) and
  acos amplifies a rounding of 1e-16 in its argument to 1e-16 / angle, below 1e-12 here.
- Each malformed file is a DataError of one line naming the file and line; the format
  sniffer and the reader agree on what they accept.
"""
from __future__ import annotations

import math
import re
import warnings

import numpy as np
import pytest
from conftest import require_shared

from afmap_core import kitti_io
from afmap_core.errors import DataError
from afmap_core.kitti import KittiSequence
from pipeline.cli import main as afmap
from slam_adapters.metrics import evaluate, kitti_segment_errors, rpe
from slam_adapters.registry import get_pose_source
from slam_adapters.rotations import so3_exp
from slam_adapters.trajectory import (PoseFileWarning, Trajectory, format_tum, read_kitti,
                                      read_pose_file, sniff_format)
from slam_adapters.trajectory_file import fill_frames

LENGTHS = [100, 200, 300, 400, 500, 600, 700, 800]


# ------------------------------------------------------------ the devkit, transcribed
def devkit_trajectory_distances(poses: dict) -> list[float]:
    dist = [0.0]
    keys = sorted(poses)
    for i in range(len(keys) - 1):
        P1, P2 = poses[keys[i]], poses[keys[i + 1]]
        dx, dy, dz = P1[0, 3] - P2[0, 3], P1[1, 3] - P2[1, 3], P1[2, 3] - P2[2, 3]
        dist.append(dist[i] + math.sqrt(dx * dx + dy * dy + dz * dz))
    return dist


def devkit_last_frame_from_segment_length(dist, first_frame, length) -> int:
    for i in range(first_frame, len(dist)):
        if dist[i] > dist[first_frame] + length:
            return i
    return -1


def devkit_rotation_error(pose_error) -> float:
    a, b, c = pose_error[0, 0], pose_error[1, 1], pose_error[2, 2]
    d = 0.5 * (a + b + c - 1.0)
    return math.acos(max(min(d, 1.0), -1.0))


def devkit_translation_error(pose_error) -> float:
    dx, dy, dz = pose_error[0, 3], pose_error[1, 3], pose_error[2, 3]
    return math.sqrt(dx * dx + dy * dy + dz * dz)


def devkit_sequence_errors(poses_gt: dict, poses_result: dict) -> tuple[float, float, int]:
    """(t_err %, r_err deg/100 m, pairs): calcSequenceErrors, then the means of saveStats."""
    err = []
    step_size = 10
    dist = devkit_trajectory_distances(poses_gt)
    for first_frame in range(0, len(poses_gt), step_size):
        for length in LENGTHS:
            last_frame = devkit_last_frame_from_segment_length(dist, first_frame, length)
            if (last_frame == -1 or last_frame not in poses_result
                    or first_frame not in poses_result):
                continue
            pose_delta_gt = np.linalg.inv(poses_gt[first_frame]) @ poses_gt[last_frame]
            pose_delta_result = (np.linalg.inv(poses_result[first_frame])
                                 @ poses_result[last_frame])
            pose_error = np.linalg.inv(pose_delta_result) @ pose_delta_gt
            err.append((devkit_rotation_error(pose_error) / length,
                        devkit_translation_error(pose_error) / length))
    r = np.mean([e[0] for e in err])
    t = np.mean([e[1] for e in err])
    return 100 * t, r / math.pi * 180 * 100, len(err)


def devkit_rpe(poses_gt: dict, poses_result: dict) -> tuple[float, float]:
    """(mean translation m, mean rotation deg) of consecutive frames: kitti-odom-eval's
    compute_RPE (rel_err = inv(gt_rel) @ pred_rel)."""
    trans, rot = [], []
    for i in sorted(poses_result)[:-1]:
        gt_rel = np.linalg.inv(poses_gt[i]) @ poses_gt[i + 1]
        pred_rel = np.linalg.inv(poses_result[i]) @ poses_result[i + 1]
        rel_err = np.linalg.inv(gt_rel) @ pred_rel
        trans.append(devkit_translation_error(rel_err))
        rot.append(devkit_rotation_error(rel_err))
    return float(np.mean(trans)), float(np.mean(rot)) * 180 / math.pi


# ------------------------------------------------------------ data
def perturbed(gt: np.ndarray, seed: int, scale: float = 1.01) -> np.ndarray:
    """An estimate drifting like visual odometry: every relative motion of the ground
    truth a little too long, rotated by ~0.05 deg and shifted by ~1 cm, chained."""
    rng = np.random.default_rng(seed)
    est = np.empty_like(gt)
    est[0] = gt[0]
    for i in range(1, len(gt)):
        step = np.linalg.inv(gt[i - 1]) @ gt[i]
        noise = np.eye(4)
        noise[:3, :3] = so3_exp(rng.normal(0, 1e-3, 3))
        noise[:3, 3] = rng.normal(0, 0.01, 3)
        step[:3, 3] *= scale
        est[i] = est[i - 1] @ step @ noise
    return est


def ground_truth(which: str) -> np.ndarray:
    if which == "odometry-06":
        return kitti_io.read_poses(require_shared("data", "kitti_odometry", "poses", "06.txt"))
    name, _, n = which.partition("[:")
    poses = kitti_io.read_poses(require_shared("data", "trajectories", "kitti_gt",
                                               f"{name}.txt"))
    return poses[: int(n.rstrip("]"))] if n else poses


def write_indexed(path, poses: np.ndarray, frames: np.ndarray, sep: str = " ") -> None:
    path.write_text("".join(sep.join([str(int(f))] + [repr(float(v)) for v in T[:3].ravel()])
                            + "\n" for f, T in zip(frames, poses)))


def as_dict(poses: np.ndarray, frames) -> dict:
    return {int(f): poses[k] for k, f in enumerate(frames)}


# ------------------------------------------------------------ devkit agreement
# 04: 271 frames, 394 m (segments of 100..300 m); the first 301 frames of 01 (highway,
# 647 m: 100..600 m); the 51 frames of ../shared's 06 (60 m: RPE only).
@pytest.mark.parametrize("which", ["04", "01[:301]", "odometry-06"])
@pytest.mark.parametrize("start", [0, 2, 4])
def test_devkit_convention_matches_the_transcribed_devkit(tmp_path, which, start):
    gt = ground_truth(which)
    est = perturbed(gt, seed=len(gt) + start)
    path = tmp_path / "result.txt"
    frames = np.arange(start, len(gt))
    write_indexed(path, est[start:], frames)  # kitti-odom-eval's 13-column format
    pf = read_pose_file(path)
    assert pf.format == "kitti-indexed" and np.array_equal(pf.frames, frames)
    traj = fill_frames(pf.frames, 0.1 * pf.frames, pf.poses, 0.1 * np.arange(len(gt)),
                       "file", True)
    assert traj.held.sum() == len(gt) - start
    m = evaluate(traj, gt, convention="devkit")
    assert m["scored_frames"] == len(gt) - start

    t_mean, r_mean = devkit_rpe(as_dict(gt, range(len(gt))), as_dict(pf.poses, frames))
    assert m["rpe"]["translation"]["mean"] == pytest.approx(t_mean, rel=1e-9)
    assert m["rpe"]["rotation_deg"]["mean"] == pytest.approx(r_mean, rel=1e-9)
    if which == "odometry-06":
        assert m["kitti"] is None  # 60 m: no segment
        return
    t_seg, r_seg, pairs = devkit_sequence_errors(as_dict(gt, range(len(gt))),
                                                 as_dict(pf.poses, frames))
    k = m["kitti"]
    assert k["count"] == pairs
    assert k["translation_percent"] == pytest.approx(t_seg, rel=1e-9)
    assert k["rotation_deg_per_100m"] == pytest.approx(r_seg, rel=1e-9)

    # Our convention starts at the file's own first frame (2, 12, .. or 4, 14, ..): other
    # segments, so another figure, unless the file starts at frame 0. There it agrees to
    # 1e-6: it inverts poses as rigid (R^T), and KITTI's rotations are rigid to 2e-7 only;
    # its atan2 angles equal acos ones to the precision acos has.
    ours = kitti_segment_errors(pf.poses, gt, frames=pf.frames)
    if start == 0:
        assert ours.count == pairs
        assert ours.translation_percent == pytest.approx(t_seg, rel=1e-6)
        assert ours.rotation_deg_per_100m == pytest.approx(r_seg, rel=1e-6)
    else:
        assert ours.translation_percent != pytest.approx(t_seg, rel=1e-6)
    assert rpe(pf.poses, gt, 1, pf.frames).rotation_deg.mean == pytest.approx(r_mean, rel=1e-6)


def test_a_file_source_scores_only_the_frames_it_holds(tmp_path):
    """On the real 06 excerpt through `file:`: an indexed file from frame 4 is scored on
    its 47 frames; the frames before it are held (LOST) and not scored."""
    seq = KittiSequence(require_shared("data", "kitti_odometry", "sequences", "06"))
    est = perturbed(seq.gt_poses, seed=6)
    path = tmp_path / "from4.txt"
    write_indexed(path, est[4:], np.arange(4, len(seq)))
    traj = get_pose_source(f"file:{path}").estimate(seq, progress=False)
    assert np.flatnonzero(traj.held).tolist() == list(range(4, len(seq)))
    assert np.array_equal(traj.poses[4:], est[4:]) and np.array_equal(traj.poses[0], est[4])
    m = evaluate(traj, seq.gt_poses, convention="devkit")
    assert m["ate"]["count"] == len(seq) - 4 and m["rpe"]["translation"]["count"] == 46
    t_mean, _ = devkit_rpe(as_dict(seq.gt_poses, range(len(seq))), as_dict(est[4:], range(4, 51)))
    assert m["rpe"]["translation"]["mean"] == pytest.approx(t_mean, rel=1e-9)


def test_afmap_poses_prints_rpe_mean_and_rmse_and_the_monocular_scale_error(tmp_path, capsys):
    seq = require_shared("data", "kitti_odometry", "sequences", "06")
    gt = KittiSequence(seq).gt_poses
    mono = gt.copy()
    mono[:, :3, 3] *= 0.5  # a monocular map's unit: half a metre
    path = tmp_path / "mono.txt"
    path.write_text("# metric: false\n" + kitti_io.format_poses(mono))
    rc = afmap(["poses", "--poses", f"file:{path}", "--sequence", str(seq), "--out",
                str(tmp_path / "out.txt"), "--devkit", "--quiet"])
    assert rc == 0
    text = capsys.readouterr().out
    assert "metric false (header line 1)" in text
    assert re.search(r"RPE \(1 frame\)  translation mean [\d.]+ m  rmse [\d.]+ m  rotation "
                     r"mean [\d.]+ deg  rmse [\d.]+ deg  \(acos of the trace", text)
    assert "ATE (sim3, scale 2.0000)" in text
    assert "scale error (no alignment)  path x0.5000 the ground truth's (-50.00 %)" in text


def test_help_states_the_default_of_file_sources(capsys):
    with pytest.raises(SystemExit):
        afmap(["poses", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "else metric (SE(3))" in text and "--devkit" in text and "--orthonormalize" in text


# ------------------------------------------------------------ malformed files
POSE = "1 0 0 0.5 0 1 0 0 0 0 1 2"


def _lines(*rows: str) -> str:
    return "".join(r + "\n" for r in rows)


@pytest.mark.parametrize("name, text, message", [
    ("semicolons", _lines("1;0;0;0;0;1;0;0;0;0;1;0"),
     r":1: trajectory line has 1 values; expected 12 \(KITTI"),
    ("comma then short", _lines(POSE.replace(" ", ","), "1,0,0,0,0,1,0,0,0,0,1"),
     r":2: pose line has 11 values; expected 12: the KITTI"),
    ("header then word", _lines("# metric: false", POSE, POSE.replace("0.5", "x")),
     r":3: pose line holds a value that is not a number"),
    ("bad metric header", _lines("# metric: maybe", POSE),
     r":1: header '# metric: maybe'; expected '# metric: true'"),
    ("scaled by 1.5", _lines(POSE, "1.5 0 0 0 0 1.5 0 0 0 0 1.5 0"),
     r":2: pose rotation is not a rotation: \|R\^T R - I\| = 1.25, det R = 3.3750; expected "
     r"both within 0.001"),
    ("skewed", _lines(POSE, POSE, "1 0.3 0 0 0 1 0 0 0 0 1 0"),
     r":3: pose rotation is not a rotation: \|R\^T R - I\| = 0.3"),
    ("reflection", _lines("# a comment", POSE, "1 0 0 0 0 1 0 0 0 0 -1 0"),
     r":3: pose rotation is a reflection \(det R = -1.0000\)"),
    ("indexed frame 2.5", _lines("0 " + POSE, "2.5 " + POSE),
     r":2: frame number '2.5' is not a whole number >= 0"),
    ("indexed backwards", _lines("3 " + POSE, "2 " + POSE),
     r":2: frame number 2 does not follow frame 3; expected increasing"),
    ("indexed then plain", _lines("3 " + POSE, POSE),
     r":2: pose line has 12 values; expected 13: the indexed KITTI"),
    ("tum then kitti", _lines("0.0 1 2 3 0 0 0 1", POSE),
     r":2: TUM line has 12 values; expected 8"),
])
def test_malformed_file_is_one_line_naming_the_line(tmp_path, name, text, message):
    path = tmp_path / "traj.txt"
    path.write_text(text)
    with pytest.raises(DataError) as info:
        try:
            sniff_format(path)  # the sniffer passes, or fails as the reader does
        except DataError as sniffed:
            with pytest.raises(DataError) as read:
                read_pose_file(path)
            assert str(read.value) == str(sniffed)
            raise
        pf = read_pose_file(path)
        read_kitti(path) if pf.format == "kitti" else None
        if "metric" in pf.header:
            get_pose_source(f"file:{path}").load(_FakeSeq(len(pf.poses)))
    msg = str(info.value)
    assert "\n" not in msg and msg.startswith(f"{path}:")
    assert re.search(message, msg), msg


class _FakeSeq:
    """What the file source asks of a sequence: a name, a length and frame times."""

    name = "fake"

    def __init__(self, n: int):
        self.times = 0.1 * np.arange(n)

    def __len__(self) -> int:
        return len(self.times)


def test_comma_separated_and_headed_kitti_files_read_like_plain_ones(tmp_path):
    gt = perturbed(np.tile(np.eye(4), (5, 1, 1)), seed=1)
    plain, commas = tmp_path / "plain.txt", tmp_path / "commas.txt"
    plain.write_text(kitti_io.format_poses(gt))
    commas.write_text("# source: some other system\n# metric: false\n"
                      + kitti_io.format_poses(gt).replace(" ", ", "))
    assert sniff_format(commas) == sniff_format(plain) == "kitti"
    a, b = read_kitti(plain), read_kitti(commas)
    assert np.array_equal(a.poses, b.poses)
    assert (a.metric, b.metric) == (True, False)  # the header declares it monocular
    assert b.source == "some other system"
    src = get_pose_source(f"file:{commas}")
    assert src.load(_FakeSeq(5)).metric is False
    assert get_pose_source(f"file:{commas}", metric=True).load(_FakeSeq(5)).metric is True
    tum = tmp_path / "t.tum"
    tum.write_text("# metric: false\n" + format_tum(0.1 * np.arange(5), gt).replace(" ", ","))
    assert sniff_format(tum) == "tum"
    assert get_pose_source(f"file:{tum}").load(_FakeSeq(5)).metric is False


def test_orthonormalize_projects_with_a_warning(tmp_path):
    path = tmp_path / "scaled.txt"
    path.write_text(_lines(POSE, "1.5 0 0 0 0 1.5 0 0 0 0 1.5 0", "1 0.01 0 0 0 1 0 0 0 0 1 0"))
    with pytest.warns(PoseFileWarning, match=r"scaled\.txt: 2 pose rotation\(s\) are not "
                                             r"rotations \(worst at line 2"):
        pf = read_pose_file(path, orthonormalize=True)
    R = pf.poses[:, :3, :3]
    assert np.abs(np.swapaxes(R, 1, 2) @ R - np.eye(3)).max() < 1e-12
    assert np.allclose(R[1], np.eye(3)) and np.allclose(np.linalg.det(R), 1.0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # KITTI's own ground truth needs no repair
        read_pose_file(require_shared("data", "trajectories", "kitti_gt", "04.txt"))
    refl = tmp_path / "refl.txt"
    refl.write_text(_lines(POSE, "1 0 0 0 0 1 0 0 0 0 -1 0"))
    with pytest.raises(DataError, match=r"refl\.txt:2: pose rotation is a reflection"):
        get_pose_source(f"file:{refl}", orthonormalize=True).load(_FakeSeq(2))


def test_indexed_frame_beyond_the_sequence(tmp_path):
    path = tmp_path / "idx.txt"
    write_indexed(path, np.tile(np.eye(4), (3, 1, 1)), np.array([0, 4, 9]))
    with pytest.raises(DataError, match=r"idx\.txt:3: pose of frame 9 but sequence fake has 5 "
                                        r"frames \(0\.\.4\)"):
        get_pose_source(f"file:{path}").load(_FakeSeq(5))
    traj = Trajectory(np.tile(np.eye(4), (5, 1, 1)), held=np.array([1, 0, 0, 1, 0], bool))
    assert traj.held.sum() == 2


def test_overflowing_rotation_is_refused_even_with_orthonormalize(tmp_path):
    path = tmp_path / "huge.txt"
    path.write_text(_lines(POSE, "1e300 0 0 0 0 1e300 0 0 0 0 1e300 0"))
    for fix in (False, True):
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # no numpy overflow warning either
            with pytest.raises(DataError, match=r"huge\.txt:2: pose rotation is not a rotation"):
                read_pose_file(path, orthonormalize=fix)
