"""The map made from the shipped network's depth lies on the true surfaces.

A synthetic sequence with ground-truth poses: fusing the network's depth gives
mesh vertices whose median distance to the generator's true static surfaces is
below 0.3 m (the issue's bound; the fusion itself, fed true depth, is checked
to 0.05 m in test_mapping_run.py).
"""
from __future__ import annotations

import json

import numpy as np
import pytest

from configs.run import SHIPPED_CHECKPOINT, RunConfig
from configs.synth import SynthConfig


@pytest.mark.slow
def test_network_depth_map_is_near_the_true_surfaces(tmp_path):
    import open3d as o3d

    from pipeline.data.synth import build_world, generate_sequence
    from pipeline.mapping.mapping_run import MappingRun
    from pipeline.mapping.tsdf import distance_to_surface

    if not SHIPPED_CHECKPOINT.is_file():
        pytest.fail(f"the shipped checkpoint {SHIPPED_CHECKPOINT} is missing")
    synth = SynthConfig(seed=4100, frames=30, width=1241, height=376, lidar=False,
                        cameras=(2,))
    seq = generate_sequence(synth, tmp_path / "data", "00", progress=False)
    cfg = RunConfig.model_validate({"record": {"enabled": False}})
    out = MappingRun(cfg, seq, tmp_path / "run", progress=False).run()
    verts = o3d.t.io.read_triangle_mesh(out.paths["mesh"]).vertex.positions.numpy()
    assert len(verts) > 1000
    dist = distance_to_surface(verts, build_world(synth).static_mesh())
    assert np.median(dist) < 0.3, np.median(dist)
