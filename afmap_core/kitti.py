"""The KITTI odometry reader: a sequence object over `<root>/sequences/NN/`.

Layout (the official one, which the synthetic generator writes too)::

    <root>/sequences/NN/calib.txt        P0..P3, Tr (see afmap_core.calibration)
    <root>/sequences/NN/times.txt        one timestamp per frame (s)
    <root>/sequences/NN/image_0..3/      NNNNNN.png (0/1 grey, 2/3 colour)
    <root>/sequences/NN/velodyne/        NNNNNN.bin (N x 4 float32)
    <root>/poses/NN.txt                  T_w_cam0 per frame (where ground truth exists)

Side folders that only the synthetic generator writes (KITTI has no such ground truth)::

    <root>/sequences/NN/depth_2/, depth_3/     dense depth per colour camera (16-bit x256 PNG)
    <root>/sequences/NN/dynamic_2/, dynamic_3/ dynamic-object pixel masks (8-bit PNG)

Everything is read lazily, one frame at a time, so a run over a long sequence
keeps memory bounded. The frame count comes from `times.txt`; every folder
present and the pose file must agree with it.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np

from afmap_core import kitti_io
from afmap_core.calibration import CAMERAS, Calibration, read_calib
from afmap_core.errors import DataError

COLOUR_CAMERAS = (2, 3)


def frame_name(index: int) -> str:
    return f"{index:06d}"


@dataclass(frozen=True)
class Frame:
    """One time step of a sequence; images and scans are loaded on request.

    index: frame number in the sequence; time: seconds since the sequence start.
    """

    sequence: "KittiSequence"
    index: int
    time: float

    @property
    def calib(self) -> Calibration:
        return self.sequence.calib

    def image(self, cam: int) -> np.ndarray:
        """(H, W) uint8 for cams 0/1, (H, W, 3) uint8 RGB for cams 2/3."""
        return self.sequence.image(self.index, cam)

    def scan(self) -> np.ndarray:
        """(N, 4) float32 velodyne points (x, y, z, reflectance)."""
        return self.sequence.scan(self.index)

    @property
    def gt_pose(self) -> np.ndarray | None:
        """(4, 4) float64 ground-truth `T_w_cam0`, or None without ground truth."""
        poses = self.sequence.gt_poses
        return None if poses is None else poses[self.index]

    def dense_depth(self, cam: int) -> np.ndarray:
        return self.sequence.dense_depth(self.index, cam)

    def dynamic_mask(self, cam: int) -> np.ndarray:
        return self.sequence.dynamic_mask(self.index, cam)


class FrameAccess:
    """What every sequence layout offers alike (odometry folder, KITTI raw drive): its
    length, iteration, `frame(i)`, index checks and per-camera image sizes.

    A layout gives `__len__`, `image_path(index, cam)`, `image(index, cam)` (which
    records frame 0's size in `_sizes`), a `path` and `kind` (its name in messages).
    """

    kind = "sequence"

    def __iter__(self):
        for i in range(len(self)):
            yield self.frame(i)

    def _check_index(self, index: int) -> int:
        if not isinstance(index, (int, np.integer)) or not 0 <= index < len(self):
            raise DataError(f"frame index {index} is out of range; the {self.kind} has "
                            f"{len(self)} frames (0..{len(self) - 1})", self.path)
        return int(index)

    def input_paths(self) -> list[Path]:
        """What the sequence is read from: its folder (every file under it) and its
        ground-truth poses, plus what a layout adds (a raw drive: the date folder's
        calibration)."""
        paths = [self.path]
        if getattr(self, "poses_path", None) is not None:
            paths.append(self.poses_path)
        return paths

    def refuse_overwrite(self, output: str | Path, what: str = "--out") -> None:
        """DataError when writing `output` would replace or go inside one of the sequence's
        inputs (input_paths): an output must never destroy what it was computed from."""
        out = Path(output).resolve()
        for p in self.input_paths():
            p = Path(p).resolve()
            if out == p or p in out.parents:
                raise DataError(f"{what} would write over the {self.kind}'s own input "
                                f"({p}); nothing was written: choose a path outside it", output)

    def frame(self, index: int) -> Frame:
        index = self._check_index(index)
        return Frame(self, index, float(self.times[index]))

    @cached_property
    def _sizes(self) -> dict[int, tuple[int, int]]:
        return {}

    def image_size(self, cam: int) -> tuple[int, int]:
        """(width, height) of camera `cam`'s images, from frame 0."""
        if cam not in self._sizes:
            self.image(0, cam)
        return self._sizes[cam]

    def check_image_sizes(self, cams=None) -> None:
        """DataError naming the first image that is truncated or whose size differs from its
        camera's frame 0.

        Reads only the PNG headers (24 bytes a file) and the files' last bytes, so a whole
        sequence is checked in a moment before any work starts.
        """
        for cam in self.cameras if cams is None else cams:
            want = self.image_size(cam)
            for index in range(len(self)):
                path = self.image_path(index, cam)
                if kitti_io.image_is_truncated(path):
                    raise DataError("image is truncated (its end marker is missing: a copy cut "
                                    "short); expected a whole PNG or JPEG file", path)
                size = kitti_io.png_size(path)
                if size is not None and size != want:
                    raise DataError(f"image is {size[0]}x{size[1]} but frame 0 of camera {cam} "
                                    f"is {want[0]}x{want[1]}; expected every image of a camera "
                                    "at one size", path)


class GroundTruthOnly(FrameAccess):
    """A ground-truth trajectory standing in for its sequence where only poses are scored
    (`afmap poses --poses file:EST --ground-truth GT.txt`, as evo and the KITTI devkit take
    it): its frames, their times and their poses, no images, no LiDAR.

    gt_path: KITTI poses (T_w_cam0 per line, kitti_io.read_poses). times_path: times.txt
    (one per frame), else 10 Hz.
    """

    kind = "ground-truth trajectory"
    cameras: tuple[int, ...] = ()
    has_lidar = False

    def __init__(self, gt_path: str | Path, times_path: str | Path | None = None):
        self.path = self.poses_path = Path(gt_path)
        self.name = self.path.stem
        self.gt_poses = kitti_io.read_poses(self.path)
        if times_path is None:
            self.times = np.arange(len(self.gt_poses)) / 10.0
        else:
            self.times = kitti_io.read_times(times_path)
            if len(self.times) != len(self.gt_poses):
                raise DataError(f"times file has {len(self.times)} lines but the ground truth "
                                f"{self.path} has {len(self.gt_poses)} poses; expected one "
                                "timestamp per pose", times_path)
        self.times_path = None if times_path is None else Path(times_path)

    def __len__(self) -> int:
        return len(self.gt_poses)

    def input_paths(self) -> list[Path]:
        return [self.path] + ([self.times_path] if self.times_path else [])


class KittiSequence(FrameAccess):
    """A KITTI odometry sequence folder, read lazily and checked for consistency.

    path: `<root>/sequences/NN`. poses_path: the ground-truth file; by default
    `<root>/poses/NN.txt` when it exists (a sequence without ground truth is fine).
    """

    def __init__(self, path: str | Path, poses_path: str | Path | None = None):
        self.path = Path(path)
        if not self.path.is_dir():
            raise DataError("sequence folder is missing; expected <root>/sequences/NN with "
                            "calib.txt, times.txt and image_0..3/", self.path)
        # `.` or `../00` has no usable name or parents as written: resolve them first.
        resolved = self.path.resolve()
        self.name = resolved.name
        self.root = resolved.parent.parent
        if poses_path is None:
            candidate = self.root / "poses" / f"{self.name}.txt"
            poses_path = candidate if candidate.is_file() else None
        self.poses_path = None if poses_path is None else Path(poses_path)
        self.calib: Calibration = read_calib(self.path / "calib.txt")
        self.times: np.ndarray = kitti_io.read_times(self.path / "times.txt")
        self._check_folders()
        self.gt_poses: np.ndarray | None = None
        if self.poses_path is not None:
            poses = kitti_io.read_poses(self.poses_path)
            if len(poses) != len(self):
                raise DataError(f"pose file has {len(poses)} poses but the sequence has "
                                f"{len(self)} frames (times.txt); expected one pose per frame",
                                self.poses_path)
            self.gt_poses = poses

    @classmethod
    def from_root(cls, root: str | Path, name: str) -> "KittiSequence":
        """Open `<root>/sequences/<name>` with `<root>/poses/<name>.txt` if present."""
        root = Path(root)
        path = root / "sequences" / name
        if not path.is_dir():
            raise DataError(f"sequence {name!r} is missing; expected the folder "
                            f"{root}/sequences/{name}", path)
        return cls(path)

    # ------------------------------------------------------------------ layout
    def _check_folders(self) -> None:
        n = len(self.times)
        for folder in self._data_folders():
            suffix = ".bin" if folder.name == "velodyne" else ".png"
            count = sum(1 for _ in folder.glob("*" + suffix))
            if count != n:
                raise DataError(f"folder has {count} {suffix} files but times.txt has {n} "
                                "frames; expected one file per frame", folder)

    def _data_folders(self) -> list[Path]:
        names = [f"image_{c}" for c in CAMERAS] + ["velodyne"]
        names += [f"depth_{c}" for c in CAMERAS] + [f"dynamic_{c}" for c in CAMERAS]
        return [self.path / n for n in names if (self.path / n).is_dir()]

    def __len__(self) -> int:
        return len(self.times)

    def __repr__(self) -> str:
        return (f"KittiSequence({str(self.path)!r}, frames={len(self)}, cameras={self.cameras}, "
                f"lidar={self.has_lidar}, gt={self.gt_poses is not None})")

    @cached_property
    def cameras(self) -> tuple[int, ...]:
        """Cameras with both an image folder and a projection matrix."""
        return tuple(c for c in CAMERAS
                     if (self.path / f"image_{c}").is_dir() and c in self.calib.P)

    @property
    def has_lidar(self) -> bool:
        return (self.path / "velodyne").is_dir() and self.calib.has_lidar

    def has_dense_depth(self, cam: int) -> bool:
        return (self.path / f"depth_{cam}").is_dir()

    def has_dynamic_masks(self, cam: int) -> bool:
        return (self.path / f"dynamic_{cam}").is_dir()

    # ------------------------------------------------------------------ access
    def image_path(self, index: int, cam: int) -> Path:
        return self.path / f"image_{cam}" / f"{frame_name(index)}.png"

    def require_camera(self, cam: int) -> None:
        """Raise a DataError naming what camera `cam` needs when it is not there."""
        self.calib.require_camera(cam)
        folder = self.path / f"image_{cam}"
        if not folder.is_dir():
            kind = "colour" if cam in COLOUR_CAMERAS else "grey"
            have = ", ".join(f"image_{c}" for c in CAMERAS if (self.path / f"image_{c}").is_dir())
            raise DataError(f"camera {cam} ({kind}) was asked for but the sequence has no "
                            f"image_{cam}/ folder (it has {have or 'no images'})", folder)

    def require_lidar(self) -> None:
        self.calib.require_lidar()
        if not (self.path / "velodyne").is_dir():
            raise DataError("the LiDAR was asked for but the sequence has no velodyne/ folder "
                            "of scans", self.path / "velodyne")

    def image(self, index: int, cam: int) -> np.ndarray:
        index = self._check_index(index)
        self.require_camera(cam)
        path = self.image_path(index, cam)
        img = kitti_io.read_image(path, colour=cam in COLOUR_CAMERAS)
        want = self.image_size(cam) if index else None
        if want is None:
            self._sizes.setdefault(cam, (img.shape[1], img.shape[0]))
        elif (img.shape[1], img.shape[0]) != want:
            raise DataError(f"image is {img.shape[1]}x{img.shape[0]} but frame 0 of camera "
                            f"{cam} is {want[0]}x{want[1]}; expected every image of a camera "
                            "at one size", path)
        return img

    def scan(self, index: int) -> np.ndarray:
        index = self._check_index(index)
        self.require_lidar()
        return kitti_io.read_scan(self.path / "velodyne" / f"{frame_name(index)}.bin")

    def dense_depth(self, index: int, cam: int) -> np.ndarray:
        """(H, W) float32 metres of dense ground-truth depth (synthetic sequences only)."""
        index = self._check_index(index)
        folder = self.path / f"depth_{cam}"
        if not folder.is_dir():
            raise DataError(f"dense depth for camera {cam} was asked for but there is no "
                            f"depth_{cam}/ folder (only synthetic sequences have one)", folder)
        return kitti_io.read_depth_png(folder / f"{frame_name(index)}.png")

    def dynamic_mask(self, index: int, cam: int) -> np.ndarray:
        """(H, W) bool mask of dynamic-object pixels (synthetic sequences only)."""
        index = self._check_index(index)
        folder = self.path / f"dynamic_{cam}"
        if not folder.is_dir():
            raise DataError(f"dynamic masks for camera {cam} were asked for but there is no "
                            f"dynamic_{cam}/ folder", folder)
        return kitti_io.read_mask_png(folder / f"{frame_name(index)}.png")
