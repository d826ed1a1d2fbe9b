"""Which frames are the sources of a reference frame's window: a sampling policy.

The network takes any window (reference + num_views - 1 sources); which frames those
are is chosen outside it (`afnet.sequence.select_sources`), the same way in training
(`TrainConfig.sources`) and in use (`DepthStageConfig.sources`, by default the policy
the checkpoint was trained with, which it stores beside its model config).
"""
from __future__ import annotations

import math

from pydantic import BaseModel, ConfigDict, Field, field_validator


class SourceSelection(BaseModel):
    """How a window's source frames are chosen (defaults: the paper's adjacent frames)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    min_baseline: float = Field(0.0, description=(
        "the sources are the nearest frames on each side of the reference whose camera "
        "centre is at least this many metres from the reference's; 0 = the adjacent "
        "frames (the paper's windows). With a baseline the cost volume keeps its parallax "
        "when the car slows down or stands still"))

    @field_validator("min_baseline")
    @classmethod
    def _baseline(cls, value: float) -> float:
        if not (math.isfinite(value) and value >= 0):
            raise ValueError(f"must be a finite number of metres >= 0, got {value}")
        return value
