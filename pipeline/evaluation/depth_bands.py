"""Depth scored per ground-truth depth band, under the pose settings of the probes.

A depth map and its ground truth cross this boundary as (H, W) float arrays in metres at
the same size (0 or less: no prediction / no ground truth); the figures are plain floats.
`band_metrics` scores one frame, `mean_bands` averages frames, `bands_markdown` prints a
{setting: {read-out: bands}} result; SETTINGS are the pose settings scored (true poses,
pose noise delta 0.05, ID: afnet.pose_noise.apply_setting).
"""
from __future__ import annotations

import numpy as np

#: Ground-truth depth bands, metres: [lo, hi).
BANDS = ((1, 5), (5, 10), (10, 20), (20, 40), (40, 80))
#: The pose settings of afnet.pose_noise.apply_setting that the probes score.
SETTINGS = ("0", "0.05", "ID")
#: Every band's name, the whole range (1..80 m) first.
BAND_NAMES = ["1-80"] + [f"{lo}-{hi}" for lo, hi in BANDS]


def band_metrics(pred: np.ndarray, gt: np.ndarray) -> dict[str, dict[str, float]]:
    """AbsRel and delta < 1.25 per depth band of the ground truth (and 'all', 1..80 m)."""
    out = {}
    for lo, hi in ((1, 80),) + BANDS:
        m = (gt >= lo) & (gt < hi) & (pred > 0)
        if m.sum() == 0:
            continue
        p, g = pred[m], gt[m]
        ratio = np.maximum(p / g, g / p)
        out[f"{lo}-{hi}"] = {"abs_rel": float(np.mean(np.abs(p - g) / g)), "a1": float(np.mean(ratio < 1.25)),
                             "pixels": int(m.sum())}
    return out


def mean_bands(per_frame: list[dict]) -> dict[str, dict[str, float]]:
    """Per band: AbsRel and a1 averaged over the frames that have pixels in it."""
    out = {}
    for band in BAND_NAMES:
        ms = [m[band] for m in per_frame if band in m]
        if ms:
            out[band] = {k: float(np.mean([m[k] for m in ms])) for k in ("abs_rel", "a1")}
            out[band]["frames"] = len(ms)
    return out


def bands_markdown(result: dict) -> str:
    """{setting: {read-out: mean_bands}} -> one Markdown table per setting."""
    lines = []
    for s, by in result.items():
        lines.append(f"\nSetting {s} (AbsRel / delta<1.25 per ground-truth depth band, m):\n")
        lines.append("| depth from | " + " | ".join(BAND_NAMES) + " |")
        lines.append("|---|" + "---|" * len(BAND_NAMES))
        for name, b in by.items():
            cells = [f"{b[k]['abs_rel']:.3f} / {b[k]['a1']:.2f}" if k in b else "-" for k in BAND_NAMES]
            lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines)
