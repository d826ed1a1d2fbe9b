"""The camera's height above the road, from two views of the road just ahead.

For a monocular map the height is the one metric quantity a car carries with it
(KITTI's cam0: 1.65 m). Sparse triangulated points on the road are few and noisy
(the road has little texture for ORB), so the height is measured densely: the
road patch in front of the car, seen from two poses whose relative motion the
map knows up to scale, is related by the plane homography

    H = K (R + t n^T / h) K^-1     (current pixels -> earlier pixels)

which depends on the motion only through t / h. A search over the ratio
|t| / h (and a small pitch of the road normal) for the warp that best aligns
the patch (zero-mean normalised cross-correlation) gives h in map units.
"""
from __future__ import annotations

import cv2
import numpy as np

from slam_adapters.rotations import so3_exp

RATIOS = np.exp(np.linspace(np.log(0.03), np.log(8.0), 28))
PITCHES = np.radians(np.arange(-2.0, 2.01, 0.5))
FINE = np.exp(np.linspace(-0.12, 0.12, 9))


def _zncc(a: np.ndarray, b: np.ndarray, valid: np.ndarray) -> float:
    """Zero-mean normalised cross-correlation of a and b over the valid (0/1 float) pixels."""
    n = float(valid.sum())
    if n < 0.5 * valid.size:
        return -1.0
    sa, sb = float((a * valid).sum()), float((b * valid).sum())
    sab = float((a * b * valid).sum()) - sa * sb / n
    saa = float((a * a * valid).sum()) - sa * sa / n
    sbb = float((b * b * valid).sum()) - sb * sb / n
    return sab / np.sqrt(saa * sbb) if saa > 0 and sbb > 0 else -1.0


def road_height(earlier: np.ndarray, current: np.ndarray, K: np.ndarray, T_e_c: np.ndarray,
                roi: tuple[int, int, int, int], min_score: float = 0.5) -> float | None:
    """Height of the current camera above the road, in the unit of T_e_c's translation.

    earlier, current: (H, W) uint8 grey images; T_e_c: (4, 4) pose of the current camera in
    the earlier camera's frame; roi: (left, top, width, height) of the road patch in the
    current image. None when the motion is too small to measure (|t| tiny) or no warp
    aligns the patch (score below min_score: the patch is not road, or is occluded).
    """
    t = T_e_c[:3, 3]
    if np.linalg.norm(t) < 1e-9:
        return None
    # Half resolution: the road's texture survives it and each warp costs a quarter.
    earlier = cv2.pyrDown(earlier)
    current = cv2.pyrDown(current)
    K = np.diag([0.5, 0.5, 1.0]) @ K  # pyrDown keeps the even pixels: u' = u / 2
    x0, y0, w, h = (v // 2 for v in roi)
    patch = current[y0:y0 + h, x0:x0 + w].astype(np.float32)
    # Pixels of the patch in full-image coordinates, to compose with the homography.
    shift = np.array([[1.0, 0, x0], [0, 1.0, y0], [0, 0, 1.0]])
    Kinv = np.linalg.inv(K)
    R = T_e_c[:3, :3]
    tn = t / np.linalg.norm(t)
    ones = np.ones(earlier.shape[:2], np.uint8)

    def score(ratio: float, pitch: float) -> float:
        n = so3_exp(np.array([pitch, 0.0, 0.0])) @ np.array([0.0, 1.0, 0.0])
        H = K @ (R + ratio * np.outer(tn, n)) @ Kinv @ shift
        warped = cv2.warpPerspective(earlier, H, (w, h), flags=cv2.INTER_LINEAR
                                     | cv2.WARP_INVERSE_MAP)
        valid = cv2.warpPerspective(ones, H, (w, h), flags=cv2.INTER_NEAREST
                                    | cv2.WARP_INVERSE_MAP).astype(np.float32)
        return _zncc(patch, warped.astype(np.float32), valid)

    pitch = 0.0
    s = np.array([score(r, pitch) for r in RATIOS])
    k = int(np.argmax(s))
    ratio = float(RATIOS[k])
    # Coordinate descent: the road's pitch, then t / h again, finer.
    for _ in range(2):
        p = np.array([score(ratio, a) for a in PITCHES])
        pitch = float(PITCHES[int(np.argmax(p))])
        fine = ratio * FINE
        s = np.array([score(r, pitch) for r in fine])
        k = int(np.argmax(s))
        ratio = float(fine[k])
    if s[k] < min_score:
        return None
    return float(np.linalg.norm(t) / ratio)
