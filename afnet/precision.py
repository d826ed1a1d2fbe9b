"""The precision the network infers in: fp32, or torch.autocast in bf16 or fp16.

`inference_precision(device, precision)` is the context `SequenceDepthEstimator` runs the
network in. bf16 works on the CPU and on CUDA, fp16 on CUDA only (the CPU's fp16 kernels are
few and slow). Under autocast the convolutions and matrix products run in the lower
precision; the cost volume's float64 poses and every output's float32 copy stay as they are
(`DepthResult.frame`). Depth differs from fp32 by what the lower precision costs: on the CPU
in bf16 tests/test_inference_precision.py states and checks it.
"""
from __future__ import annotations

import contextlib

import torch

from afmap_core.errors import ConfigError

#: The precisions by name, and the autocast dtype of each (None: no autocast).
PRECISIONS = {"fp32": None, "bf16": torch.bfloat16, "fp16": torch.float16}


def inference_precision(device: torch.device, precision: str = "fp32"):
    """A context manager: torch.autocast on `device` in `precision`'s dtype, nothing for fp32.
    ConfigError for an unknown precision, and for fp16 on the CPU."""
    if precision not in PRECISIONS:
        raise ConfigError(f"precision {precision!r}: expected one of {', '.join(PRECISIONS)}")
    dtype = PRECISIONS[precision]
    if dtype is None:
        return contextlib.nullcontext()
    if dtype == torch.float16 and device.type != "cuda":
        raise ConfigError(f"precision 'fp16' needs a CUDA device (this runs on {device}); on the "
                          "CPU use 'bf16'")
    return torch.autocast(device.type, dtype=dtype)
