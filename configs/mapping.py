"""Typed configuration of the fusion stage (TSDF map)."""
from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field, model_validator


#: Keys renamed so that every depth range reads min_depth/max_depth (docs/conventions.md):
#: old name -> new name, still read from older run configs.
RENAMED_KEYS = {"depth_min": "min_depth", "depth_max": "max_depth"}


class TsdfConfig(BaseModel):
    """open3d VoxelBlockGrid settings. Units: metres.

    min_depth..max_depth is the fusion's depth range: depths outside it are not fused.
    It is neither the network's range (ModelConfig.min_depth/max_depth) nor the range
    the evaluation scores (DepthProtocol.min_depth/max_depth)."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)  # NaN: "a finite number"

    voxel_size: float = Field(0.1, gt=0.0, le=2.0, description="voxel edge length (m)")
    trunc_voxels: float = Field(4.0, gt=0.5, le=50.0,
                                description="truncation distance in voxels")
    min_depth: float = Field(1.0, ge=0.0, description="depths below this are not fused (m)")
    # 15 m by measurement: with the shipped 320x96 network, mesh vertices lie a median
    # 0.056 m from the true surfaces when fusing up to 15 m, 0.40 m up to 20 m (far
    # depth errors grow with distance at that resolution).
    max_depth: float = Field(15.0, gt=0.0, description="depths beyond this are not fused (m)")
    block_resolution: int = Field(8, ge=4, le=32)
    # The hash map's first capacity: open3d allocates and touches it when the map is built
    # (9.8 kB a block: 587 MB for 60000), and rehashes to a larger one when the frames need
    # more blocks (the same voxels: map.ply holds the same points, in another order). 4000
    # holds the demo's 60 frames (2697 blocks); 300 frames of a street grow it three times.
    # On a GPU the map starts at 60000 or more (pipeline.mapping.tsdf.CUDA_BLOCK_COUNT).
    block_count: int = Field(4000, ge=1000, description="the hash map's first capacity in "
                             "blocks (it grows when the map needs more)")
    weight_threshold: float = Field(1.5, ge=0.0,
                                    description="voxels seen fewer times are not extracted")
    min_confidence: float = Field(0.0, ge=0.0, le=1.0,
                                  description="pixels with fused confidence below are masked")
    exclude_dynamic: bool = Field(True, description="skip dynamic pixels when a mask exists")
    device: str = Field("auto", description="'auto' (CUDA when present), 'CPU:0' or 'CUDA:0'")

    @model_validator(mode="before")
    @classmethod
    def _renamed(cls, data):
        if isinstance(data, dict) and any(old in data for old in RENAMED_KEYS):
            data = dict(data)
            for old, new in RENAMED_KEYS.items():
                if old in data:
                    if new in data:
                        raise ValueError(f"{old} is the old name of {new}; give {new} only")
                    data[new] = data.pop(old)
        return data

    @model_validator(mode="after")
    def _range(self) -> "TsdfConfig":
        if self.max_depth <= self.min_depth:
            raise ValueError(f"max_depth ({self.max_depth}) must exceed min_depth "
                             f"({self.min_depth})")
        return self
