"""AFNet depth network: single-view + multi-view depth with adaptive fusion (see README.md here)."""
from .checkpoint import load_checkpoint, load_official_checkpoint, save_checkpoint
from .loss import LossTerms, afnet_loss
from .model import AFNet, DepthResult, normalize_image
from .sequence import SequenceDepthEstimator, select_sources, window_indices

__all__ = [
    "AFNet", "DepthResult", "LossTerms", "SequenceDepthEstimator", "afnet_loss", "load_checkpoint",
    "load_official_checkpoint", "normalize_image", "save_checkpoint", "select_sources",
    "window_indices",
]
