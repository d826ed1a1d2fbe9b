"""The depth stage of a mapping run: the one windowed depth estimator under its old name.

`DepthStage` is `afnet.sequence.SequenceDepthEstimator` (random access, `estimate(t)`,
and streaming, `run(frames)`, over one feature cache), whose depth of a frame is an
`afnet.model.DepthResult` of (H, W) numpy arrays (`DepthResult.frame`; the old
`DepthFrame`). `pipeline.mapping.mapping_run` still imports `DepthStage` from here (and
its STAGE_CODE names this file); everything else imports the estimator from `afnet`.
"""
from __future__ import annotations

from afnet.sequence import SequenceDepthEstimator as DepthStage

__all__ = ["DepthStage"]
