"""Pose sources and trajectory metrics.

What the other stages use:

- `get_pose_source(spec, **options) -> PoseSource` (`registry`): spec `gt`, `orb-stereo`,
  `orb-mono`, `kiss-icp` or `file:PATH`; options are the fields of the source's model in
  `configs.poses`.
- `PoseSource.stream(seq)` yields one `PoseEstimate(index, time, T_w_cam0, status)` per
  frame in order; `PoseSource.estimate(seq, progress=True) -> Trajectory` collects them.
- `Trajectory` (`trajectory`): poses (N, 4, 4) `T_w_cam0`, per-frame `PoseStatus`
  (TRACKED, RECOVERED, INTERPOLATED, LOST), times, source, metric; KITTI / TUM / status
  files.
- `metrics`: `umeyama`, `align_poses`, `ate`, `rpe`, `kitti_segment_errors`, `drift`, and
  `evaluate(traj, gt_poses) -> dict` with all of them.
"""
from slam_adapters.base import PoseEstimate, PoseSource
from slam_adapters.registry import available_sources, get_pose_source
from slam_adapters.trajectory import PoseStatus, Trajectory

__all__ = ["PoseEstimate", "PoseSource", "PoseStatus", "Trajectory", "available_sources",
           "get_pose_source"]
