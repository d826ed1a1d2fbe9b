"""Frame windows: which source frames go with each reference frame.

../shared/DESIGN.md: reference t with sources t-1 and t+1 by default; at the
ends of a sequence the two nearest frames on one side. With `offsets` = (k,)
the sources are t-k and t+k.
"""
from __future__ import annotations


def source_frames(t: int, n_frames: int, num_sources: int = 2, step: int = 1) -> list[int]:
    """Indices of the source frames of reference frame `t` (nearest first when clipped)."""
    if n_frames < num_sources + 1:
        raise ValueError(f"a window of {num_sources + 1} frames needs a sequence of at least "
                         f"that many frames; this one has {n_frames}")
    if not 0 <= t < n_frames:
        raise ValueError(f"reference frame {t} is out of range 0..{n_frames - 1}")
    half = num_sources // 2
    wanted = [t - step * k for k in range(1, half + 1)] + \
             [t + step * k for k in range(1, num_sources - half + 1)]
    if all(0 <= s < n_frames for s in wanted):
        return sorted(wanted, key=lambda s: (abs(s - t), s))
    # At an end: the nearest frames on the side that has them.
    candidates = sorted((s for s in range(n_frames) if s != t and (s - t) % step == 0),
                        key=lambda s: (abs(s - t), s))
    if len(candidates) < num_sources:
        candidates = sorted((s for s in range(n_frames) if s != t), key=lambda s: (abs(s - t), s))
    return candidates[:num_sources]
