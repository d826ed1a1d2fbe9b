"""Typed configuration of the AFNet depth network.

`ModelConfig` holds every architectural choice of the network in `afnet/`, with
the defaults of the released KITTI model (the authors' configs/kitti.conf:
ConvNeXt-T, 96 log-spaced depth hypotheses over 1..60 m, 512 regression anchors,
UNet heads with 257 output channels). Presets live beside this file:
`afnet_official.yaml` (the released model) and `afnet_small.yaml` (a CPU-sized
model). Load them with `load(ModelConfig, path)`; errors name the file and
the offending key.
"""
from __future__ import annotations

from pathlib import Path
from typing import ClassVar, Literal

import yaml
from pydantic import BaseModel, ConfigDict, field_validator, model_serializer, model_validator

from afmap_core.errors import ConfigError
from configs.loading import load, validate

PRESET_DIR = Path(__file__).resolve().parent

#: Output stride of both backbones: inputs must be a multiple of it (ConvNeXt-T
#: and MobileNetV2 downsample 32x; the UNet heads downsample the 1/4-res maps 8x).
SIZE_MULTIPLE = 32

#: The network's three depths (afnet.model.DepthResult d_fuse, d_single, d_multi), by the
#: name a run, a report and a config use for each: the adaptive fusion, the single-view
#: branch and the multi-view (cost-volume) branch. `DepthResult.depth(branch)` reads one.
BRANCHES = ("fuse", "single", "multi")

#: The model-config key that held the source-frame baseline before it moved to
#: configs.sources.SourceSelection; checkpoints written then still store it.
LEGACY_SOURCE_KEY = "source_min_baseline"


class ModelConfig(BaseModel):
    """Architecture of the AFNet network (defaults: the released KITTI model).

    Channel widths are configurable so that a CPU-sized model can be chosen by
    measurement; the released checkpoint only fits the defaults with
    ``backbone="convnext_tiny"``.
    """

    CONFIG_NAME: ClassVar[str] = "model config"
    model_config = ConfigDict(extra="forbid", frozen=True)

    backbone: Literal["convnext_tiny", "mobilenet_v2"] = "convnext_tiny"
    #: The model's depth range in metres: where the cost-volume hypotheses and the
    #: anchors lie, so what it can predict at all (not the range an evaluation scores,
    #: DepthProtocol.min_depth/max_depth, nor the one the TSDF fuses, TsdfConfig's).
    min_depth: float = 1.0
    max_depth: float = 60.0
    #: Depth hypotheses of the cost volume (released: nlabel 96).
    num_depth_bins: int = 96
    #: How the hypotheses are spaced over min_depth..max_depth: "log" (the release: the
    #: same relative step everywhere) or "inverse" (uniform in 1/depth: the same parallax
    #: step in pixels, so more planes near, where parallax is large, and fewer far, where a
    #: log step is a fraction of a pixel; afnet.cost_volume.plane_depths).
    depth_planes: Literal["log", "inverse"] = "log"
    #: Log-spaced anchors of the soft-argmax depth regression (released: 512).
    num_anchors: int = 512
    #: Views per sample: the reference plus (num_views - 1) sources (paper: n = 3).
    num_views: int = 3
    #: Channels of the matching feature that builds the cost volume.
    matching_channels: int = 32
    #: Resolution of the matching feature and the cost volume, as the input's 1/n: 4 (the
    #: release: the backbone's finest map) or 2 (twice the parallax per cell; the feature
    #: gains a top-down step onto a small convolutional stem on the image at 1/2, and the
    #: reduced cost is average-pooled to 1/4 for the decoder: afnet.features.MatchingFeatures).
    matching_scale: Literal[4, 2] = 4
    #: Which sources the cost volume's variance takes at a point: "release" (all of them, a
    #: zero where a source's view does not hold the point) or "masked" (only those whose
    #: view does; afnet.cost_volume.masked_variance).
    visibility: Literal["release", "masked"] = "release"
    #: Hidden channels of the 3D convolution that reduces the cost volume to 1 channel.
    cost_reduce_channels: int = 8
    #: Decoder output channels at 1/4, 1/8, 1/16 resolution (released: 64, 128, 256).
    decoder_channels: tuple[int, int, int] = (64, 128, 256)
    #: Hidden channels of the residual feature exchange between the two branches.
    exchange_channels: int = 128
    #: Which branches the residual exchange feeds: "both" (the release: each branch adds a
    #: convolution of [multi, single, backbone] features), or "into_multi" (the single-view
    #: branch sees no multi-view feature, so its depth does not depend on the poses; the
    #: multi-view branch still sees the single-view one's). The weights are the same shape.
    exchange: Literal["both", "into_multi"] = "both"
    #: Width of the UNet heads (channel mode v0: width, width/2, width/4, width/8).
    head_channels: int = 128
    #: Depth-feature channels the UNet heads give to the regressor (one more is the confidence).
    depth_feature_channels: int = 256
    #: Hidden channels of the learned upsampling to input resolution.
    upsample_channels: int = 16
    #: How d_fuse is made: "af" learned module (paper), "guided" the AF module with more
    #: cues (afnet.fusion.GuidedFusion), "rule" parameter-free, "none" (d_fuse = d_multi).
    fusion: Literal["af", "guided", "rule", "none"] = "af"
    #: Hidden channels of the AF module's convolutions.
    fusion_channels: int = 16
    #: AFNet-Pose (the supplementary's pose correction module, afnet.pose_correction): a
    #: PoseNet decoder on the coarsest features predicts each source's relative pose, and
    #: per source the pose (predicted or input) whose single-view warp matches the reference
    #: better (SSIM) goes to the cost volume and the fusion. Needs exchange "into_multi"
    #: (the single-view depth it warps with must not depend on the poses).
    pose_correction: bool = False
    #: Photometric scale (in [0, 1] intensity units) of the warping confidence
    #: exp(-error / scale) used by the rule fusion and by fusion "none".
    photometric_scale: float = 0.1
    #: Working resolution of the data stages (input H, W); each a multiple of 32.
    height: int = 352
    width: int = 1216
    #: Image normalisation of the released code (ImageNet statistics on [0, 1] RGB).
    image_mean: tuple[float, float, float] = (0.485, 0.456, 0.406)
    image_std: tuple[float, float, float] = (0.229, 0.224, 0.225)

    @model_validator(mode="before")
    @classmethod
    def _moved_keys(cls, data):
        if isinstance(data, dict) and LEGACY_SOURCE_KEY in data:
            raise ValueError(f"{LEGACY_SOURCE_KEY} is not part of the model: it is the sampling "
                             "policy sources.min_baseline of the training config "
                             "(depth.sources.min_baseline of a run; a checkpoint keeps its own)")
        return data

    @field_validator("min_depth", "max_depth", "photometric_scale")
    @classmethod
    def _positive_float(cls, value: float, info) -> float:
        if not value > 0 or value != value or value == float("inf"):
            raise ValueError(f"{info.field_name} must be a finite number > 0, got {value}")
        return value

    @field_validator("num_depth_bins", "num_anchors")
    @classmethod
    def _at_least_two(cls, value: int, info) -> int:
        if value < 2:
            raise ValueError(f"{info.field_name} must be >= 2 (log-spaced bins need two ends), got {value}")
        return value

    @field_validator("num_views")
    @classmethod
    def _views(cls, value: int) -> int:
        if value < 2:
            raise ValueError(f"num_views must be >= 2 (a reference and at least one source), got {value}")
        return value

    @field_validator("matching_channels", "cost_reduce_channels", "exchange_channels",
                     "depth_feature_channels", "upsample_channels", "fusion_channels")
    @classmethod
    def _channels(cls, value: int, info) -> int:
        if value < 1:
            raise ValueError(f"{info.field_name} must be >= 1, got {value}")
        return value

    @field_validator("head_channels")
    @classmethod
    def _head(cls, value: int) -> int:
        if value < 8 or value % 8:
            raise ValueError(f"head_channels must be a positive multiple of 8 (the UNet halves it 3 times), got {value}")
        return value

    @field_validator("decoder_channels")
    @classmethod
    def _decoder(cls, value: tuple[int, int, int]) -> tuple[int, int, int]:
        if any(c < 1 for c in value):
            raise ValueError(f"decoder_channels must all be >= 1, got {value}")
        return value

    @field_validator("height", "width")
    @classmethod
    def _size(cls, value: int, info) -> int:
        if value < SIZE_MULTIPLE or value % SIZE_MULTIPLE:
            raise ValueError(f"{info.field_name} must be a positive multiple of {SIZE_MULTIPLE}, got {value}")
        return value

    @field_validator("image_std")
    @classmethod
    def _std(cls, value: tuple[float, float, float]) -> tuple[float, float, float]:
        if any(not s > 0 for s in value):
            raise ValueError(f"image_std must be > 0 per channel, got {value}")
        return value

    @model_validator(mode="after")
    def _depth_range(self) -> "ModelConfig":
        if not self.max_depth > self.min_depth:
            raise ValueError(f"max_depth ({self.max_depth}) must be greater than min_depth ({self.min_depth})")
        if self.pose_correction and self.exchange != "into_multi":
            raise ValueError("pose_correction warps with the single-view depth, which must not "
                             "depend on the poses: it needs exchange 'into_multi'")
        return self

    @model_serializer(mode="wrap")
    def _dump(self, handler):
        """Fields added later are left out while they hold their default, so configs and
        checkpoints written before them dump (and hash) as they did."""
        data = handler(self)
        if not self.pose_correction:
            data.pop("pose_correction", None)
        return data

    @property
    def size_multiple(self) -> int:
        """Input height and width must be multiples of this."""
        return SIZE_MULTIPLE

    # ---- YAML -------------------------------------------------------------
    @classmethod
    def from_dict(cls, data: dict, source: str = "model config") -> "ModelConfig":
        """Validate a plain dict (as stored in our checkpoints); raises ConfigError."""
        return validate(cls, data, source, "model config")

    def to_yaml(self, path: str | Path) -> None:
        """Write the effective config (every field) as YAML."""
        Path(path).write_text(yaml.safe_dump(self.model_dump(mode="json"), sort_keys=False))


def check_inference_size(size: tuple[int, int], multiple: int) -> tuple[int, int]:
    """`size` (width, height) in pixels, as asked for with --size, when the network takes it
    (both multiples of `multiple`, the model's `size_multiple`); ConfigError otherwise."""
    w, h = size
    if w < multiple or h < multiple or w % multiple or h % multiple:
        raise ConfigError(f"--size {w}x{h}: the network takes sizes that are multiples of "
                          f"{multiple}, e.g. 320x96, 640x192, 1216x352")
    return size


def load_preset(name: str) -> ModelConfig:
    """Load a preset shipped beside this module: "official" or "small"."""
    path = PRESET_DIR / f"afnet_{name}.yaml"
    if not path.exists():
        known = sorted(p.stem.removeprefix("afnet_") for p in PRESET_DIR.glob("afnet_*.yaml"))
        raise ConfigError(f"{path}: no model preset named {name!r}; known presets: {known}")
    return load(ModelConfig, path)


def tiny_model_options() -> dict:
    """The ModelConfig fields of a small AFNet for the tests and benchmarks of the stages
    around the network (tests/conftest.py's TINY_MODEL, benchmarks/kill_resume.py): with
    random weights, their plumbing does not depend on how good the depth is, and it keeps them
    to seconds. A new dict at each call. (afnet.synthetic.tiny_config is a narrower one for
    the network's own forward-pass checks; this one is kept here, beside the config and
    without torch, because tests/conftest.py must not load torch before pytest_configure.)"""
    return {
        "backbone": "mobilenet_v2", "num_depth_bins": 16, "num_anchors": 32,
        "matching_channels": 8, "decoder_channels": [16, 32, 64], "exchange_channels": 16,
        "head_channels": 16, "depth_feature_channels": 16, "upsample_channels": 8,
        "fusion": "af", "height": 64, "width": 224,
    }
