"""kiss-icp's `ground: split` (slam_adapters/split_odometry.py): the pose takes tilt and height
from the registration with the road and heading and horizontal motion from the one without,
checked on poses the test builds and on scans of a road with rings that move with the car."""
from __future__ import annotations

import numpy as np
import pytest

from slam_adapters.split_odometry import SplitOdometry, rotation_between, split_pose


def rot(axis: str, deg: float) -> np.ndarray:
    c, s = np.cos(np.radians(deg)), np.sin(np.radians(deg))
    return {"x": np.array([[1, 0, 0], [0, c, -s], [0, s, c]]),
            "y": np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]]),
            "z": np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])}[axis]


def pose(R: np.ndarray, p) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, p
    return T


@pytest.mark.parametrize("a, b", [((0, 0, 1), (0.1, -0.2, 0.97)), ((1, 2, 3), (-3, 1, 0.5)),
                                  ((0, 0, 1), (0, 0, 1)), ((0, 0, 1), (0, 0, -1))])
def test_rotation_between_takes_a_onto_b(a, b):
    a, b = np.array(a, float), np.array(b, float)
    R = rotation_between(a, b)
    assert np.allclose(R @ R.T, np.eye(3), atol=1e-12) and np.linalg.det(R) == pytest.approx(1.0)
    assert np.allclose(R @ (a / np.linalg.norm(a)), b / np.linalg.norm(b), atol=1e-12)


def test_split_pose_takes_tilt_and_height_from_one_and_heading_and_position_from_the_other():
    T_full = pose(rot("z", 10.0) @ rot("y", -2.0) @ rot("x", 1.0), [0.8, 1.9, 0.30])
    T_free = pose(rot("z", 12.0) @ rot("y", 0.5), [1.5, 2.5, -0.10])
    T = split_pose(T_full, T_free)
    R = T[:3, :3]
    assert np.allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert np.allclose(R[:, 2], T_full[:3, 2], atol=1e-12)  # the sensor's z axis: full's tilt
    assert np.allclose(T[:3, 3], [1.5, 2.5, 0.30])           # free's x, y; full's height
    heading = np.degrees(np.arctan2(R[1, 0], R[0, 0]))
    assert heading == pytest.approx(12.0, abs=0.1)            # free's heading
    level = pose(rot("z", 30.0), [3.0, 0.0, 0.0])
    assert np.allclose(split_pose(level, level), level)


def road_scene(rng: np.random.Generator) -> np.ndarray:
    """World points (N, 3), z up: pillars, boxes and walls around a straight road along x,
    the sensor 1.73 m above it."""
    parts = []
    for x0 in np.arange(-20.0, 60.0, 6.0):
        for side in (-1.0, 1.0):
            y0 = side * rng.uniform(6.0, 9.0)
            z = rng.uniform(-1.73, 3.0, 300)
            a = rng.uniform(0, 2 * np.pi, 300)
            parts.append(np.stack([x0 + 0.3 * np.cos(a), y0 + 0.3 * np.sin(a), z], axis=1))
        bx = rng.uniform(x0, x0 + 2.0, 200)
        parts.append(np.stack([bx, np.full(200, 12.0 + rng.uniform(-0.5, 0.5)),
                               rng.uniform(-1.73, 2.5, 200)], axis=1))
    return np.concatenate(parts)


def scan_at(scene: np.ndarray, T: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """The returns (N, 3) of a sensor at pose T (world <- sensor): the scene's points within
    40 m, and 24 rings of road at fixed ranges around the sensor (on the road plane z = -1.73
    of the world, so they move with the car), 1 cm noise."""
    inv = np.linalg.inv(T)
    local = scene @ inv[:3, :3].T + inv[:3, 3]
    local = local[np.linalg.norm(local[:, :2], axis=1) < 40.0]
    az = rng.uniform(-np.pi, np.pi, 6000)
    r = np.repeat(np.linspace(4.0, 30.0, 24), 250)
    ring_world = np.stack([T[0, 3] + r * np.cos(az), T[1, 3] + r * np.sin(az),
                           np.full(6000, -1.73)], axis=1)
    ring = ring_world @ inv[:3, :3].T + inv[:3, 3]
    off = local + rng.normal(0, 0.01, local.shape)
    return np.concatenate([off, ring + rng.normal(0, 0.01, ring.shape)])


@pytest.mark.parametrize("mode", ["keep", "split"])
def test_rings_that_move_with_the_car_do_not_hold_back_the_split_pose(mode):
    # 30 scans 0.8 m apart along the road, the car pitching by up to 0.6 degrees over bumps.
    from kiss_icp.config import KISSConfig
    from kiss_icp.kiss_icp import KissICP

    rng = np.random.default_rng(0)
    scene = road_scene(rng)
    cfg = KISSConfig()
    cfg.data.max_range = 40.0
    cfg.mapping.voxel_size = 0.4
    cfg.registration.max_num_threads = 1
    truth = [pose(rot("y", 0.6 * np.sin(i / 3.0)), [0.8 * i, 0.0, 0.0]) for i in range(30)]
    odo = SplitOdometry(cfg) if mode == "split" else KissICP(cfg)
    T0 = np.linalg.inv(truth[0])
    est = []
    for T in truth:
        pts = scan_at(scene, T, rng)
        if mode == "split":
            odo.register(pts)
        else:
            odo.register_frame(pts, np.zeros(0))
        est.append(T0 @ odo.last_pose)
    path = np.linalg.norm(np.diff([e[:3, 3] for e in est], axis=0), axis=1).sum()
    tilt = max(np.degrees(np.arccos(np.clip((e[:3, 2] @ t[:3, 2]), -1, 1)))
               for e, t in zip(est, truth))
    height = max(abs(e[2, 3] - t[2, 3]) for e, t in zip(est, truth))
    true_path = 0.8 * 29
    if mode == "keep":
        # kiss-icp's own way: the rings pull the path short (what the split is for); measured
        # 0.71 m of 23.2.
        assert path < 0.95 * true_path
    else:
        # measured: path 23.198 m, tilt 0.03 degrees, height 4.5 mm
        assert path == pytest.approx(true_path, rel=0.005)
        assert tilt < 0.1 and height < 0.02
