"""The KITTI raw reader: a drive folder as distributed, read like an odometry sequence.

Layout (the official raw-data one)::

    <root>/<date>/calib_cam_to_cam.txt     P_rect_00..03, R_rect_00 (and K, D, S of each camera)
    <root>/<date>/calib_velo_to_cam.txt    R, T: velodyne -> unrectified cam0
    <root>/<date>/calib_imu_to_velo.txt    R, T: IMU (OXTS) -> velodyne
    <root>/<date>/<date>_drive_NNNN_sync/
        image_00..03/data/NNNNNNNNNN.png   10-digit frame names (00/01 grey, 02/03 colour)
        image_00..03/timestamps.txt        'YYYY-MM-DD HH:MM:SS.nnnnnnnnn' per frame
        velodyne_points/data/NNNNNNNNNN.bin   N x 4 float32 (x, y, z, reflectance)
        velodyne_points/timestamps.txt
        oxts/data/NNNNNNNNNN.txt           one line of 30 values (lat, lon, alt, roll, ...)

`KittiRawDrive` offers what `afmap_core.kitti.KittiSequence` offers, in the same
frames (../shared/DESIGN.md): `calib.P[i] = P_rect_0i`, so every pose is of the
*rectified* cam0, and `calib.T_cam0_velo = R_rect_00 @ [R | T]velo->cam`.

Ground truth comes from OXTS by the conversion of the KITTI devkit (and pykitti):
a Mercator projection with its scale from the first frame's latitude, earth
radius 6378137 m, `R = Rz(yaw) Ry(pitch) Rx(roll)`, giving `T_w_imu`; then
`T_w_cam0 = T_w_imu @ inv(T_cam0_imu)` with
`T_cam0_imu = R_rect_00 @ T_cam_velo @ T_velo_imu`, re-based so that cam0 of
frame 0 is the world.

What a drive lacks (timestamps, cameras, LiDAR, OXTS, the LiDAR or IMU
calibration) is said once per drive as a `MissingDataWarning`, listed in
`missing`, and the stage that needs it fails with a DataError naming it.
Missing timestamps mean 10 Hz (KITTI raw's rate).
"""
from __future__ import annotations

import calendar
import re
import warnings
from datetime import datetime
from functools import cached_property
from pathlib import Path

import numpy as np

from afmap_core import kitti_io
from afmap_core.calib_text import matrix, parse_calib_text
from afmap_core.calibration import CAMERAS, Calibration
from afmap_core.errors import DataError
from afmap_core.kitti import COLOUR_CAMERAS, FrameAccess

EARTH_RADIUS_M = 6378137.0
RAW_RATE_HZ = 10.0
OXTS_VALUES = 30
OXTS_FIELDS = ("lat lon alt roll pitch yaw vn ve vf vl vu ax ay az af al au wx wy wz wf wl wu "
               "pos_accuracy vel_accuracy navstat numsats posmode velmode orimode").split()
CAM_TO_CAM = "calib_cam_to_cam.txt"
VELO_TO_CAM = "calib_velo_to_cam.txt"
IMU_TO_VELO = "calib_imu_to_velo.txt"
VELODYNE = "velodyne_points"

_DRIVE_NAME = re.compile(r".*_drive_\d+_sync$")
_warned: set[Path] = set()


class MissingDataWarning(UserWarning):
    """Something a KITTI raw drive usually has is absent; stages that need it will fail."""


def raw_frame_name(index: int) -> str:
    return f"{index:010d}"


def is_raw_drive(path: str | Path) -> bool:
    """A `*_drive_*_sync` folder, or any folder holding `image_0X/data` or `velodyne_points/data`.

    A missing path named like a drive counts too, so that opening it says a drive is missing.
    """
    path = Path(path)
    if _DRIVE_NAME.match(path.name):
        return not path.exists() or path.is_dir()
    if not path.is_dir():
        return False
    return any((path / f"image_0{c}" / "data").is_dir() for c in CAMERAS) or \
        (path / VELODYNE / "data").is_dir()


# --------------------------------------------------------------------- calibration files
def read_raw_calib_file(path: str | Path) -> dict[str, tuple[np.ndarray, int]]:
    """`KEY: numbers` lines of a raw calib file -> {key: (float64 values, line number)}.

    Non-numeric lines (`calib_time: 09-Jan-2012 13:57:47`) are kept out; a missing file
    is a DataError naming it.
    """
    path = Path(path)
    if not path.is_file():
        raise DataError("calibration file is missing; expected it in the drive's date folder "
                        "(KITTI raw ships calib_cam_to_cam.txt, calib_velo_to_cam.txt and "
                        "calib_imu_to_velo.txt beside the <date>_drive_NNNN_sync folders)", path)
    return parse_calib_text(path.read_text(), path, skip_text=True).entries


def _rigid(entries: dict, path: Path) -> np.ndarray:
    """(4, 4) from the `R:` (9) and `T:` (3) lines of calib_velo_to_cam / calib_imu_to_velo."""
    T = np.eye(4)
    T[:3, :3] = matrix(entries, "R", (3, 3), path)
    T[:3, 3] = matrix(entries, "T", (3, 1), path)[:, 0]
    return T


def read_cam_to_cam(path: str | Path) -> tuple[dict[int, np.ndarray], np.ndarray]:
    """({cam: P_rect_0cam (3, 4)}, R_rect_00 (3, 3)) from calib_cam_to_cam.txt."""
    path = Path(path)
    entries = read_raw_calib_file(path)
    R_rect = matrix(entries, "R_rect_00", (3, 3), path)
    P = {c: matrix(entries, f"P_rect_0{c}", (3, 4), path) for c in CAMERAS
         if f"P_rect_0{c}" in entries}
    if not P:
        raise DataError("calibration file has no 'P_rect_0X:' line; expected P_rect_00..03 "
                        "(12 numbers each)", path)
    for cam, M in P.items():
        if abs(np.linalg.det(M[:, :3])) < 1e-12:
            raise DataError(f"P_rect_0{cam} has a singular 3x3 part; expected K @ [I | t]", path,
                            entries[f"P_rect_0{cam}"][1])
    return P, R_rect


def read_rigid_calib(path: str | Path) -> np.ndarray:
    """(4, 4) `T_to_from` of calib_velo_to_cam.txt / calib_imu_to_velo.txt (R and T lines)."""
    path = Path(path)
    return _rigid(read_raw_calib_file(path), path)


# --------------------------------------------------------------------- timestamps, OXTS
def parse_raw_timestamp(text: str) -> int:
    """'YYYY-MM-DD HH:MM:SS.nnnnnnnnn' -> integer nanoseconds since the Unix epoch (UTC)."""
    text = text.strip()
    head, _, frac = text.partition(".")
    dt = datetime.strptime(head, "%Y-%m-%d %H:%M:%S")
    if frac and not frac.isdigit():
        raise ValueError(text)
    return calendar.timegm(dt.timetuple()) * 10**9 + int((frac + "000000000")[:9])


def read_raw_timestamps(path: str | Path) -> np.ndarray:
    """(N,) float64 seconds since the first line of a KITTI raw timestamps.txt."""
    path = Path(path)
    stamps, lines = [], []
    for lineno, line in enumerate(path.read_text().splitlines(), start=1):
        if not line.strip():
            continue
        lines.append(lineno)
        try:
            stamps.append(parse_raw_timestamp(line))
        except ValueError:
            raise DataError(f"timestamp does not parse: {line.strip()[:80]!r}; expected "
                            "'YYYY-MM-DD HH:MM:SS.nnnnnnnnn'", path, lineno) from None
    if not stamps:
        raise DataError("timestamps file is empty; expected one timestamp per frame", path)
    ns = np.asarray(stamps, dtype=np.int64)
    bad = np.flatnonzero(np.diff(ns) <= 0)
    if bad.size:
        raise DataError("timestamp is not later than the previous one; expected strictly "
                        "increasing times, one per frame", path, lines[bad[0] + 1])
    return (ns - ns[0]).astype(np.float64) / 1e9


def read_oxts_file(path: str | Path) -> np.ndarray:
    """(30,) float64 values of one OXTS file (one line: lat, lon, alt, roll, pitch, yaw, ...)."""
    path = Path(path)
    text = kitti_io.read_text(path, "OXTS file")
    lines = [(n, s) for n, s in enumerate(text.splitlines(), start=1) if s.strip()]
    if not lines:
        raise DataError(f"OXTS file is empty; expected one line of {OXTS_VALUES} numbers "
                        "(lat lon alt roll pitch yaw ...)", path)
    lineno, line = lines[0]
    if len(lines) > 1:
        raise DataError(f"OXTS file has {len(lines)} lines; expected one line per frame file",
                        path, lines[1][0])
    parts = line.split()
    if len(parts) != OXTS_VALUES:
        raise DataError(f"OXTS line has {len(parts)} values; expected {OXTS_VALUES} numbers "
                        f"({' '.join(OXTS_FIELDS)})", path, lineno)
    try:
        values = np.array([float(v) for v in parts], dtype=np.float64)
    except ValueError:
        raise DataError(f"OXTS line holds a value that is not a number: {line.strip()[:80]!r}",
                        path, lineno) from None
    if not np.all(np.isfinite(values[:6])):
        raise DataError("OXTS line holds NaN or infinite values in lat lon alt roll pitch yaw",
                        path, lineno)
    if abs(values[0]) >= 90.0:
        raise DataError(f"OXTS latitude {values[0]} is not within (-90, 90) degrees", path, lineno)
    return values


def _rot(axis: int, angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    i, j = [(1, 2), (0, 2), (0, 1)][axis]
    R = np.eye(3)
    R[i, i], R[j, j] = c, c
    # Right-handed rotation about `axis`; for y the sign pattern is flipped.
    R[i, j], R[j, i] = (s, -s) if axis == 1 else (-s, s)
    return R


def oxts_rotation(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """(3, 3) `R = Rz(yaw) @ Ry(pitch) @ Rx(roll)` of the IMU in the world (KITTI devkit)."""
    return _rot(2, yaw) @ _rot(1, pitch) @ _rot(0, roll)


def oxts_to_poses(oxts: np.ndarray) -> np.ndarray:
    """(N, 4, 4) float64 `T_w_imu` from (N, >=6) OXTS values; the world is Mercator
    metres (x east, y north, z up) shifted so that frame 0's IMU sits at the origin.

    Scale from frame 0's latitude, earth radius 6378137 m, as the KITTI devkit does.
    """
    oxts = np.asarray(oxts, dtype=np.float64)
    scale = np.cos(np.deg2rad(oxts[0, 0]))
    lat, lon, alt = oxts[:, 0], oxts[:, 1], oxts[:, 2]
    t = np.stack([scale * EARTH_RADIUS_M * np.deg2rad(lon),
                  scale * EARTH_RADIUS_M * np.log(np.tan(np.deg2rad(90.0 + lat) / 2.0)),
                  alt], axis=1)
    poses = np.tile(np.eye(4), (len(oxts), 1, 1))
    for k, (roll, pitch, yaw) in enumerate(oxts[:, 3:6]):
        poses[k, :3, :3] = oxts_rotation(roll, pitch, yaw)
    poses[:, :3, 3] = t - t[0]
    return poses


def oxts_to_cam0_poses(oxts: np.ndarray, T_cam0_imu: np.ndarray) -> np.ndarray:
    """(N, 4, 4) `T_w_cam0`, cam0 (rectified) of frame 0 being the world."""
    T_imu_cam0 = np.linalg.inv(T_cam0_imu)
    T_w_cam0 = oxts_to_poses(oxts) @ T_imu_cam0
    return np.linalg.inv(T_w_cam0[0]) @ T_w_cam0


# --------------------------------------------------------------------- the drive
class KittiRawDrive(FrameAccess):
    """A KITTI raw `<date>/<date>_drive_NNNN_sync/` folder, read lazily and checked.

    path: the drive folder; its calibration is read from the parent (date) folder.
    poses_path: optional KITTI pose file (T_w_cam0 per frame) to use instead of OXTS.
    The frame count comes from the image folders (or the scans where there are no
    images); every folder present, the timestamps and the OXTS must agree with it.
    """

    kind = "drive"

    def input_paths(self) -> list[Path]:
        calib = [self.date_dir / n for n in (CAM_TO_CAM, VELO_TO_CAM, IMU_TO_VELO)]
        return super().input_paths() + [p for p in calib if p.exists()]

    def __init__(self, path: str | Path, poses_path: str | Path | None = None):
        self.path = Path(path)
        if not self.path.is_dir():
            raise DataError("drive folder is missing; expected <date>/<date>_drive_NNNN_sync "
                            "with image_0X/data/ and velodyne_points/data/", self.path)
        # `.` or `../drive` has no usable name or parent as written: resolve them first.
        resolved = self.path.resolve()
        self.name = resolved.name
        self.date_dir = resolved.parent
        self.root = self.date_dir.parent
        self.missing: list[str] = []
        self._sizes: dict[int, tuple[int, int]] = {}
        P, self.R_rect_00 = read_cam_to_cam(self.date_dir / CAM_TO_CAM)
        # velo_to_cam is T_camu_velo (unrectified cam0), imu_to_velo is T_velo_imu.
        self.T_camu_velo = self._optional_rigid(VELO_TO_CAM, "the LiDAR and the OXTS poses")
        self.T_velo_imu = self._optional_rigid(IMU_TO_VELO, "the OXTS poses")
        R_rect = np.eye(4)
        R_rect[:3, :3] = self.R_rect_00
        T_cam0_velo = None if self.T_camu_velo is None else R_rect @ self.T_camu_velo
        self.calib = Calibration(P, T_cam0_velo, self.date_dir / CAM_TO_CAM)
        self._count = self._check_folders()
        self.times = self._read_times()
        self.poses_path: Path | None = None
        self.gt_poses: np.ndarray | None = None
        if poses_path is not None:
            self.poses_path = Path(poses_path)
            poses = kitti_io.read_poses(self.poses_path)
            if len(poses) != len(self):
                raise DataError(f"pose file has {len(poses)} poses but the drive has {len(self)} "
                                "frames; expected one pose per frame", self.poses_path)
            self.gt_poses = poses
        else:
            self.gt_poses = self._read_oxts()
        self._warn_missing()

    # ------------------------------------------------------------------ layout
    def _optional_rigid(self, name: str, needed_by: str) -> np.ndarray | None:
        path = self.date_dir / name
        if not path.is_file():
            self.missing.append(f"{name} (needed by {needed_by})")
            return None
        return read_rigid_calib(path)

    def image_dir(self, cam: int) -> Path:
        return self.path / f"image_0{cam}" / "data"

    @property
    def velodyne_dir(self) -> Path:
        return self.path / VELODYNE / "data"

    @property
    def oxts_dir(self) -> Path:
        return self.path / "oxts" / "data"

    def _listing(self, folder: Path, suffix: str) -> tuple[int, int]:
        """(number of frame files in `folder`, the first one's number), checked to be
        numbered consecutively (10 digits): a drive as distributed starts at 0, a cut
        excerpt of one at any frame."""
        names = sorted(p.name for p in folder.glob("*" + suffix))
        first = 0
        if names and names[0][:-len(suffix)].isdigit() and len(names[0]) == 10 + len(suffix):
            first = int(names[0][:-len(suffix)])
        for i, name in enumerate(names):
            if name != raw_frame_name(first + i) + suffix:
                raise DataError(f"frame files are not numbered consecutively from "
                                f"{raw_frame_name(first)}{suffix}: found {name} where "
                                f"{raw_frame_name(first + i)}{suffix} was expected "
                                "(KITTI raw names frames with 10 digits)", folder)
        return len(names), first

    def file_name(self, index: int) -> str:
        """The file name (no suffix) of frame `index` (0-based): its number in the drive."""
        return raw_frame_name(self.first_frame + index)

    def _check_folders(self) -> int:
        counted: list[tuple[Path, int]] = []
        for cam in CAMERAS:
            if self.image_dir(cam).is_dir():
                counted.append((self.image_dir(cam), *self._listing(self.image_dir(cam), ".png")))
        if not counted and not self.velodyne_dir.is_dir():
            raise DataError("drive folder holds neither image_0X/data/ nor velodyne_points/data/; "
                            "expected a KITTI raw <date>_drive_NNNN_sync folder", self.path)
        if self.velodyne_dir.is_dir():
            counted.append((self.velodyne_dir, *self._listing(self.velodyne_dir, ".bin")))
        else:
            self.missing.append(f"{VELODYNE}/data/ (no LiDAR scans)")
        ref, n, first = counted[0]
        if n == 0:
            raise DataError("folder holds no frames", ref)
        for folder, count, start in counted[1:]:
            kind = "scans (.bin)" if folder == self.velodyne_dir else "images (.png)"
            if count != n:
                raise DataError(f"folder has {count} {kind} but {ref.relative_to(self.path)} has "
                                f"{n} frames; expected one file per frame", folder)
            if start != first:
                raise DataError(f"folder's {kind} start at {raw_frame_name(start)} but "
                                f"{ref.relative_to(self.path)}'s at {raw_frame_name(first)}; "
                                "expected the same frames in every folder", folder)
        self.first_frame = first
        if not any(self.image_dir(c).is_dir() for c in CAMERAS):
            self.missing.append("image_00..03/data/ (no camera images)")
        return n

    def _read_times(self) -> np.ndarray:
        candidates = [self.path / f"image_0{c}" / "timestamps.txt" for c in CAMERAS
                      if self.image_dir(c).is_dir()]
        candidates.append(self.path / VELODYNE / "timestamps.txt")
        for path in candidates:
            if path.is_file():
                times = read_raw_timestamps(path)
                if len(times) != len(self):
                    raise DataError(f"timestamps file has {len(times)} lines but the drive has "
                                    f"{len(self)} frames; expected one timestamp per frame", path)
                return times
        self.missing.append(f"timestamps.txt (times assume {RAW_RATE_HZ:g} Hz)")
        return np.arange(len(self)) / RAW_RATE_HZ

    def _read_oxts(self) -> np.ndarray | None:
        if not self.oxts_dir.is_dir():
            self.missing.append("oxts/data/ (no ground-truth poses)")
            return None
        count, start = self._listing(self.oxts_dir, ".txt")
        if count and start != self.first_frame:
            raise DataError(f"OXTS files start at {raw_frame_name(start)} but the frames at "
                            f"{self.file_name(0)}; expected one OXTS file per frame", self.oxts_dir)
        if count != len(self):
            raise DataError(f"folder has {count} OXTS files (.txt) but the drive has {len(self)} "
                            "frames; expected one file per frame", self.oxts_dir)
        oxts = np.stack([read_oxts_file(self.oxts_dir / f"{self.file_name(i)}.txt")
                         for i in range(len(self))])
        T_cam0_imu = self.T_cam0_imu
        if T_cam0_imu is None:
            self.missing.append("OXTS ground truth (it needs both calib_velo_to_cam.txt and "
                                "calib_imu_to_velo.txt to reach the camera)")
            return None
        self.poses_path = self.oxts_dir
        return oxts_to_cam0_poses(oxts, T_cam0_imu)

    @property
    def T_cam0_imu(self) -> np.ndarray | None:
        """(4, 4) `R_rect_00 @ T_camu_velo @ T_velo_imu`, or None without both calib files."""
        if self.calib.T_cam0_velo is None or self.T_velo_imu is None:
            return None
        return self.calib.T_cam0_velo @ self.T_velo_imu

    def _warn_missing(self) -> None:
        key = self.path.resolve()
        if self.missing and key not in _warned:
            _warned.add(key)
            warnings.warn(f"KITTI raw drive {self.path} has no " + "; no ".join(self.missing),
                          MissingDataWarning, stacklevel=3)

    def __len__(self) -> int:
        return self._count

    def __repr__(self) -> str:
        return (f"KittiRawDrive({str(self.path)!r}, frames={len(self)}, cameras={self.cameras}, "
                f"lidar={self.has_lidar}, gt={self.gt_poses is not None})")

    @cached_property
    def cameras(self) -> tuple[int, ...]:
        """Cameras with both an image folder and a P_rect line."""
        return tuple(c for c in CAMERAS if self.image_dir(c).is_dir() and c in self.calib.P)

    @property
    def has_lidar(self) -> bool:
        return self.velodyne_dir.is_dir() and self.calib.has_lidar

    def has_dense_depth(self, cam: int) -> bool:
        return False

    def has_dynamic_masks(self, cam: int) -> bool:
        return False

    def ground_truth_hint(self) -> str:
        """What ground truth this drive would need, for error messages."""
        if not self.oxts_dir.is_dir():
            return f"expected OXTS files in {self.oxts_dir} (or a KITTI pose file)"
        return (f"{self.oxts_dir} needs {self.date_dir / VELO_TO_CAM} and "
                f"{self.date_dir / IMU_TO_VELO} to give camera poses")

    # ------------------------------------------------------------------ access
    def image_path(self, index: int, cam: int) -> Path:
        return self.image_dir(cam) / f"{self.file_name(index)}.png"

    def require_camera(self, cam: int) -> None:
        """Raise a DataError naming what camera `cam` needs when it is not there."""
        folder = self.image_dir(cam)
        if not folder.is_dir():
            kind = "colour" if cam in COLOUR_CAMERAS else "grey"
            have = ", ".join(f"image_0{c}" for c in CAMERAS if self.image_dir(c).is_dir())
            raise DataError(f"camera {cam} ({kind}) was asked for but the drive has no "
                            f"image_0{cam}/data/ folder (it has {have or 'no images'})", folder)
        if cam not in self.calib.P:
            raise DataError(f"camera {cam} was asked for but the calibration has no "
                            f"'P_rect_0{cam}:' line (12 numbers)", self.calib.path)

    def require_lidar(self) -> None:
        if self.calib.T_cam0_velo is None:
            raise DataError("the LiDAR was asked for but the LiDAR-to-camera calibration file is "
                            "missing; projecting or registering velodyne scans needs its R and T "
                            "lines", self.date_dir / VELO_TO_CAM)
        if not self.velodyne_dir.is_dir():
            raise DataError("the LiDAR was asked for but the drive has no velodyne_points/data/ "
                            "folder of scans", self.velodyne_dir)

    def image(self, index: int, cam: int) -> np.ndarray:
        """(H, W) uint8 for cams 0/1, (H, W, 3) uint8 RGB for cams 2/3."""
        index = self._check_index(index)
        self.require_camera(cam)
        path = self.image_path(index, cam)
        img = kitti_io.read_image(path, colour=cam in COLOUR_CAMERAS)
        size = (img.shape[1], img.shape[0])
        want = self.image_size(cam) if index else self._sizes.setdefault(cam, size)
        if size != want:
            raise DataError(f"image is {size[0]}x{size[1]} but frame 0 of camera {cam} is "
                            f"{want[0]}x{want[1]}; expected every image of a camera at one size",
                            path)
        return img

    def scan(self, index: int) -> np.ndarray:
        """(N, 4) float32 velodyne points (x, y, z, reflectance)."""
        index = self._check_index(index)
        self.require_lidar()
        return kitti_io.read_scan(self.velodyne_dir / f"{self.file_name(index)}.bin")

    def dense_depth(self, index: int, cam: int) -> np.ndarray:
        raise DataError(f"dense depth for camera {cam} was asked for but a KITTI raw drive has "
                        "none (only synthetic sequences do); use the LiDAR", self.path)

    def dynamic_mask(self, index: int, cam: int) -> np.ndarray:
        raise DataError(f"dynamic masks for camera {cam} were asked for but a KITTI raw drive "
                        "has none (only synthetic sequences do)", self.path)


def ground_truth_hint(seq) -> tuple[str, Path]:
    """(what ground truth `seq` would need, the path to name) for either layout."""
    if isinstance(seq, KittiRawDrive):
        return seq.ground_truth_hint(), seq.oxts_dir
    return f"expected {seq.root}/poses/{seq.name}.txt", seq.root / "poses"


def lidar_folder(seq) -> Path:
    """The folder of velodyne scans of a sequence or drive."""
    return seq.velodyne_dir if isinstance(seq, KittiRawDrive) else seq.path / "velodyne"
