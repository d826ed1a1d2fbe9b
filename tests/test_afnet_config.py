"""ModelConfig: released defaults, presets, and clear rejection of impossible values."""
from __future__ import annotations

import pytest
from pydantic import ValidationError

from afmap_core.errors import ConfigError
from configs.loading import load
from configs.model import ModelConfig, load_preset


def test_defaults_are_the_released_model():
    c = ModelConfig()
    assert (c.backbone, c.min_depth, c.max_depth, c.num_depth_bins, c.num_anchors) == ("convnext_tiny", 1.0, 60.0, 96, 512)
    assert c.size_multiple == 32


def test_presets_load():
    official = load_preset("official")
    assert official == ModelConfig(fusion="rule")
    small = load_preset("small")
    assert small.backbone == "mobilenet_v2" and small.fusion == "af"
    with pytest.raises(ConfigError, match="known presets"):
        load_preset("huge")


@pytest.mark.parametrize("bad, message", [
    ({"min_depth": 10.0, "max_depth": 5.0}, "greater than min_depth"),
    ({"min_depth": 0.0}, "min_depth"),
    ({"num_depth_bins": 1}, "num_depth_bins"),
    ({"height": 350}, "multiple of 32"),
    ({"backbone": "resnet50"}, "backbone"),
    ({"fusion": "average"}, "fusion"),
    ({"head_channels": 12}, "multiple of 8"),
    ({"image_std": (0.2, 0.0, 0.2)}, "image_std"),
    ({"num_view": 3}, "num_view"),  # unknown key (typo) is rejected, not ignored
])
def test_impossible_values_rejected(bad, message):
    with pytest.raises(ValidationError, match=message):
        ModelConfig(**bad)
    with pytest.raises(ConfigError, match=message):
        ModelConfig.from_dict(bad)


def test_yaml_errors_name_the_file(tmp_path):
    path = tmp_path / "m.yaml"
    path.write_text("backbone: convnext_tiny\nmax_depth: -3\n")
    with pytest.raises(ConfigError, match=r"m\.yaml.*max_depth"):
        load(ModelConfig, path)
    with pytest.raises(ConfigError, match="not found"):
        load(ModelConfig, tmp_path / "absent.yaml")


def test_yaml_round_trip(tmp_path):
    c = ModelConfig(backbone="mobilenet_v2", num_anchors=128, decoder_channels=(32, 64, 128))
    c.to_yaml(tmp_path / "c.yaml")
    assert load(ModelConfig, tmp_path / "c.yaml") == c
