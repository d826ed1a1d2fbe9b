"""Synthetic KITTI-layout sequences: a procedural street, rendered with open3d raycasting
(embreex where open3d is missing: pipeline.data.synth.raycast).

The public API for the other stages:

- `generate_sequence(cfg, out_root, name="00", progress=True) -> KittiSequence`
  writes a sequence in the exact KITTI odometry layout, plus the ground truth
  KITTI lacks (dense depth and dynamic masks for cams 2/3) and `synth.json`.
- `build_world(cfg) -> World`: the same world without rendering it.
  `World.static_mesh()` is the true static geometry as an open3d tensor
  TriangleMesh in the sequence's world frame (cam0 of frame 0);
  `World.dynamic_poses(frame)` / `World.dynamic_mesh(frame)` the moving cars;
  `World.poses()` the ground-truth `T_w_cam0`.
- `Renderer(world).render(frame) -> SensorFrame` renders one frame in memory.

Configuration: `configs.synth.SynthConfig` (YAML: `configs/synth_*.yaml`).
"""
from __future__ import annotations

from configs.synth import SynthConfig
from pipeline.data.synth import render
from pipeline.data.synth.generate import VERSION, check_target, generate_sequence, synth_record
from pipeline.data.synth.world import MovingCar, World, build_world


def __getattr__(name):
    # The renderer pulls in open3d's raycasting; load it only when asked for.
    if name in ("Renderer", "SensorFrame"):
        return getattr(render, name)
    raise AttributeError(name)


__all__ = ["SynthConfig", "generate_sequence", "build_world", "World",
           "MovingCar", "Renderer", "SensorFrame", "check_target", "synth_record", "VERSION"]
