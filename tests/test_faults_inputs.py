"""Issue 41: inputs never destroyed, folders never mixed, one rule per reader, failures said.

Each test is one probe case of benchmarks/RESULTS_faults.md (the number is the issue's).
Commands run in-process (`pipeline.cli.main`), on a tiny synthetic sequence and a tiny
random-weight network, so each case takes seconds.
"""
from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import numpy as np
import pytest

from afmap_core.errors import DataError
from tests.conftest import require_shared

SPEC = "synth:11:8:160x48"


@pytest.fixture(scope="module")
def cache(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("cache")


@pytest.fixture(scope="module")
def seq(cache):
    from pipeline.data.sequence_spec import open_sequence

    return open_sequence(SPEC, cache_dir=cache, progress=False)


def copy_seq(seq, dst: Path) -> Path:
    shutil.copytree(seq.root, dst)
    return dst / "sequences" / "00"


def afmap(args: list[str], capsys) -> tuple[int, str, str]:
    from pipeline.cli import main

    rc = main([str(a) for a in args])
    out = capsys.readouterr()
    return rc, out.out, out.err


def error_line(err: str) -> str:
    lines = [ln for ln in err.strip().splitlines() if ln.strip() and "Warning" not in ln]
    assert "Traceback" not in err and len(lines) == 1, err
    return lines[-1]


# ---------------------------------------------------- 1. poses --out over the inputs
@pytest.mark.parametrize("target", ["poses/00.txt", "sequences/00/times.txt",
                                    "sequences/00/new.txt"])
def test_poses_out_never_writes_over_the_sequences_inputs(seq, tmp_path, capsys, target):
    path = copy_seq(seq, tmp_path / "kitti")
    victim = tmp_path / "kitti" / target
    before = victim.read_bytes() if victim.exists() else None
    rc, _, err = afmap(["poses", "--poses", "gt", "--sequence", path, "--out", victim,
                        "--quiet"], capsys)
    assert rc == 1
    assert "would write over the sequence's own input" in error_line(err)
    assert (victim.read_bytes() if victim.exists() else None) == before
    assert not (victim.parent / (victim.stem + ".status.txt")).exists()


def test_poses_out_is_not_the_trajectory_file_it_reads(seq, tmp_path, capsys):
    est = tmp_path / "est.txt"
    shutil.copy(seq.poses_path, est)
    before = est.read_bytes()
    rc, _, err = afmap(["poses", "--poses", f"file:{est}", "--sequence", seq.path,
                        "--out", est, "--quiet"], capsys)
    assert rc == 1 and "is the trajectory file being read" in error_line(err)
    assert est.read_bytes() == before


def test_poses_out_in_a_read_only_folder_names_the_output(seq, tmp_path, capsys):
    if os.geteuid() == 0:
        pytest.skip("root writes into read-only folders: the case needs an ordinary user")
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    rc, _, err = afmap(["poses", "--poses", "gt", "--sequence", seq.path,
                        "--out", ro / "p.txt", "--quiet"], capsys)
    assert rc == 1 and f"{ro / 'p.txt'}: cannot write here" in error_line(err)


def test_atomic_write_names_the_output_not_a_temporary(tmp_path, monkeypatch):
    import tempfile

    from afmap_core.atomic import write_text
    from afmap_core.errors import OutputError

    def denied(*a, **k):
        raise PermissionError(13, "Permission denied", str(tmp_path / ".p.txt.abc.txt"))

    monkeypatch.setattr(tempfile, "mkstemp", denied)
    with pytest.raises(OutputError, match=r"p\.txt: cannot write here \(Permission denied\)") as e:
        write_text(tmp_path / "p.txt", "x")
    assert ".abc" not in str(e.value)


# ---------------------------------------------------- 2. afmap depth into other folders
def _depth(seq_or_images, out, capsys, ckpt, *extra):
    args = ["depth", "--out", out, "--checkpoint", ckpt, "--quiet", *extra]
    if isinstance(seq_or_images, Path) and seq_or_images.name == "images":
        args += ["--images", seq_or_images]
    else:
        args += ["--sequence", seq_or_images, "--poses", "gt", "--camera", "2"]
    return afmap(args, capsys)


def test_depth_refuses_a_folder_that_holds_another_run(seq, cache, tmp_path, capsys,
                                                       tiny_checkpoint):
    from pipeline.data.sequence_spec import open_sequence

    other = open_sequence("synth:12:8:160x48", cache_dir=cache, progress=False)
    out = tmp_path / "out"
    rc, _, err = _depth(other.path, out, capsys, tiny_checkpoint)
    assert rc == 0, err
    before = {p: p.read_bytes() for p in out.rglob("*") if p.is_file()}
    rc, _, err = _depth(seq.path, out, capsys, tiny_checkpoint)
    assert rc == 1 and "holds another run" in error_line(err)
    assert {p: p.read_bytes() for p in out.rglob("*") if p.is_file()} == before
    # The same command again is the same export: it rewrites its own folder.
    rc, _, err = _depth(other.path, out, capsys, tiny_checkpoint)
    assert rc == 0, err


def test_depth_refuses_a_users_folder_and_a_mapping_run(seq, tmp_path, capsys, tiny_checkpoint):
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "poses.txt").write_text("my own poses\n")
    rc, _, err = _depth(seq.path, mine, capsys, tiny_checkpoint)
    assert rc == 1 and "holds files but no manifest.json" in error_line(err)
    assert (mine / "poses.txt").read_text() == "my own poses\n"
    assert sorted(p.name for p in mine.iterdir()) == ["poses.txt"]
    run = tmp_path / "run"
    rc, _, err = afmap(["run", "--sequence", seq.path, "--poses", "gt", "--out", run,
                        "--checkpoint", tiny_checkpoint, "--quiet", "--set",
                        "record.enabled=false"], capsys)
    assert rc == 0, err
    manifest = (run / "manifest.json").read_bytes()
    rc, _, err = _depth(seq.path, run, capsys, tiny_checkpoint)
    assert rc == 1 and "holds another run" in error_line(err)
    assert (run / "manifest.json").read_bytes() == manifest


def _images(seq, folder: Path, frames) -> Path:
    folder.mkdir(parents=True)
    for i in frames:
        shutil.copy(seq.image_path(i, 2), folder / f"{i:06d}.png")
    k = folder.parent / f"{folder.parent.name}_K.txt"
    np.savetxt(k, seq.calib.K(2))
    return folder


def test_depth_image_sets_do_not_mix_and_bad_images_are_found_first(seq, tmp_path, capsys,
                                                                   tiny_checkpoint):
    a = _images(seq, tmp_path / "a" / "images", [0, 1])
    b = _images(seq, tmp_path / "b" / "images", [2, 3])
    out = tmp_path / "out"
    rc, _, err = _depth(a, out, capsys, tiny_checkpoint, "--intrinsics", tmp_path / "a" / "a_K.txt")
    assert rc == 0, err
    rc, _, err = _depth(b, out, capsys, tiny_checkpoint, "--intrinsics", tmp_path / "b" / "b_K.txt")
    assert rc == 1 and "holds another run" in error_line(err)
    assert sorted(p.name for p in (out / "depth").iterdir()) == ["000000.png", "000001.png"]
    # A truncated image: found before the output folder exists.
    png = b / "000003.png"
    png.write_bytes(png.read_bytes()[:-100])
    fresh = tmp_path / "fresh"
    rc, _, err = _depth(b, fresh, capsys, tiny_checkpoint, "--intrinsics", tmp_path / "b" / "b_K.txt")
    assert rc == 1 and "000003.png: image is truncated" in error_line(err)
    assert not fresh.exists()


def test_depth_finds_a_truncated_or_wrong_size_sequence_image_before_writing(
        seq, tmp_path, capsys, tiny_checkpoint):
    import cv2

    path = copy_seq(seq, tmp_path / "kitti")
    img = path / "image_2" / "000005.png"
    img.write_bytes(img.read_bytes()[:-50])
    out = tmp_path / "out"
    rc, _, err = _depth(path, out, capsys, tiny_checkpoint)
    assert rc == 1 and "000005.png: image is truncated" in error_line(err)
    assert not out.exists()
    cv2.imwrite(str(img), np.zeros((40, 100, 3), np.uint8))
    rc, _, err = _depth(path, out, capsys, tiny_checkpoint)
    assert rc == 1 and "000005.png: image is 100x40" in error_line(err)
    assert not out.exists()


# ---------------------------------------------------- 3. one rule for rotations
def test_ground_truth_whose_rotations_are_not_rotations_is_refused_as_file_is(seq, tmp_path,
                                                                             capsys):
    path = copy_seq(seq, tmp_path / "kitti")
    gt = tmp_path / "kitti" / "poses" / "00.txt"
    rows = [np.array(line.split(), float) for line in gt.read_text().splitlines()]
    rows[3][[0, 1, 2, 4, 5, 6, 8, 9, 10]] *= 2.0
    gt.write_text("".join(" ".join(repr(float(v)) for v in r) + "\n" for r in rows))
    from afmap_core.kitti import KittiSequence

    with pytest.raises(DataError, match=r"00\.txt:4: pose rotation is not a rotation"):
        KittiSequence(path)
    rc, _, err = afmap(["run", "--sequence", path, "--poses", "gt", "--out", tmp_path / "run",
                        "--quiet"], capsys)
    assert rc == 1 and "00.txt:4: pose rotation is not a rotation" in error_line(err)
    assert "ground-truth file must hold rotations" in err
    from slam_adapters.trajectory import read_pose_file

    with pytest.raises(DataError, match=r"00\.txt:4: pose rotation is not a rotation"):
        read_pose_file(gt)


# ---------------------------------------------------- 6. a metric that cannot be computed
def test_a_trajectory_metric_that_cannot_be_computed_keeps_the_run(seq, tmp_path, capsys,
                                                                   tiny_checkpoint):
    still = tmp_path / "still.txt"
    still.write_text("# metric: false\n" + "1 0 0 0 0 1 0 0 0 0 1 0\n" * len(seq))
    run = tmp_path / "run"
    args = ["run", "--sequence", seq.path, "--poses", f"file:{still}", "--out", run,
            "--checkpoint", tiny_checkpoint, "--quiet", "--set", "record.enabled=false"]
    rc, out, err = afmap(args, capsys)
    assert rc == 0, err
    metrics = json.loads((run / "metrics.json").read_text())
    assert metrics["trajectory"] is None
    assert "does not move" in metrics["trajectory_unavailable"]
    assert metrics["depth"]["fuse"]["frames"] == len(seq)
    assert (run / "map.ply").stat().st_size > 0
    assert json.loads((run / "manifest.json").read_text())["complete"]
    rc, _, err = afmap(args, capsys)  # a rerun finds it complete
    assert rc == 0, err


# ---------------------------------------------------- 7. a table with a failed run
def test_table_exits_1_when_a_run_failed(seq, tmp_path, capsys, tiny_checkpoint):
    out = tmp_path / "table"
    rc, _, err = afmap(["table", "--sequences", seq.path, "--poses", "gt",
                        f"file:{tmp_path / 'missing.txt'}", "--out", out, "--checkpoint",
                        tiny_checkpoint, "--quiet"], capsys)
    assert rc == 1
    assert "1 of 2 runs failed" in err and "missing.txt" in err
    assert (out / "report.md").is_file()
    # Runs are named after the sequence and the source, not the path as typed.
    assert sorted(p.name for p in (out / "runs").iterdir())[0] == "00_gt"


def test_run_names_of_a_table():
    from pipeline.mapping.run_outputs import sequence_names

    names = sequence_names(["../shared/data/kitti_raw/2011_09_26/2011_09_26_drive_0000_sync",
                            "synth:4300:100", "a/sequences/06", "b/sequences/06/"])
    assert list(names.values()) == ["2011_09_26_drive_0000_sync", "synth_4300_100",
                                    "a_sequences_06", "b_sequences_06"]


# ---------------------------------------------------- 8. strict JSON
def test_metrics_json_is_strict_json_where_there_is_no_ground_truth(tmp_path):
    from afmap_core.atomic import write_json

    write_json(tmp_path / "m.json", {"abs_rel": float("nan"), "x": [float("inf"), 1.5],
                                     "n": np.float64("nan")})
    text = (tmp_path / "m.json").read_text()
    assert "NaN" not in text and "Infinity" not in text
    assert json.loads(text) == {"abs_rel": None, "x": [None, 1.5], "n": None}


def test_a_run_without_depth_ground_truth_says_why_its_metrics_are_null(tmp_path, capsys,
                                                                        tiny_checkpoint):
    seq06 = require_shared("data", "kitti_odometry", "sequences", "06")
    run = tmp_path / "run"
    rc, _, err = afmap(["run", "--sequence", seq06, "--poses", "gt", "--camera", "0", "--out", run,
                        "--checkpoint", tiny_checkpoint, "--quiet", "--set",
                        "record.enabled=false", "last_frame=5", "tsdf.weight_threshold=0"], capsys)
    assert rc == 0, err
    text = (run / "metrics.json").read_text()
    metrics = json.loads(text, parse_constant=lambda c: pytest.fail(f"bare {c} in metrics.json"))
    assert metrics["depth"]["fuse"]["abs_rel"] is None
    assert "no depth ground truth" in metrics["depth_unavailable"]


# ---------------------------------------------------- 9. synthetic specs that cannot fit
@pytest.mark.parametrize("spec, what", [("synth:1:2:4096x4096", "of memory"),
                                        ("synth:1:100000:310x94", "of disk")])
def test_huge_synthetic_specs_are_refused_up_front(spec, what, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    rc, out, err = afmap(["info", spec], capsys)
    assert rc == 1 and what in error_line(err) and "not generated yet" in out
    from afmap_core.errors import ConfigError
    from pipeline.data.sequence_spec import open_sequence

    with pytest.raises(ConfigError, match=what):
        open_sequence(spec, cache_dir=tmp_path / "c", progress=False)
    assert not any((tmp_path / "c").rglob("*.png"))


def test_info_describes_a_spec_without_generating_it(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    rc, out, err = afmap(["info", "synth:5:20:320x96"], capsys)
    assert rc == 0, err
    assert "not generated yet" in out and "camera 2   320x96" in out and "GB of memory" in out
    assert not (tmp_path / "cache").exists()


# ---------------------------------------------------- 10. a TUM error's numbers
def test_tum_errors_print_plain_numbers(tmp_path):
    from slam_adapters.trajectory import read_pose_file

    f = tmp_path / "t.txt"
    f.write_text("0.2 0 0 0 0 0 0 1\n0.1 0 0 0 0 0 0 1\n")
    with pytest.raises(DataError) as e:
        read_pose_file(f)
    assert "TUM timestamp 0.1 does not increase (previous 0.2)" in str(e.value)
    assert "np.float64" not in str(e.value)


# ---------------------------------------------------- 11. usability
def test_a_trajectory_file_is_scored_with_a_ground_truth_file_alone(seq, tmp_path, capsys):
    gt = tmp_path / "gt.txt"
    shutil.copy(seq.poses_path, gt)
    est = tmp_path / "est.txt"
    poses = np.loadtxt(gt).reshape(-1, 3, 4)
    poses[:, :, 3] += 0.1
    np.savetxt(est, poses.reshape(-1, 12))
    rc, out, err = afmap(["poses", "--poses", f"file:{est}", "--ground-truth", gt, "--out",
                          tmp_path / "scored.txt", "--quiet"], capsys)
    assert rc == 0, err
    m = json.loads((tmp_path / "scored.metrics.json").read_text())
    assert m["ate"]["rmse"] == pytest.approx(0.0, abs=1e-9)  # a constant offset: SE(3) removes it
    assert m["frames"] == len(seq)
    rc, _, err = afmap(["poses", "--poses", f"file:{est}", "--ground-truth", gt, "--out", gt,
                        "--quiet"], capsys)
    assert rc == 1 and "would write over" in error_line(err)
    rc, _, err = afmap(["poses", "--poses", "gt", "--ground-truth", gt, "--out",
                        tmp_path / "x.txt", "--quiet"], capsys)
    assert rc == 1 and "--ground-truth scores a trajectory file" in error_line(err)


def test_a_raw_drive_cut_from_any_frame_is_read(tmp_path):
    raw = require_shared("data", "kitti_raw", "2011_09_26", "2011_09_26_drive_0000_sync")
    from afmap_core.kitti_raw import KittiRawDrive

    date = tmp_path / "2011_09_26"
    drive = date / raw.name
    for name in ("calib_cam_to_cam.txt", "calib_velo_to_cam.txt", "calib_imu_to_velo.txt"):
        (date).mkdir(exist_ok=True)
        os.symlink(raw.parent / name, date / name)
    for sub, suffix in (("image_02/data", ".png"), ("velodyne_points/data", ".bin")):
        (drive / sub).mkdir(parents=True)
        for i in range(20, 30):
            os.symlink(raw / sub / f"{i:010d}{suffix}", drive / sub / f"{i:010d}{suffix}")
    cut = KittiRawDrive(drive)
    full = KittiRawDrive(raw)
    assert len(cut) == 10 and cut.file_name(0) == "0000000020"
    np.testing.assert_array_equal(cut.image(3, 2), full.image(23, 2))
    np.testing.assert_array_equal(cut.scan(9), full.scan(29))
    os.remove(drive / "velodyne_points/data/0000000020.bin")
    os.symlink(raw / "velodyne_points/data/0000000030.bin", drive / "velodyne_points/data/0000000030.bin")
    with pytest.raises(DataError, match="start at 0000000021"):
        KittiRawDrive(drive)


def test_demo_names_the_view_command_that_works_where_afmap_is_installed(tmp_path):
    from pipeline.cli.commands.demo import view_hint

    hint = view_hint(tmp_path / "my runs" / "run")
    assert ".venv" not in hint and "rerun" not in hint.split(":")[0]
    assert f"afmap view '{tmp_path / 'my runs' / 'run'}'" in hint
