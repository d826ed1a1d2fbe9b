"""KITTI evaluation splits and the depth-annotated layout, as the released AFNet code reads them.

The layout under one data root (the released `datasets/kitti.py`)::

    <root>/rawdata/<date>/calib_cam_to_cam.txt ...          calibration per day
    <root>/rawdata/<date>/<date>_drive_NNNN_sync/image_02/data/NNNNNNNNNN.png
    <root>/<mode>/<date>_drive_NNNN_sync/proj_depth/groundtruth/image_02/NNNNNNNNNN.png

`<mode>` is `train` or `val` (KITTI's depth-annotated release); the annotated PNGs are
16-bit, metres x 256, 0 = no depth, at the raw image's size.

Split files, one frame a line, in one of three formats (blank lines and `#` comments
skipped; one file holds one format):

- the released AFNet one, `2011_09_26 0002 val 69`: date, drive number, mode, frame;
- Monodepth's, `2011_09_26/2011_09_26_drive_0002_sync 0000000069 l`: drive folder, frame,
  `l` (camera 2) or `r` (camera 3);
- a plain list of raw image paths, `2011_09_26/2011_09_26_drive_0002_sync/image_02/data/
  0000000069.png`, absolute or relative to `<root>/rawdata` (or to `<root>`).

`resolve_split` checks every line against the data root before anything runs: a missing
day (or its calibration), drive, image or annotated depth map is a DataError naming the
split file, its line and the missing path.
"""
from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

from afmap_core import kitti_io
from afmap_core.errors import DataError
from afmap_core.kitti_raw import CAM_TO_CAM, KittiRawDrive, raw_frame_name

RAWDATA = "rawdata"
MODES = ("train", "val")
SPLIT_FORMATS = ("afnet", "monodepth", "paths")

_DATE = re.compile(r"\d{4}_\d{2}_\d{2}")
_DRIVE_NUM = re.compile(r"\d{4}")
_DRIVE_DIR = re.compile(r"(\d{4}_\d{2}_\d{2})_drive_(\d{4})_sync")
_IMAGE_PATH = re.compile(r"(?:.*/)?(\d{4}_\d{2}_\d{2})/(\1_drive_\d{4}_sync)/image_0([0-3])/data/"
                         r"(\d{10})\.png")
_EXPECTED = ("expected 'DATE DRIVE MODE FRAME' (AFNet: 2011_09_26 0002 val 69), "
             "'DATE/DRIVE_FOLDER FRAME l|r' (Monodepth) or a raw image path "
             "DATE/DATE_drive_NNNN_sync/image_02/data/NNNNNNNNNN.png")


@dataclass(frozen=True)
class SplitEntry:
    """One frame of a split: where it came from and which raw frame it names."""

    split: Path        # the split file
    line: int          # its line (1-based)
    date: str          # 2011_09_26
    drive: str         # 2011_09_26_drive_0002_sync
    frame: int         # the frame's number in the drive (its file name)
    camera: int        # 2 (image_02) or 3
    mode: str | None   # train / val (AFNet format); None: look in both
    image: Path | None = None  # a plain list's path as given (resolved by resolve_split)

    def error(self, message: str) -> DataError:
        return DataError(message, self.split, self.line)

    @property
    def key(self) -> tuple[str, int, int]:
        return self.drive, self.camera, self.frame


def read_split(path: str | Path) -> list[SplitEntry]:
    """The entries of a split file; DataError naming the file and line of anything that does
    not parse, of a line in another format than the first one, or of a frame listed twice."""
    path = Path(path)
    text = kitti_io.read_text(path, "split file")
    entries: list[SplitEntry] = []
    fmt = None
    seen: dict[tuple, int] = {}
    for lineno, raw in enumerate(text.splitlines(), start=1):
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        entry, kind = _parse_line(line, path, lineno)
        if fmt is None:
            fmt = kind
        elif kind != fmt:
            raise DataError(f"split line is in the {kind} format but the file's first line is in "
                            f"the {fmt} format; expected one format a file", path, lineno)
        if entry.key in seen:
            raise DataError(f"frame {raw_frame_name(entry.frame)} of {entry.drive} (camera "
                            f"{entry.camera}) is listed again (first on line {seen[entry.key]})",
                            path, lineno)
        seen[entry.key] = lineno
        entries.append(entry)
    if not entries:
        raise DataError(f"split file holds no frames; {_EXPECTED}", path)
    return entries


def _parse_line(line: str, path: Path, lineno: int) -> tuple[SplitEntry, str]:
    parts = line.split()
    shown = line[:100]
    if len(parts) == 4:  # AFNet: date drive mode frame
        date, num, mode, frame = parts
        if not (_DATE.fullmatch(date) and _DRIVE_NUM.fullmatch(num) and frame.isdigit()):
            raise DataError(f"split line does not parse: {shown!r}; {_EXPECTED}", path, lineno)
        if mode not in MODES:
            raise DataError(f"split line's mode is {mode!r}: {shown!r}; expected train or val "
                            "(the folder of its annotated depth)", path, lineno)
        return SplitEntry(path, lineno, date, f"{date}_drive_{num}_sync", int(frame), 2,
                          mode), "afnet"
    if len(parts) == 3 and parts[2] in ("l", "r"):  # Monodepth: date/drive frame side
        folder, frame, side = parts
        date, _, drive = folder.strip("/").partition("/")
        m = _DRIVE_DIR.fullmatch(drive)
        if not (_DATE.fullmatch(date) and m and m.group(1) == date and frame.isdigit()):
            raise DataError(f"split line does not parse: {shown!r}; {_EXPECTED}", path, lineno)
        return SplitEntry(path, lineno, date, drive, int(frame), 2 if side == "l" else 3,
                          None), "monodepth"
    if len(parts) == 1:  # a raw image path
        m = _IMAGE_PATH.fullmatch(parts[0].replace("\\", "/"))
        if not m:
            raise DataError(f"split line is not a KITTI raw image path: {shown!r}; {_EXPECTED}",
                            path, lineno)
        return SplitEntry(path, lineno, m.group(1), m.group(2), int(m.group(4)), int(m.group(3)),
                          None, Path(parts[0])), "paths"
    raise DataError(f"split line does not parse: {shown!r}; {_EXPECTED}", path, lineno)


def annotated_depth_path(root: str | Path, mode: str, drive: str, frame: int,
                         camera: int = 2) -> Path:
    """`<root>/<mode>/<drive>/proj_depth/groundtruth/image_0C/NNNNNNNNNN.png`."""
    return (Path(root) / mode / drive / "proj_depth" / "groundtruth" / f"image_0{camera}"
            / f"{raw_frame_name(frame)}.png")


def read_annotated_depth(path: str | Path, size: tuple[int, int] | None = None):
    """(H, W) float32 metres of an annotated depth PNG (0 = none); DataError when it is not a
    16-bit one-channel PNG or not `size` = (W, H)."""
    depth = kitti_io.read_depth_png(path)
    if size is not None and (depth.shape[1], depth.shape[0]) != tuple(size):
        raise DataError(f"annotated depth is {depth.shape[1]}x{depth.shape[0]} but its image is "
                        f"{size[0]}x{size[1]}; expected the raw image's size", path)
    return depth


@dataclass
class SplitFrame:
    """A split entry resolved against the data root: its drive index and ground truth."""

    entry: SplitEntry
    index: int                  # 0-based frame of the KittiRawDrive
    annotated: Path | None      # the annotated depth map (gt 'annotated')


@dataclass
class SplitDrive:
    """The frames of a split in one drive (one camera), in frame order."""

    drive: KittiRawDrive
    camera: int
    frames: list[SplitFrame]

    @property
    def name(self) -> str:
        return self.drive.name

    @property
    def label(self) -> str:
        """The drive's name, with the camera where it is not 2."""
        return self.name if self.camera == 2 else f"{self.name}_cam{self.camera}"


def resolve_split(entries: list[SplitEntry], data_root: str | Path,
                  ground_truth: str = "annotated") -> list[SplitDrive]:
    """The drives of `entries` under `data_root`, each opened once and checked, in the order
    they first appear; every line is checked here, so a missing day, calibration, drive,
    image or annotated depth map (ground_truth 'annotated') is one DataError naming the split
    line and the missing path, before anything runs. ground_truth 'lidar' checks the scans."""
    root = Path(data_root)
    if not root.is_dir():
        raise DataError("data root is missing; expected a folder with rawdata/<date>/... and "
                        "train/ or val/ (KITTI's depth-annotated release)", root)
    raw = root / RAWDATA
    drives: dict[tuple[str, int], SplitDrive] = {}
    opened: dict[Path, KittiRawDrive] = {}
    for e in entries:
        folder = _drive_folder(e, root, raw)
        if folder not in opened:
            day = folder.parent
            if not day.is_dir():
                raise e.error(f"day {e.date} is missing: {day} (expected the raw data of "
                              f"{e.date} with its calibration files)")
            if not (day / CAM_TO_CAM).is_file():
                raise e.error(f"calibration of day {e.date} is missing: {day / CAM_TO_CAM}")
            if not folder.is_dir():
                raise e.error(f"drive {e.drive} is missing: {folder}")
            try:
                opened[folder] = KittiRawDrive(folder)
            except DataError as exc:
                raise e.error(f"drive {e.drive} cannot be read: {exc}") from None
        drive = opened[folder]
        index = e.frame - drive.first_frame
        image = folder / f"image_0{e.camera}" / "data" / f"{raw_frame_name(e.frame)}.png"
        if not image.is_file() or not 0 <= index < len(drive):
            raise e.error(f"frame {raw_frame_name(e.frame)} of {e.drive} is missing: {image}")
        if e.camera not in drive.calib.P:
            raise e.error(f"camera {e.camera} has no 'P_rect_0{e.camera}:' line in "
                          f"{drive.calib.path}")
        annotated = None
        if ground_truth == "annotated":
            annotated = _annotated(e, root)
        elif ground_truth == "lidar":
            scan = drive.velodyne_dir / f"{raw_frame_name(e.frame)}.bin"
            if not drive.has_lidar or not scan.is_file():
                raise e.error(f"ground truth 'lidar': the scan of frame "
                              f"{raw_frame_name(e.frame)} of {e.drive} is missing: {scan}")
        else:
            raise ValueError(f"ground truth must be 'annotated' or 'lidar', got {ground_truth!r}")
        group = drives.setdefault((str(folder), e.camera), SplitDrive(drive, e.camera, []))
        group.frames.append(SplitFrame(e, index, annotated))
    for group in drives.values():
        group.frames.sort(key=lambda f: f.index)
    return list(drives.values())


def _drive_folder(e: SplitEntry, root: Path, raw: Path) -> Path:
    if e.image is None:
        return raw / e.date / e.drive
    image = e.image
    if not image.is_absolute():
        image = next((b / image for b in (raw, root) if (b / image).exists()), raw / image)
    return image.parents[2]


def _annotated(e: SplitEntry, root: Path) -> Path:
    modes = (e.mode,) if e.mode else MODES
    paths = [annotated_depth_path(root, m, e.drive, e.frame, e.camera) for m in modes]
    for p in paths:
        if p.is_file():
            return p
    raise e.error(f"annotated depth of frame {raw_frame_name(e.frame)} of {e.drive} is missing: "
                  + " or ".join(str(p) for p in paths) + " (use --gt lidar to score against the "
                  "projected LiDAR)")
