"""The held-out synthetic worlds of the checkpoint scripts (scripts/evaluate_candidate.py,
scripts/ship_checkpoint.py, scripts/compare_checkpoints.py): seeds never used in training,
generated at the model's size.
"""
from __future__ import annotations

from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def heldout_sequences(model_cfg, seeds=(4000, 4001), frames: int = 40, cache_prefix: str = "heldout"):
    """Synthetic worlds `seeds` at the model's size (camera 2 only), cached under
    cache/synth/<cache_prefix><seed>_f<frames>."""
    from configs.synth import SynthConfig
    from pipeline.data.synth import generate_sequence

    return [generate_sequence(SynthConfig(seed=s, frames=frames, width=model_cfg.width,
                                          height=model_cfg.height, cameras=(2,), lidar=False),
                              REPO / "cache" / "synth" / f"{cache_prefix}{s}_f{frames}", "00",
                              progress=False)
            for s in seeds]
