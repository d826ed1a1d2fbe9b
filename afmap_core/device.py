"""The torch device a config names ("auto", "cpu", "cuda", "cuda:1", ...)."""
from __future__ import annotations

import torch

from afmap_core.errors import ConfigError


def resolve_device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise ConfigError("device 'cuda' was asked for but torch sees no CUDA device")
    return torch.device(name)
