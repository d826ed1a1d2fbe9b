"""The torch device a config names ("auto", "cpu", "cuda", "cuda:1", ...)."""
from __future__ import annotations

import torch

from afmap_core.errors import ConfigError


def resolve_device(name: str) -> torch.device:
    """"auto" (the first GPU torch sees, else the CPU), "cpu", "cuda" or "cuda:N" -> the
    device; a CUDA device that is not there is a ConfigError saying why torch has none (a
    CPU-only build, or no GPU visible to a CUDA build) or which ones it has."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        device = torch.device(name)
    except (RuntimeError, TypeError):
        raise ConfigError(f"device {name!r}: expected 'auto', 'cpu', 'cuda' or 'cuda:N'") from None
    if device.type == "cpu":
        return device
    if device.type != "cuda":
        raise ConfigError(f"device {name!r}: expected 'auto', 'cpu', 'cuda' or 'cuda:N'")
    if not torch.cuda.is_available():
        if torch.version.cuda is None:
            why = f"this torch ({torch.__version__}) is a CPU-only build; install a CUDA build"
        else:
            why = (f"torch {torch.__version__} (built for CUDA {torch.version.cuda}) finds no "
                   "GPU: check the driver (nvidia-smi) and CUDA_VISIBLE_DEVICES")
        raise ConfigError(f"device {name!r} was asked for but torch sees no CUDA device: {why}; "
                          "or use device 'cpu' (or 'auto', which falls back to it)")
    count = torch.cuda.device_count()
    if device.index is not None and device.index >= count:
        raise ConfigError(f"device {name!r}: torch sees {count} CUDA device"
                          f"{'s' if count != 1 else ''} (cuda:0..cuda:{count - 1})")
    return device


def describe_device(device: torch.device) -> str:
    """The device in words, for a run's log and manifest: 'cuda:0 (NVIDIA H100 80GB HBM3)' or
    'cpu (2 threads)'."""
    if device.type == "cuda":
        index = torch.cuda.current_device() if device.index is None else device.index
        return f"cuda:{index} ({torch.cuda.get_device_name(index)})"
    return f"{device.type} ({torch.get_num_threads()} threads)"
