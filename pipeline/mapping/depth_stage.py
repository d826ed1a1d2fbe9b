"""The depth stage of a mapping run: the one windowed depth estimator under its old names.

`DepthStage` is `afnet.sequence.SequenceDepthEstimator` (random access, `estimate(t)`,
and streaming, `run(frames)`, over one feature cache) and `DepthFrame` is
`afnet.model.DepthResult` (one frame as (H, W) numpy arrays, `DepthResult.frame`).
`pipeline.mapping.mapping_run` still imports `DepthStage` from here (and its STAGE_CODE
names this file); new code imports the estimator and the result from `afnet`.
"""
from __future__ import annotations

from afnet.model import DepthResult as DepthFrame
from afnet.sequence import SequenceDepthEstimator as DepthStage

__all__ = ["DepthFrame", "DepthStage"]
