"""`kiss-icp`: LiDAR odometry on the velodyne scans with the kiss-icp library.

kiss-icp estimates `T_velo0_velo_i` (the first scan's frame is its world); with
`Tr = T_cam0_velo` the camera trajectory is
`T_w_cam0_i = Tr @ T_velo0_velo_i @ inv(Tr)`, so cam0 of frame 0 is the world as
everywhere else. The library's own KITTI pipeline is not used (it crashes on
numpy >= 2.4 when writing results); only its `KissICP` object. With `ground: drop` the
road's returns are left out of each scan before it is registered
(slam_adapters/lidar_ground.py); with `ground: split` the scan is registered with and without
them and each registration gives the part of the pose it holds (slam_adapters/split_odometry.py).
"""
from __future__ import annotations

from typing import Iterator

import numpy as np

from afmap_core.errors import DataError
from afmap_core.kitti import KittiSequence
from afmap_core.kitti_raw import KittiRawDrive, lidar_folder
from afmap_core.threads import cpu_threads
from configs.poses import KissIcpSourceConfig
from slam_adapters.base import PoseEstimate, PoseSource
from slam_adapters.lidar_ground import without_ground
from slam_adapters.rotations import invert
from slam_adapters.split_odometry import SplitOdometry
from slam_adapters.trajectory import PoseStatus


class KissIcpSource(PoseSource):
    name = "kiss-icp"
    metric = True

    def __init__(self, cfg: KissIcpSourceConfig):
        self.cfg = cfg
        self._info: dict = {}

    def check(self, seq: KittiSequence) -> None:
        folder = lidar_folder(seq)
        if not folder.is_dir():
            rel = folder.relative_to(seq.path).as_posix()
            raise DataError(f"pose source 'kiss-icp' needs LiDAR scans but sequence {seq.name} has "
                            f"no {rel}/ folder (expected {folder}/<frame>.bin, one "
                            "N x 4 float32 scan per frame)", folder)
        if not seq.calib.has_lidar:
            if isinstance(seq, KittiRawDrive):
                seq.require_lidar()  # names the missing calib_velo_to_cam.txt
            raise DataError(f"pose source 'kiss-icp' needs the LiDAR-to-camera extrinsic but "
                            f"{seq.calib.path} has no 'Tr:' line (T_cam0_velo, 12 numbers)",
                            seq.calib.path)

    def _kiss_config(self):
        from kiss_icp.config import KISSConfig

        c = self.cfg
        cfg = KISSConfig()
        cfg.data.max_range = c.max_range_m
        cfg.data.min_range = c.min_range_m
        cfg.data.deskew = c.deskew
        cfg.mapping.voxel_size = c.voxel_size_m or c.max_range_m / 100.0
        cfg.registration.max_num_threads = c.max_threads or cpu_threads()
        return cfg

    def _stream(self, seq: KittiSequence) -> Iterator[PoseEstimate]:
        from kiss_icp.kiss_icp import KissICP
        from kiss_icp.pybind import kiss_icp_pybind

        split = self.cfg.ground == "split"
        odometry = (SplitOdometry(self._kiss_config(), self.cfg.ground_margin_m) if split
                    else KissICP(self._kiss_config()))
        Tr = seq.calib.T_cam0_velo
        Tr_inv = invert(Tr)
        lost = 0
        no_stamps = np.zeros(0)
        for i in range(len(seq)):
            points = seq.scan(i)[:, :3].astype(np.float64)
            status = PoseStatus.TRACKED
            if len(points) < self.cfg.min_points:
                # Too few returns to register: predict with kiss-icp's own constant velocity
                # and leave its map untouched.
                T_velo = odometry.last_pose @ odometry.last_delta
                odometry.last_pose = T_velo
                status = PoseStatus.LOST
                lost += 1
            else:
                if self.cfg.kitti_scan_correction:
                    points = np.asarray(kiss_icp_pybind._correct_kitti_scan(
                        kiss_icp_pybind._Vector3dVector(points)))
                if split:
                    odometry.register(points, seed=i)
                else:
                    if self.cfg.ground == "drop":
                        points = without_ground(points, self.cfg.ground_margin_m, seed=i)
                    odometry.register_frame(points, no_stamps)
                T_velo = odometry.last_pose
                if lost:
                    status = PoseStatus.RECOVERED
                    lost = 0
            yield PoseEstimate(i, float(seq.times[i]), Tr @ T_velo @ Tr_inv, status)
