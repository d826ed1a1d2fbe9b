"""`afmap eval`: KITTI splits and the depth-annotated layout, built from the real raw excerpt.

The fixture (tests/split_layout.py) lays out what a KITTI download looks like (rawdata/<date>/<drive> beside
train|val/<drive>/proj_depth/groundtruth/image_02) in a tmp dir: two drives on two days cut
from the excerpt (symlinked images and scans, the day's calibration files), annotated depth
PNGs made from the LiDAR by the project's projection (pipeline.evaluation.ground_truth) as
KITTI 16-bit PNGs, and a split over some of their frames in the released format.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from afmap_core import kitti_io
from afmap_core.errors import DataError
from afmap_core.kitti_splits import annotated_depth_path, read_split, resolve_split
from pipeline.cli import main
from tests.conftest import SHARED, require_shared
from tests.split_layout import DRIVE, DRIVES, RAW_DATE, SPLIT, drive_dir, write_layout

METRICS = ("abs_rel", "sq_rel", "rmse", "rmse_log", "log10", "a1", "a2", "a3")
GROUPS = ("afnet", "kitti", "kitti_median")

#: The excerpt has no OXTS and no timestamps, said once per drive; expected here.
pytestmark = pytest.mark.filterwarnings("ignore::afmap_core.kitti_raw.MissingDataWarning")


@pytest.fixture(scope="module")
def layout(tmp_path_factory) -> Path:
    """The data root: rawdata/ with two cut drives, train|val/ with annotated depth."""
    return write_layout(tmp_path_factory.mktemp("kitti"))


def _eval(layout: Path, out: Path, ckpt: Path, *extra: str, split: Path | None = None) -> int:
    return main(["eval", "--split", str(split or layout / "split.txt"), "--data-root",
                 str(layout), "--checkpoint", str(ckpt), "--out", str(out), "--quiet", *extra])


@pytest.fixture(scope="module")
def lidar_eval(layout, tiny_checkpoint, tmp_path_factory) -> Path:
    """One evaluation against the LiDAR, kiss-icp poses on each drive."""
    out = tmp_path_factory.mktemp("eval") / "lidar"
    assert _eval(layout, out, tiny_checkpoint, "--gt", "lidar", "--poses", "kiss-icp",
                 "--save-depth") == 0
    return out


@pytest.fixture(scope="module")
def depth_runs(layout, lidar_eval, tiny_checkpoint, tmp_path_factory) -> dict[str, Path]:
    """`afmap depth` on each whole drive with the poses the evaluation used (file:)."""
    runs = {}
    for date, num, _, _ in DRIVES:
        drive = drive_dir(layout, date, num)
        out = tmp_path_factory.mktemp("depth") / num
        poses = lidar_eval / "poses" / f"{drive.name}.txt"
        assert main(["depth", "--sequence", str(drive), "--poses", f"file:{poses}",
                     "--camera", "2", "--checkpoint", str(tiny_checkpoint), "--out", str(out),
                     "--quiet"]) == 0
        runs[drive.name] = out
    return runs


def _means(rows: list[dict], group: str) -> dict[str, float]:
    scored = [r[group] for r in rows if r[group] is not None]
    return {m: float(np.mean([s[m] for s in scored])) for m in METRICS}


def _split_rows(depth_runs: dict[str, Path]) -> dict[str, list[dict]]:
    """afmap depth's per-frame rows of the split's frames, per drive."""
    out = {}
    for date, num, _, _ in DRIVES:
        name = f"{date}_drive_{num}_sync"
        rows = json.loads((depth_runs[name] / "metrics.json").read_text())["per_frame"]
        want = {f"{f:010d}" for f in SPLIT[num]}
        out[name] = [r for r in rows if r["name"] in want]
        assert len(out[name]) == len(SPLIT[num])
    return out


# ---------------------------------------------------------------------- split files
def test_released_split_files_parse():
    splits = require_shared("reference", "afnet_splits")
    counts = {n: len(read_split(splits / f"kitti_eigen_{n}.txt")) for n in ("train", "val", "test")}
    # The README's counts are `wc -l` (the last line has no newline): 22,285, 873 and 652
    # frames, the last the Eigen test split of KITTI's annotated depth.
    assert counts == {"train": 22285, "val": 873, "test": 652}
    first = read_split(splits / "kitti_eigen_test.txt")[0]
    assert (first.date, first.drive, first.mode, first.frame, first.camera, first.line) == \
        ("2011_09_26", "2011_09_26_drive_0002_sync", "val", 69, 2, 1)


def test_split_formats_and_bad_lines(tmp_path):
    p = tmp_path / "s.txt"
    p.write_text("# monodepth\n2011_09_26/2011_09_26_drive_0002_sync 0000000069 r\n")
    (e,) = read_split(p)
    assert (e.drive, e.frame, e.camera, e.mode, e.line) == ("2011_09_26_drive_0002_sync", 69, 3,
                                                           None, 2)
    p.write_text("/x/2011_09_26/2011_09_26_drive_0002_sync/image_02/data/0000000069.png\n")
    (e,) = read_split(p)
    assert (e.date, e.frame, e.camera) == ("2011_09_26", 69, 2)
    for text, said in (("2011_09_26 0002 test 69\n", "mode is 'test'"),
                       ("2011_09_26 2 val 69\n", "does not parse"),
                       ("2011_09_26 0002 val 69\n2011_09_26 0002 val 69\n", "first on line 1"),
                       ("2011_09_26 0002 val 69\nfoo.png\n", "not a KITTI raw image path"),
                       ("\n", "holds no frames")):
        p.write_text(text)
        with pytest.raises(DataError, match=said) as exc:
            read_split(p)
        assert str(p) in str(exc.value)


def test_split_resolves_drives_of_two_days_and_plain_paths(layout, tmp_path):
    drives = resolve_split(read_split(layout / "split.txt"), layout, "annotated")
    assert [d.name for d in drives] == ["2011_09_26_drive_0000_sync", "2011_09_29_drive_0001_sync"]
    assert [f.entry.frame for f in drives[0].frames] == sorted(SPLIT["0000"])
    assert [f.index for f in drives[1].frames] == [f - 30 for f in sorted(SPLIT["0001"])]
    assert drives[1].drive.calib.path.parent.name == "2011_09_29"  # the day's own calibration
    assert drives[1].frames[0].annotated.parts[-6] == "val"
    paths = tmp_path / "paths.txt"  # a plain list, relative to rawdata/
    paths.write_text("2011_09_29/2011_09_29_drive_0001_sync/image_02/data/0000000031.png\n")
    (d,) = resolve_split(read_split(paths), layout, "annotated")
    assert d.frames[0].index == 1 and d.frames[0].annotated.parts[-6] == "val"


# ---------------------------------------------------------------------- afmap eval
@pytest.mark.parametrize("line, missing", [
    ("2011_09_26 0007 train 4", "drive 2011_09_26_drive_0007_sync is missing"),
    ("2011_09_26 0000 train 12", "frame 0000000012 of 2011_09_26_drive_0000_sync is missing"),
    ("2011_10_03 0000 train 4", "day 2011_10_03 is missing"),
    ("2011_09_29 0001 val 33", "annotated depth of frame 0000000033"),
])
def test_a_split_line_naming_what_is_missing_is_one_line_before_any_work(
        layout, tiny_checkpoint, tmp_path, capsys, line, missing):
    lines = (layout / "split.txt").read_text().splitlines()
    lines.insert(2, line)
    split = tmp_path / "bad.txt"
    split.write_text("\n".join(lines) + "\n")
    out = tmp_path / "out"
    assert _eval(layout, out, tiny_checkpoint, "--poses", "kiss-icp", split=split) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"afmap eval: error: {split}:3: ")
    assert missing in err[0] and str(layout) in err[0]  # the missing file, by its path
    assert not out.exists()  # nothing written, not even the output folder


def test_eval_without_ground_truth_poses_is_refused_before_any_work(layout, tiny_checkpoint,
                                                                     tmp_path, capsys):
    out = tmp_path / "out"
    assert _eval(layout, out, tiny_checkpoint, "--poses", "gt") == 1
    err = capsys.readouterr().err
    assert "pose source 'gt' needs ground truth" in err and "oxts" in err
    assert not out.exists()


@pytest.mark.slow  # kiss-icp on two drives, afmap depth on each: a minute
def test_eval_reproduces_afmap_depth_per_drive_and_overall(lidar_eval, depth_runs):
    m = json.loads((lidar_eval / "metrics.json").read_text())
    rows = _split_rows(depth_runs)
    assert list(m["drives"]) == list(rows) and m["frames"] == 8
    for name, drive_rows in rows.items():
        for group in GROUPS:
            want = _means(drive_rows, group)
            got = m["drives"][name][group]
            assert got["frames"] == len(drive_rows)
            for k in METRICS:
                assert got[k] == pytest.approx(want[k], abs=1e-6), (name, group, k)
    every = [r for rs in rows.values() for r in rs]
    for group in GROUPS:
        want = _means(every, group)
        for k in METRICS:
            assert m["overall"][group][k] == pytest.approx(want[k], abs=1e-6), (group, k)
    # The depth itself: the PNGs are the ones afmap depth wrote for those frames.
    for name, run in depth_runs.items():
        for r in rows[name]:
            a = kitti_io.read_depth_png(lidar_eval / "depth" / name / f"{r['name']}.png")
            assert np.array_equal(a, kitti_io.read_depth_png(run / "depth" / f"{r['name']}.png"))
    assert m["protocols"]["afnet"]["crop"] == "afnet" and m["protocols"]["kitti"]["crop"] == "garg"
    csv = (lidar_eval / "metrics.csv").read_text().splitlines()
    assert [c.split(",")[0] for c in csv[1:]] == [*rows, "overall"]
    report = (lidar_eval / "report.md").read_text()
    assert "paper (AFNet)" in report and "standard KITTI" in report and "**overall**" in report


@pytest.mark.slow  # kiss-icp on two drives, afmap depth on each: a minute
def test_eval_on_annotated_depth_scores_the_annotated_pngs(layout, lidar_eval, depth_runs,
                                                           tiny_checkpoint, tmp_path):
    from pipeline.evaluation.depth_metrics import AFNET_PROTOCOL, KITTI_PROTOCOL, depth_metrics

    out = tmp_path / "annotated"
    # The poses the first evaluation stored, as file:DIR (one file per drive).
    assert _eval(layout, out, tiny_checkpoint, "--poses", f"file:{lidar_eval / 'poses'}") == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["ground_truth"] == "annotated"
    every = {"afnet": [], "kitti": []}
    for date, num, mode, _ in DRIVES:
        name = f"{date}_drive_{num}_sync"
        per = {"afnet": [], "kitti": []}
        for f in SPLIT[num]:
            pred = kitti_io.read_depth_png(depth_runs[name] / "depth" / f"{f:010d}.png")
            gt = kitti_io.read_depth_png(annotated_depth_path(layout, mode, name, f))
            per["afnet"].append(depth_metrics(pred, gt, AFNET_PROTOCOL))
            per["kitti"].append(depth_metrics(pred, gt, KITTI_PROTOCOL))
        for group, scored in per.items():
            every[group] += scored
            for k in METRICS:
                assert m["drives"][name][group][k] == pytest.approx(
                    np.mean([s[k] for s in scored]), abs=1e-6)
    for group, scored in every.items():
        for k in METRICS:
            assert m["overall"][group][k] == pytest.approx(np.mean([s[k] for s in scored]),
                                                           abs=1e-6)


@pytest.mark.slow  # kiss-icp on two drives, afmap depth on each: a minute
def test_a_rerun_resumes(layout, lidar_eval, tiny_checkpoint, capsys):
    before = json.loads((lidar_eval / "metrics.json").read_text())
    capsys.readouterr()
    assert _eval(layout, lidar_eval, tiny_checkpoint, "--gt", "lidar", "--poses", "kiss-icp",
                 "--save-depth") == 0
    assert "(8 resumed)" in capsys.readouterr().out
    manifest = json.loads((lidar_eval / "manifest.json").read_text())
    assert manifest["resumed_frames"] == 8 and manifest["timings_s"]["network"] == 0.0
    assert manifest["timings_s"]["poses"] == 0.0  # the stored poses, not kiss-icp again
    assert json.loads((lidar_eval / "metrics.json").read_text())["overall"] == before["overall"]
    # A frame lost (as if killed before it was written) is done again, and only it.
    (lidar_eval / "frames" / "2011_09_29_drive_0001_sync" / "0000000040.json").unlink()
    assert _eval(layout, lidar_eval, tiny_checkpoint, "--gt", "lidar", "--poses", "kiss-icp",
                 "--save-depth") == 0
    assert "(7 resumed)" in capsys.readouterr().out
    after = json.loads((lidar_eval / "metrics.json").read_text())
    for group in GROUPS:
        for k in METRICS:
            assert after["overall"][group][k] == pytest.approx(before["overall"][group][k],
                                                               abs=1e-12)
    # Another evaluation in the same folder is refused, nothing touched.
    assert _eval(layout, lidar_eval, tiny_checkpoint, "--gt", "annotated", "--poses",
                 "kiss-icp") == 1
    assert "holds another run" in capsys.readouterr().err


def test_shared_data_is_where_the_tests_look():
    """The other tests skip, naming the path, when ../shared is absent."""
    if not SHARED.exists():
        pytest.skip(f"needs {SHARED} (the project's ../shared data), which is absent")
    assert (SHARED.joinpath(*RAW_DATE) / DRIVE).is_dir()


def test_fit_crop_feeds_the_bottom_centre_box_and_scores_it(layout, lidar_eval, tiny_checkpoint,
                                                            tmp_path):
    """--fit crop (the released evaluation's 352x1216 of a 375x1242 frame, here 256x128 for
    the tiny model): the network sees the image's bottom-centre box, its K shifted, unscaled;
    the depth covers that box, 0 elsewhere, and is what an estimator over images cut by hand
    gives; the split scores only that box."""
    import torch

    from afmap_core import kitti_io
    from afmap_core.geometry import bottom_centre_crop_box, crop_image
    from afmap_core.kitti_raw import KittiRawDrive
    from afnet.checkpoint import load_depth_model
    from afnet.sequence import SequenceDepthEstimator
    from configs.run import DepthStageConfig

    out = tmp_path / "crop"
    poses = lidar_eval / "poses"
    assert _eval(layout, out, tiny_checkpoint, "--gt", "lidar", "--poses", f"file:{poses}",
                 "--size", "256x128", "--fit", "crop", "--save-depth") == 0
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["identity"]["fit"] == "crop" and manifest["fit"] == "crop"
    drive = KittiRawDrive(drive_dir(layout, "2011_09_26", "0000"))
    W, H = drive.image_size(2)
    left, top, w, h = bottom_centre_crop_box(W, H, 256, 128)
    assert (w, h) == (256, 128) and top == H - 128
    png = kitti_io.read_depth_png(out / "depth" / drive.name / "0000000004.png")
    inside = np.zeros(png.shape, bool)
    inside[top:top + h, left:left + w] = True
    assert (png[~inside] == 0).all() and (png[inside] > 0).mean() > 0.99
    # By hand: the images cut to the box, K shifted, through the estimator's resize path
    # (a resize to the image's own size changes nothing).
    model = load_depth_model(DepthStageConfig(checkpoint=str(tiny_checkpoint)), torch.device("cpu"))
    T = kitti_io.read_poses(poses / f"{drive.name}.txt")
    K_crop = crop_image(drive.image(0, 2), drive.calib.K(2), left, top, w, h)[1]
    est = SequenceDepthEstimator(
        model, len(drive), lambda i: crop_image(drive.image(i, 2), drive.calib.K(2), left, top, w, h)[0],
        K_crop, lambda i: np.linalg.inv(drive.calib.T_w_cam(T[i], 2)), size=(w, h))
    by_hand = kitti_io.as_stored_depth(est.estimate(4 - drive.first_frame).depth("fuse"))
    np.testing.assert_allclose(png[inside].reshape(h, w), by_hand, atol=1 / 256 + 1e-6)
    m = json.loads((out / "metrics.json").read_text())
    assert m["frames"] == 8 and m["overall"]["afnet"]["abs_rel"] > 0


def test_batched_windows_give_the_same_table(layout, lidar_eval, tiny_checkpoint, tmp_path):
    """--batch 3: three windows a network call (the split's 5 and 3 frames of its two drives,
    in split order: calls of 3, 2 and 3), the same depth to float rounding, so the same PNGs
    to their 1/256 m step and the same table."""
    from afmap_core import kitti_io

    out = tmp_path / "batched"
    poses = lidar_eval / "poses"
    assert _eval(layout, out, tiny_checkpoint, "--gt", "lidar", "--poses", f"file:{poses}",
                 "--save-depth", "--batch", "3") == 0
    assert json.loads((out / "manifest.json").read_text())["batch"] == 3
    pngs = sorted((lidar_eval / "depth").rglob("*.png"))
    assert len(pngs) == 8
    for png in pngs:
        a = kitti_io.read_depth_png(png)
        b = kitti_io.read_depth_png(out / png.relative_to(lidar_eval))
        assert np.abs(a - b).max() <= 1 / 256 + 1e-6, png.name
    before, after = (json.loads((d / "metrics.json").read_text())["overall"]
                     for d in (lidar_eval, out))
    for group in GROUPS:
        for k in METRICS:
            assert after[group][k] == pytest.approx(before[group][k], rel=1e-4, abs=1e-6)
