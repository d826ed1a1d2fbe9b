"""A data root in KITTI's layouts, written from the real raw excerpt in ../shared.

`write_layout(root)` lays out what a KITTI download looks like (rawdata/<date>/<drive>
beside train|val/<drive>/proj_depth/groundtruth/image_02): two drives on two days cut from
the excerpt (symlinked images and scans, the day's calibration files), annotated depth PNGs
of the split's frames made from the LiDAR by the project's projection
(pipeline.evaluation.ground_truth) as KITTI 16-bit PNGs, and `split.txt` over them in the
released format. tests/test_eval_split.py and tests/test_train_split.py read it.
"""
from __future__ import annotations

import os
from pathlib import Path

from afmap_core import kitti_io
from afmap_core.kitti_splits import annotated_depth_path
from tests.conftest import require_shared

RAW_DATE = ("data", "kitti_raw", "2011_09_26")
DRIVE = "2011_09_26_drive_0000_sync"
#: (date, drive number, mode, the excerpt's frames it holds): two days, two drives.
DRIVES = (("2011_09_26", "0000", "train", range(0, 12)),
          ("2011_09_29", "0001", "val", range(30, 42)))
#: The split's frames per drive (ends included: their windows take sources on one side).
SPLIT = {"0000": (4, 0, 9, 5, 11), "0001": (35, 31, 40)}


def drive_dir(root: Path, date: str, num: str) -> Path:
    return root / "rawdata" / date / f"{date}_drive_{num}_sync"


def write_layout(root: Path) -> Path:
    """The data root `root`: rawdata/ with two cut drives, train|val/ with annotated depth,
    split.txt (the drives interleaved). Skips the test when ../shared is absent."""
    src_day = require_shared(*RAW_DATE)
    src = src_day / DRIVE
    from afmap_core.kitti_raw import KittiRawDrive
    from pipeline.evaluation.ground_truth import ground_truth_depth

    for date, num, mode, frames in DRIVES:
        day = root / "rawdata" / date
        day.mkdir(parents=True, exist_ok=True)
        for calib in src_day.glob("calib_*.txt"):
            (day / calib.name).write_text(calib.read_text())  # calibration per day
        drive = drive_dir(root, date, num)
        for sub, ext in (("image_02/data", "png"), ("velodyne_points/data", "bin")):
            (drive / sub).mkdir(parents=True)
            for i in frames:
                os.symlink(src / sub / f"{i:010d}.{ext}", drive / sub / f"{i:010d}.{ext}")
        seq = KittiRawDrive(drive)
        K, size = seq.calib.K(2), seq.image_size(2)
        for frame in SPLIT[num]:
            index = frame - seq.first_frame
            gt = ground_truth_depth(seq, "lidar", index, 2, K, size)
            kitti_io.write_depth_png(annotated_depth_path(root, mode, drive.name, frame), gt)
    lines = [f"{date} {num} {mode} {f}" for date, num, mode, _ in DRIVES for f in SPLIT[num]]
    lines.insert(3, lines.pop())  # the drives interleaved: a split is in any order
    (root / "split.txt").write_text("\n".join(lines) + "\n")
    return root
