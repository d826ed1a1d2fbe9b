"""Typed configuration of `afmap noise-bench` (the paper's synthetic pose-noise benchmark)."""
from __future__ import annotations

from typing import ClassVar, Literal

from pydantic import BaseModel, ConfigDict, Field

from configs.run import DepthStageConfig


class NoiseBenchConfig(BaseModel):
    """The network that is benchmarked and how its frames are scored."""

    CONFIG_NAME: ClassVar[str] = "noise-bench config"
    model_config = ConfigDict(extra="forbid")
    depth: DepthStageConfig = Field(default_factory=DepthStageConfig,
                                    description="the network and its camera, as in a run config")
    protocol: Literal["afnet", "kitti"] = "afnet"
    every: int = Field(1, ge=1, description="use every N-th frame")
    seed: int = Field(0, ge=0, description="seed of the +delta / -delta halves")
    compare_pose_correction: bool = Field(True, description=(
        "with an AFNet-Pose checkpoint (model.pose_correction), also run the benchmark with "
        "its pose correction module off, the paper's AFNet row beside AFNet-Pose"))
