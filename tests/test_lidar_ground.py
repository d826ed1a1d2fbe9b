"""The road under a LiDAR scan (slam_adapters/lidar_ground.py), on scans the test builds:
rings on a tilted road, walls and cars above it."""
from __future__ import annotations

import numpy as np
import pytest

from slam_adapters.lidar_ground import fit_ground_plane, without_ground


def scan(tilt_deg: float = 2.0, height: float = 1.73, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """(points (N, 3) velodyne frame, bool road mask): 32 rings on a road pitched by tilt_deg
    `height` below the sensor, a wall 8 m to the left and two cars standing on it (from 0.35 m
    above the road up), 2 cm range noise."""
    rng = np.random.default_rng(seed)
    t = np.radians(tilt_deg)
    road_z = lambda x: -height + np.tan(t) * x  # noqa: E731
    az = rng.uniform(-np.pi / 2, np.pi / 2, 8000)
    ring_r = np.repeat(np.linspace(4.0, 35.0, 32), 250)[:8000]
    x, y = ring_r * np.cos(az), ring_r * np.sin(az)
    road = np.stack([x, y, road_z(x) + rng.normal(0, 0.02, len(x))], axis=1)

    def box(x0, x1, y0, y1, h1, n):
        bx = rng.uniform(x0, x1, n)
        return np.stack([bx, rng.uniform(y0, y1, n), road_z(bx) + rng.uniform(0.35, h1, n)], axis=1)

    above = np.concatenate([box(0, 40, 8.0, 8.0, 5.7, 3000),   # the wall
                            box(6, 10, -1, 1, 1.5, 800),       # a car ahead
                            box(12, 16, -5, -3, 1.5, 800)])    # a car on the right
    pts = np.concatenate([road, above])
    mask = np.zeros(len(pts), bool)
    mask[:len(road)] = True
    return pts, mask


@pytest.mark.parametrize("tilt", [0.0, 2.0, -5.0])
def test_the_road_plane_is_found_and_only_the_road_is_dropped(tilt):
    pts, road = scan(tilt)
    n, c = fit_ground_plane(pts)
    assert np.degrees(np.arccos(n[2])) == pytest.approx(abs(tilt), abs=0.3)
    assert -c / n[2] == pytest.approx(-1.73, abs=0.03)  # the plane's height under the sensor
    kept = without_ground(pts)
    assert len(kept) == pytest.approx((~road).sum(), rel=0.01)  # walls and cars stay
    assert len(kept) <= (~road).sum() + 0.001 * road.sum()  # and hardly any road


def test_no_road_no_plane_and_the_scan_unchanged():
    pts, road = scan()
    walls = pts[~road]
    walls = walls[walls[:, 1] > 7]  # the wall alone: vertical, no plane within 15 degrees of level
    assert fit_ground_plane(walls) is None
    assert without_ground(walls) is walls
    assert fit_ground_plane(pts[:20]) is None  # too few returns to say

