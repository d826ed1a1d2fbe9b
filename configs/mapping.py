"""Typed configuration of the fusion stage (TSDF map)."""
from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field, model_validator


class TsdfConfig(BaseModel):
    """open3d VoxelBlockGrid settings. Units: metres."""

    model_config = ConfigDict(extra="forbid")

    voxel_size: float = Field(0.1, gt=0.0, le=2.0, description="voxel edge length (m)")
    trunc_voxels: float = Field(4.0, gt=0.5, le=50.0,
                                description="truncation distance in voxels")
    depth_min: float = Field(1.0, ge=0.0, description="depths below this are not fused (m)")
    # 15 m by measurement: with the shipped 320x96 network, mesh vertices lie a median
    # 0.056 m from the true surfaces when fusing up to 15 m, 0.40 m up to 20 m (far
    # depth errors grow with distance at that resolution).
    depth_max: float = Field(15.0, gt=0.0, description="depths beyond this are not fused (m)")
    block_resolution: int = Field(8, ge=4, le=32)
    block_count: int = Field(60000, ge=1000, description="hash map capacity in blocks")
    weight_threshold: float = Field(1.5, ge=0.0,
                                    description="voxels seen fewer times are not extracted")
    min_confidence: float = Field(0.0, ge=0.0, le=1.0,
                                  description="pixels with fused confidence below are masked")
    exclude_dynamic: bool = Field(True, description="skip dynamic pixels when a mask exists")
    device: str = Field("auto", description="'auto' (CUDA when present), 'CPU:0' or 'CUDA:0'")

    @model_validator(mode="after")
    def _range(self) -> "TsdfConfig":
        if self.depth_max <= self.depth_min:
            raise ValueError(f"depth_max ({self.depth_max}) must exceed depth_min "
                             f"({self.depth_min})")
        return self
