"""A mapping run with the authors' released checkpoint (its pinned stand-in).

The release has no AF module, so the run uses the parameter-free rule fusion;
the network runs at the released configuration's 352x1216.
"""
from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest
import torch

from configs.run import RunConfig
from configs.synth import SynthConfig
from tests.conftest import require_shared

#: Minutes-scale module: left out of the fast tier (`make test-fast`).
pytestmark = pytest.mark.slow


def test_run_with_released_checkpoint_uses_rule_fusion(tmp_path):
    ref = require_shared("reference", "afnet_official")
    spec = importlib.util.spec_from_file_location("fill_weights", ref / "fill_weights.py")
    fill = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(fill)
    ckpt = tmp_path / "model_kitti.pth"
    torch.save(fill.official_state_dict(), ckpt)

    from pipeline.data.synth import generate_sequence
    from afnet.checkpoint import load_depth_model
    from pipeline.mapping.mapping_run import MappingRun

    cfg = RunConfig.model_validate({"depth": {"checkpoint": str(ckpt)},
                                    "record": {"enabled": False}})
    model = load_depth_model(cfg.depth, torch.device("cpu"))
    assert model.config.fusion == "rule" and model.config.backbone == "convnext_tiny"
    seq = generate_sequence(SynthConfig(seed=8, frames=3, width=1241, height=376, lidar=False,
                                        cameras=(2,)), tmp_path / "data", "00", progress=False)
    out = MappingRun(cfg, seq, tmp_path / "run", progress=False).run()
    m = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert m["depth"]["fuse"]["frames"] == 3
    manifest = json.loads((tmp_path / "run" / "manifest.json").read_text())
    from afmap_core.provenance import file_sha256
    assert manifest["checkpoint_sha256"] == file_sha256(ckpt)
    assert out.frames == 3 and Path(out.paths["mesh"]).is_file() and Path(out.paths["map"]).is_file()
