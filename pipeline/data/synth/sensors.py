"""The KITTI-like sensor rig: four rectified cameras and a 64-beam spinning LiDAR.

Frames (../shared/DESIGN.md): cam0 is x right, y down, z forward; camera i is
`T_cami_cam0 = [I | t_i]`, `t_i` below; the LiDAR frame is x forward, y left,
z up, and `Tr = T_cam0_velo`. The vehicle frame V (x forward, y left, z up)
sits on the ground below cam0; cam0 is 1.65 m above it, the LiDAR 1.73 m.

Rays for pixel (u, v) go through the pixel centre at integer (u, v) with
direction `inv(K) @ [u, v, 1]` (z = 1), so a ray's hit distance is the depth.
"""
from __future__ import annotations

import numpy as np

from afmap_core.calibration import Calibration
from afmap_core.geometry import scale_intrinsics

KITTI_WIDTH, KITTI_HEIGHT = 1241, 376
KITTI_K = np.array([[718.856, 0.0, 607.1928],
                    [0.0, 718.856, 185.2157],
                    [0.0, 0.0, 1.0]])
# t_i of T_cami_cam0 = [I | t_i] (metres, rectified cam0 coordinates): KITTI's baselines.
CAMERA_T = {0: 0.0, 1: -0.537, 2: 0.06, 3: -0.47}
CAMERA_HEIGHT = 1.65
LIDAR_HEIGHT = 1.73
# KITTI sequence 00's Tr rotation, re-orthonormalised; the translation puts the
# LiDAR 0.08 m above and 0.29 m behind cam0.
_KITTI_R_CAM0_VELO = np.array([
    [4.276802385584e-04, -9.999672484946e-01, -8.084491683471e-03],
    [-7.210626507497e-03, 8.081198471645e-03, -9.999413164504e-01],
    [9.999738645903e-01, 4.859485810390e-04, -7.206933692422e-03]])
_VELO_IN_CAM0 = np.array([-0.012, -(LIDAR_HEIGHT - CAMERA_HEIGHT), -0.292])
# HDL-64E: upper block of 32 lasers +2 .. -8.33 deg, lower block -8.87 .. -24.8 deg.
LIDAR_TOP_DEG, LIDAR_SPLIT_DEG, LIDAR_BOTTOM_DEG = 2.0, -8.5, -24.8


def _orthonormal(R: np.ndarray) -> np.ndarray:
    U, _, Vt = np.linalg.svd(R)
    R = U @ Vt
    return R if np.linalg.det(R) > 0 else -R


def T_cam0_velo() -> np.ndarray:
    """(4, 4) float64 KITTI-like `Tr`."""
    T = np.eye(4)
    T[:3, :3] = _orthonormal(_KITTI_R_CAM0_VELO)
    T[:3, 3] = _VELO_IN_CAM0
    return T


def T_vehicle_cam0() -> np.ndarray:
    """(4, 4) float64 cam0 in the vehicle frame (x forward, y left, z up, on the ground)."""
    T = np.eye(4)
    T[:3, :3] = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    T[:3, 3] = [0.0, 0.0, CAMERA_HEIGHT]
    return T


def intrinsics(width: int, height: int) -> np.ndarray:
    """(3, 3) KITTI's K scaled to `width x height` (pixel centres at integers)."""
    return scale_intrinsics(KITTI_K, width / KITTI_WIDTH, height / KITTI_HEIGHT)


def rig_calibration(width: int, height: int) -> Calibration:
    """P0..P3 (`K @ [I | t_i]`) and Tr for images of `width x height`."""
    K = intrinsics(width, height)
    P = {}
    for cam, tx in CAMERA_T.items():
        Rt = np.hstack([np.eye(3), np.array([[tx], [0.0], [0.0]])])
        P[cam] = K @ Rt
    return Calibration(P, T_cam0_velo())


def camera_centre_in_cam0(cam: int) -> np.ndarray:
    """(3,) optical centre of camera `cam` in cam0 coordinates (= -t_i)."""
    return np.array([-CAMERA_T[cam], 0.0, 0.0])


def camera_ray_directions(K: np.ndarray, width: int, height: int) -> np.ndarray:
    """(height * width, 3) float64 `inv(K) @ [u, v, 1]`, row-major over (v, u)."""
    u, v = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
    u, v = u.ravel(), v.ravel()
    Ki = np.linalg.inv(K)
    return np.stack([Ki[r, 0] * u + Ki[r, 1] * v + Ki[r, 2] for r in range(3)], axis=1)


def lidar_elevations(beams: int) -> np.ndarray:
    """(beams,) elevation angles in radians, top first, HDL-64E-like two blocks."""
    upper = beams // 2
    top = np.linspace(LIDAR_TOP_DEG, -8.33, upper)
    bottom = np.linspace(-8.87, LIDAR_BOTTOM_DEG, beams - upper)
    return np.deg2rad(np.concatenate([top, bottom]))


def lidar_ray_directions(beams: int, columns: int) -> np.ndarray:
    """(beams * columns, 3) float64 unit directions in the LiDAR frame, beam-major.

    Azimuths start straight ahead and turn counter-clockwise (seen from above),
    offset half a step so no column lies exactly on an axis.
    """
    el = lidar_elevations(beams)[:, None]
    az = (np.arange(columns) + 0.5) * (2.0 * np.pi / columns)
    az = az[None, :]
    d = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az),
                  np.sin(el) * np.ones_like(az)], axis=-1)
    return d.reshape(-1, 3)
