"""kiss-icp with the road and the rest of the scan each holding what it can: `ground: split`.

The road's returns fix the sensor's height, pitch and roll well, but their rings move with
the car and pull the motion along the road towards none (slam_adapters/lidar_ground.py);
without them the motion is right and height, pitch and roll drift (benchmarks/RESULTS_poses.md,
2-4 times the pitch / roll error). So each scan is registered twice, by two kiss-icp trackers
with maps of their own: `full` on every return, `free` on the returns off the road. The pose
kept takes from `free` the heading and the motion in the horizontal plane and from `full`
the tilt (where the sensor's z axis points) and the height, and both trackers go on from it:
their maps, thresholds and constant-velocity predictions are updated with that one pose.
The split is LeGO-LOAM's (ground for z, roll, pitch; the rest for x, y, yaw), done with
kiss-icp's own registration. (Laying each scan's fitted road plane on the last one's, for a
finer tilt, was tried and made the roll noisier: benchmarks/RESULTS_poses.md.)

Poses are `T_velo0_velo_i` (4, 4): the first scan's frame is the world, z up.
"""
from __future__ import annotations

import numpy as np

from slam_adapters.lidar_ground import without_ground
from slam_adapters.rotations import make_pose

UP = np.array([0.0, 0.0, 1.0])


def rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The smallest rotation (3, 3) taking unit vector a onto unit vector b."""
    a = a / np.linalg.norm(a)
    b = b / np.linalg.norm(b)
    v = np.cross(a, b)
    c = float(a @ b)
    s = float(np.linalg.norm(v))
    if s < 1e-12:
        if c > 0:
            return np.eye(3)
        # opposite: half a turn about any axis perpendicular to a
        axis = np.cross(a, [1.0, 0.0, 0.0] if abs(a[0]) < 0.9 else [0.0, 1.0, 0.0])
        axis /= np.linalg.norm(axis)
        return 2.0 * np.outer(axis, axis) - np.eye(3)
    k = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + k + k @ k * ((1.0 - c) / s**2)


def split_pose(T_full: np.ndarray, T_free: np.ndarray) -> np.ndarray:
    """The pose (4, 4) with the tilt and height of T_full and the heading and horizontal
    position of T_free (both T_world_sensor, world z up)."""
    R_free = T_free[:3, :3]
    R = rotation_between(R_free @ UP, T_full[:3, :3] @ UP) @ R_free
    p = T_free[:3, 3].copy()
    p[2] = T_full[2, 3]
    return make_pose(R, p)


class _Tracker:
    """One kiss-icp registration pipeline (the library's KissICP.register_frame cut in two, so
    that the map is updated with a pose given from outside)."""

    def __init__(self, config):
        from kiss_icp.mapping import get_voxel_hash_map
        from kiss_icp.registration import get_registration
        from kiss_icp.threshold import get_threshold_estimator

        self.threshold = get_threshold_estimator(config)
        self.registration = get_registration(config)
        self.local_map = get_voxel_hash_map(config)

    def align(self, source: np.ndarray, guess: np.ndarray) -> np.ndarray:
        if self.local_map.empty():
            return guess
        sigma = self.threshold.get_threshold()
        return self.registration.align_points_to_map(
            points=source, voxel_map=self.local_map, initial_guess=guess,
            max_correspondance_distance=3 * sigma, kernel=sigma)

    def update(self, down: np.ndarray, guess: np.ndarray, pose: np.ndarray) -> None:
        self.threshold.update_model_deviation(np.linalg.inv(guess) @ pose)
        self.local_map.update(down, pose)


class SplitOdometry:
    """Two kiss-icp trackers, one pose (module docstring). `register(points, seed)` takes a
    scan's returns (N, 3), velodyne frame, metres; the road is found on the scan thinned to
    kiss-icp's map voxels (`without_ground`, `ground_margin_m`, RANSAC `seed`), so the scan is
    filtered and thinned once for both. `last_pose` / `last_delta` as kiss-icp's KissICP has
    them."""

    def __init__(self, config, ground_margin_m: float = 0.3):
        from kiss_icp.preprocess import get_preprocessor

        self.config = config
        self.ground_margin_m = ground_margin_m
        self.preprocessor = get_preprocessor(config)
        self.full = _Tracker(config)
        self.free = _Tracker(config)
        self.last_pose = np.eye(4)
        self.last_delta = np.eye(4)

    def register(self, points: np.ndarray, seed: int = 0) -> np.ndarray:
        from kiss_icp.voxelization import voxel_down_sample

        v = self.config.mapping.voxel_size
        frame = self.preprocessor.preprocess(points, np.zeros(0), self.last_delta)
        down = voxel_down_sample(frame, v * 0.5)
        down_free = without_ground(down, self.ground_margin_m, seed=seed)
        guess = self.last_pose @ self.last_delta
        T_full = self.full.align(voxel_down_sample(down, v * 1.5), guess)
        T_free = self.free.align(voxel_down_sample(down_free, v * 1.5), guess)
        pose = split_pose(T_full, T_free)
        self.full.update(down, guess, pose)
        self.free.update(down_free, guess, pose)
        self.last_delta = np.linalg.inv(self.last_pose) @ pose
        self.last_pose = pose
        return pose
