"""kiss-icp on the real KITTI raw excerpt in ../shared (56 front-half scans in stop-and-go
traffic, no ground-truth poses), against the camera + LiDAR reference
(pipeline/evaluation/lidar_reference.py): the road's rings pull the library's own
registration short there; the default `ground: split` does not."""
from __future__ import annotations

import numpy as np
import pytest

from tests.conftest import require_shared

DRIVE = ("data", "kitti_raw", "2011_09_26", "2011_09_26_drive_0000_sync")


def path_length(poses: np.ndarray) -> float:
    return float(np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=1).sum())


@pytest.fixture(scope="module")
def drive():
    from pipeline.data.sequence_spec import open_sequence

    return open_sequence(str(require_shared(*DRIVE)), progress=False)


@pytest.fixture(scope="module")
def reference(drive) -> float:
    from pipeline.evaluation.lidar_reference import lidar_pnp_reference

    return path_length(lidar_pnp_reference(drive))  # measured 8.02 m


def test_the_default_kiss_icp_path_agrees_with_camera_and_lidar(drive, reference):
    from slam_adapters.registry import get_pose_source
    from slam_adapters.trajectory import PoseStatus

    traj = get_pose_source("kiss-icp").estimate(drive, progress=False)
    assert traj.count(PoseStatus.TRACKED) == len(drive)
    assert path_length(traj.poses) == pytest.approx(reference, rel=0.05)  # measured 7.86 m, -2.0 %


def test_kiss_icp_with_the_road_registered_as_it_is_comes_out_short(drive, reference):
    # What `ground: split` is for: kiss-icp's own way, 6.07 m (-24 %).
    from slam_adapters.registry import get_pose_source

    traj = get_pose_source("kiss-icp", ground="keep").estimate(drive, progress=False)
    assert path_length(traj.poses) < 0.85 * reference
