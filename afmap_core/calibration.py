"""KITTI odometry calibration: `calib.txt` parsed into intrinsics and extrinsics.

Frames follow ../shared/DESIGN.md: camera i of a sequence has the projection
`Pi = K_i @ [I | t_i]` in rectified cam0 coordinates, so `T_cami_cam0 = [I | t_i]`
with `t_i = inv(K_i) @ Pi[:, 3]`. `Tr` is `T_cam0_velo`.

Real calib files can be partial (the sequence 06 excerpt has only P0 and P1):
they load, and asking for what is missing raises a DataError that says what the
request needs.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from afmap_core.calib_text import matrix, parse_calib_text
from afmap_core.errors import DataError
from afmap_core.kitti_io import read_text

CAMERAS = (0, 1, 2, 3)


@dataclass(frozen=True)
class Calibration:
    """Projection matrices per camera and the LiDAR extrinsic of one sequence.

    P: camera index -> (3, 4) float64 projection matrix in rectified cam0 coordinates.
    T_cam0_velo: (4, 4) float64, or None when the file has no `Tr` line.
    path: the file it was read from (for error messages), or None.
    """

    P: dict[int, np.ndarray]
    T_cam0_velo: np.ndarray | None = None
    path: Path | None = None
    extra: dict[str, np.ndarray] = field(default_factory=dict)

    @property
    def cameras(self) -> tuple[int, ...]:
        return tuple(sorted(self.P))

    @property
    def has_lidar(self) -> bool:
        return self.T_cam0_velo is not None

    def require_camera(self, cam: int) -> np.ndarray:
        if cam not in self.P:
            have = ", ".join(f"P{c}" for c in self.cameras) or "none"
            raise DataError(
                f"camera {cam} was asked for but the calibration has no P{cam} line "
                f"(it has {have}); camera {cam} needs a 'P{cam}:' line of 12 numbers",
                self.path)
        return self.P[cam]

    def require_lidar(self) -> np.ndarray:
        if self.T_cam0_velo is None:
            raise DataError(
                "the LiDAR was asked for but the calibration has no 'Tr:' line; "
                "projecting or registering velodyne scans needs Tr (T_cam0_velo, 12 numbers)",
                self.path)
        return self.T_cam0_velo

    def K(self, cam: int) -> np.ndarray:
        """(3, 3) float64 intrinsics of camera `cam`."""
        return self.require_camera(cam)[:, :3].copy()

    def T_cam_cam0(self, cam: int) -> np.ndarray:
        """(4, 4) float64 `T_cami_cam0 = [I | inv(K) @ Pi[:, 3]]`."""
        P = self.require_camera(cam)
        T = np.eye(4)
        T[:3, 3] = np.linalg.solve(P[:, :3], P[:, 3])
        return T

    def T_w_cam(self, T_w_cam0: np.ndarray, cam: int) -> np.ndarray:
        """(..., 4, 4) `T_w_cam` of camera `cam` from (..., 4, 4) `T_w_cam0`: the rig is rigid,
        `T_w_cam = T_w_cam0 @ inv(T_cam_cam0)`."""
        return T_w_cam0 @ np.linalg.inv(self.T_cam_cam0(cam))

    def T_cam_velo(self, cam: int) -> np.ndarray:
        """(4, 4) float64 taking velodyne points into camera `cam`."""
        return self.T_cam_cam0(cam) @ self.require_lidar()

    def baseline(self, cam: int, ref: int = 0) -> float:
        """Distance in metres between the optical centres of `cam` and `ref`."""
        d = self.T_cam_cam0(cam)[:3, 3] - self.T_cam_cam0(ref)[:3, 3]
        return float(np.linalg.norm(d))

    def scaled(self, sx: float, sy: float) -> "Calibration":
        """Calibration for images resized by (sx, sy): rows 0 and 1 of every P scale."""
        S = np.diag([sx, sy, 1.0])
        return Calibration({c: S @ P for c, P in self.P.items()}, self.T_cam0_velo, self.path,
                           dict(self.extra))


def read_calib(path: str | Path) -> Calibration:
    """Parse a KITTI odometry `calib.txt` (lines `P0: ...` .. `P3: ...`, `Tr: ...`)."""
    path = Path(path)
    if not path.is_file():
        raise DataError("calibration file is missing; expected calib.txt with P0..P3 and Tr lines",
                        path)
    P: dict[int, np.ndarray] = {}
    T_cam0_velo = None
    extra: dict[str, np.ndarray] = {}

    # Every line is a 3x4 matrix, checked as it is read.
    entries = parse_calib_text(read_text(path, "calibration file"), path, shape=(3, 4)).entries
    for key in entries:
        M = matrix(entries, key, (3, 4), path)
        if len(key) == 2 and key[0] == "P" and key[1].isdigit() and int(key[1]) in CAMERAS:
            P[int(key[1])] = M
        elif key == "Tr":
            T_cam0_velo = np.vstack([M, [0.0, 0.0, 0.0, 1.0]])
        else:
            extra[key] = M
    if not P:
        raise DataError("calibration file has no camera projection line; expected at least P0",
                        path)
    for cam, M in P.items():
        if abs(np.linalg.det(M[:, :3])) < 1e-12:
            raise DataError(f"P{cam} has a singular 3x3 part; expected K @ [I | t]", path)
    return Calibration(P, T_cam0_velo, path, extra)


def format_calib(calib: Calibration) -> str:
    """KITTI text for `calib`; `read_calib` of it gives back the same matrices exactly."""
    lines = []
    for cam in calib.cameras:
        lines.append(f"P{cam}: " + " ".join(repr(float(v)) for v in calib.P[cam].ravel()))
    if calib.T_cam0_velo is not None:
        lines.append("Tr: " + " ".join(repr(float(v)) for v in calib.T_cam0_velo[:3].ravel()))
    return "\n".join(lines) + "\n"
