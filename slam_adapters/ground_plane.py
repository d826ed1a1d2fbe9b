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

The patch is scored in cells: in traffic a car ahead often fills half of it, and a car
that keeps pace aligns best with no parallax at all, which read as a camera far above
the road (synthetic traffic: scale errors to -98 %, the raw excerpt's stop-and-go -75 %).
Only cells that align far better with the road's parallax than without any count, and
of those the ones that agree with their median.
"""
from __future__ import annotations

import cv2
import numpy as np

from slam_adapters.rotations import so3_exp

RATIOS = np.exp(np.linspace(np.log(0.03), np.log(8.0), 28))
PITCHES = np.radians(np.arange(-1.0, 1.01, 0.25))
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


def _cell_scores(a: np.ndarray, b: np.ndarray, valid: np.ndarray, cols: int,
                 rows: int) -> np.ndarray:
    """(rows * cols,) ZNCC of a and b over each cell of a rows x cols grid of the patch, as
    `_zncc` per cell (-1 where fewer than half a cell's pixels are valid)."""
    H, W = a.shape
    ys = np.linspace(0, H, rows + 1).astype(int)[:-1]
    xs = np.linspace(0, W, cols + 1).astype(int)[:-1]

    def sums(x: np.ndarray) -> np.ndarray:
        cell_sums = np.add.reduceat(np.add.reduceat(x, ys, axis=0), xs, axis=1)
        return cell_sums.ravel().astype(np.float64)

    av, bv = a * valid, b * valid
    n, size = sums(valid), sums(np.ones_like(valid))
    sa, sb = sums(av), sums(bv)
    with np.errstate(divide="ignore", invalid="ignore"):
        sab = sums(av * b) - sa * sb / n
        saa = sums(av * a) - sa * sa / n
        sbb = sums(bv * b) - sb * sb / n
        r = sab / np.sqrt(saa * sbb)
    return np.where((n >= 0.5 * size) & (saa > 0) & (sbb > 0), r, -1.0)


def road_height(earlier: np.ndarray, current: np.ndarray, K: np.ndarray, T_e_c: np.ndarray,
                roi: tuple[int, int, int, int], min_score: float = 0.5,
                cells: tuple[int, int] = (4, 2), min_gain: float = 0.1) -> float | None:
    """Height of the current camera above the road, in the unit of T_e_c's translation.

    earlier, current: (H, W) uint8 grey images; T_e_c: (4, 4) pose of the current camera in
    the earlier camera's frame; roi: (left, top, width, height) of the road patch in the
    current image. None when the motion is too small to measure (|t| tiny) or no warp
    aligns the patch (score below min_score: the patch is not road, or is occluded).

    The patch is scored in cells (`cells`: columns, rows). A cell is road when its best warp
    scores at least min_score and at least `min_gain` above the warp of (almost) no
    translation: a car keeping pace ahead aligns without any parallax, the road does not.
    The height comes from the cells that agree with the road cells' median.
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
    cols, rows = cells

    def scores(ratio: float, pitch: float) -> np.ndarray:
        n = so3_exp(np.array([pitch, 0.0, 0.0])) @ np.array([0.0, 1.0, 0.0])
        H = K @ (R + ratio * np.outer(tn, n)) @ Kinv @ shift
        warped = cv2.warpPerspective(earlier, H, (w, h), flags=cv2.INTER_LINEAR
                                     | cv2.WARP_INVERSE_MAP)
        valid = cv2.warpPerspective(ones, H, (w, h), flags=cv2.INTER_NEAREST
                                    | cv2.WARP_INVERSE_MAP).astype(np.float32)
        return _cell_scores(patch, warped.astype(np.float32), valid, cols, rows)

    coarse = np.array([scores(r, 0.0) for r in RATIOS])  # (ratios, cells)
    still = scores(1e-3, 0.0)  # no translation to speak of
    best = coarse.argmax(axis=0)
    top = coarse.max(axis=0)
    road = (top >= min_score) & (top - still >= min_gain) & (best > 0)
    if not road.any():
        return None
    log_r = np.log(RATIOS[best[road]])
    mid = float(np.median(log_r))
    use = np.nonzero(road)[0][np.abs(log_r - mid) <= 0.25]
    if len(use) == 0:
        return None
    ratio, pitch = float(np.exp(mid)), 0.0
    # The ratio and the road's pitch trade off against each other (a valley along a diagonal
    # that a search of one after the other stops short in: 10 % off on a flat rendered road),
    # so both are searched together, on the road cells' mean score, then finer.
    for fine, pitches in ((FINE, PITCHES), (FINE[2:7:1] ** 0.25, PITCHES[2:7] / 4)):
        grid = [(ratio * f, pitch + a) for f in fine for a in pitches]
        s = np.array([scores(r, a)[use].mean() for r, a in grid])
        k = int(np.argmax(s))
        ratio, pitch = grid[k]
    if s[k] < min_score:
        return None
    return float(np.linalg.norm(t) / ratio)
