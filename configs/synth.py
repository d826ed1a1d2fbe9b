"""Configuration of the synthetic KITTI-layout sequence generator (`pipeline.data.synth`).

Typed, with defaults in code, loaded from and dumped to YAML (see
`configs/synth_*.yaml`). Every field that changes what is generated is recorded
in the sequence's `synth.json`, so a folder can tell which sequence it holds.

Sizes: images are `width x height` pixels; the intrinsics are KITTI's
(fx = 718.856 at 1241 x 376) scaled to that size, so a smaller image sees the
same field of view.
"""
from __future__ import annotations

from typing import ClassVar

import yaml
from pydantic import (BaseModel, ConfigDict, Field, field_validator,
                      model_serializer, model_validator)

from afmap_core.errors import ConfigError
from configs.loading import validate

MIN_SIDE, MAX_SIDE = 16, 4096
KITTI_SIZE = (1241, 376)


class ScannerConfig(BaseModel):
    """The spinning 64-beam LiDAR (HDL-64E-like: vertical FoV +2 .. -24.8 deg)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    beams: int = Field(64, ge=8, le=128, description="lasers, spread over +2 .. -24.8 deg")
    columns: int = Field(2048, ge=256, le=8192, description="firings per revolution")
    max_range: float = Field(100.0, ge=10.0, le=200.0, description="points beyond are dropped (m)")
    min_range: float = Field(1.0, ge=0.0, le=10.0, description="points nearer are dropped (m)")
    range_noise: float = Field(0.01, ge=0.0, le=0.2, description="range noise std (m)")


class WorldConfig(BaseModel):
    """What the procedural street holds and how the ego car drives through it."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    parked_cars: float = Field(0.6, ge=0.0, le=1.0, description="fraction of parking slots taken")
    trees: float = Field(0.5, ge=0.0, le=1.0, description="fraction of tree slots planted")
    low_texture: float = Field(0.2, ge=0.0, le=1.0,
                               description="fraction of facades that are blank walls")
    max_speed: float = Field(11.0, ge=2.0, le=40.0, description="ego cruise speed cap (m/s)")
    stop: bool = Field(True, description="the ego comes to a full stop once (>= 8 frames)")
    # Options added later (configs/synth_highway.yaml, synth_traffic.yaml): at their
    # defaults they draw nothing and are left out of dumps (`_LATER`), so the default
    # world's files, synth.json and cache keys stay what they were.
    cruise_min: float = Field(0.55, ge=0.1, le=1.0, description="lowest cruise speed, as a "
                              "fraction of max_speed (cruise speeds are drawn in [this, 1])")
    curve_radius_m: tuple[float, float] = Field((30.0, 90.0), description="radius range of the "
                                                "road's arcs (m); a highway's are 400+")
    building_setback_m: float = Field(0.0, ge=0.0, le=200.0, description="extra distance of "
                                      "buildings from the pavement (m): far scenery only")
    furniture: bool = Field(True, description="street lights, trees, signs and clutter on the "
                            "pavements; false leaves them bare")
    pace_cars: int = Field(0, ge=0, le=16, description="cars keeping pace with the ego, ahead "
                           "in its lane and beside it, 4-40 m away, surging back and forth by "
                           "up to a few metres (traffic that fills the view)")

    @field_validator("curve_radius_m")
    @classmethod
    def _radii(cls, v: tuple[float, float]) -> tuple[float, float]:
        if not 10.0 <= v[0] <= v[1] <= 5000.0:
            raise ValueError(f"curve radii {list(v)}: expected [low, high] with 10 <= low <= "
                             "high <= 5000 m")
        return v

    @model_serializer(mode="wrap")
    def _dump(self, handler):
        data = handler(self)
        for name in _LATER:
            if name in data and getattr(self, name) == type(self).model_fields[name].default:
                del data[name]
        return data


_LATER = ("cruise_min", "curve_radius_m", "building_setback_m", "furniture", "pace_cars")


class SynthConfig(BaseModel):
    """One synthetic sequence: the seed and everything else that shapes its files."""

    CONFIG_NAME: ClassVar[str] = "synth config"
    model_config = ConfigDict(extra="forbid", frozen=True)

    seed: int = Field(0, ge=0, le=2**31 - 1)
    frames: int = Field(200, description="frames at `fps` (KITTI: 10 Hz)")
    width: int = KITTI_SIZE[0]
    height: int = KITTI_SIZE[1]
    fps: float = Field(10.0, gt=0.0, le=100.0)
    cameras: tuple[int, ...] = Field((0, 1, 2, 3),
                                     description="0/1 grey, 2/3 colour (KITTI's rig)")
    lidar: bool = True
    moving_cars: int = Field(8, ge=0, le=64, description="cars that drive along the road")
    dense_depth: bool = Field(True, description="depth_2/3 ground truth for colour cameras")
    dynamic_masks: bool = Field(True, description="dynamic_2/3 masks for colour cameras")
    exposure_jitter: float = Field(0.08, ge=0.0, le=0.5,
                                   description="relative exposure change between frames")
    scanner: ScannerConfig = ScannerConfig()
    world: WorldConfig = WorldConfig()

    @field_validator("frames")
    @classmethod
    def _frames(cls, v: int) -> int:
        if v < 1:
            raise ValueError(f"frames must be a positive count; got {v}")
        if v > 100_000:
            raise ValueError(f"frames {v} is more than the generator supports (100000)")
        return v

    @field_validator("width", "height")
    @classmethod
    def _side(cls, v: int, info) -> int:
        if not MIN_SIDE <= v <= MAX_SIDE:
            raise ValueError(f"image {info.field_name} {v} is impossible; expected "
                             f"{MIN_SIDE}..{MAX_SIDE} pixels (KITTI is 1241x376)")
        return v

    @field_validator("cameras")
    @classmethod
    def _cameras(cls, v: tuple[int, ...]) -> tuple[int, ...]:
        bad = [c for c in v if c not in (0, 1, 2, 3)]
        if bad:
            raise ValueError(f"cameras {bad} do not exist; KITTI's rig has cameras 0, 1 (grey) "
                             "and 2, 3 (colour)")
        if len(set(v)) != len(v):
            raise ValueError(f"cameras {list(v)} names a camera twice")
        return tuple(sorted(v))

    @model_validator(mode="after")
    def _some_sensor(self) -> "SynthConfig":
        if not self.cameras and not self.lidar:
            raise ValueError("no sensor to render: give at least one camera or turn the lidar on")
        return self

    @property
    def size(self) -> tuple[int, int]:
        """(width, height) in pixels."""
        return self.width, self.height

    @property
    def colour_cameras(self) -> tuple[int, ...]:
        return tuple(c for c in self.cameras if c in (2, 3))


def parse_size(text: str) -> tuple[int, int]:
    """'1241x376' -> (1241, 376); ConfigError for anything else."""
    parts = text.lower().split("x")
    if len(parts) != 2 or not all(p.strip().isdigit() for p in parts):
        raise ConfigError(f"size {text!r} does not parse; expected WIDTHxHEIGHT, e.g. 1241x376")
    return int(parts[0]), int(parts[1])


def make_synth_config(data: dict, source: str = "synth config") -> SynthConfig:
    """SynthConfig from a mapping; ConfigError naming `source` and each bad key otherwise."""
    return validate(SynthConfig, data, source, "synth config")


def synth_config_to_yaml(cfg: SynthConfig) -> str:
    return yaml.safe_dump(cfg.model_dump(mode="json"), sort_keys=False)
