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
# The second, finer round of the joint search: +-1.5 % of the ratio, +-0.125 deg of pitch.
FINER = np.exp(np.linspace(-0.015, 0.015, 5))
FINER_PITCHES = np.radians(np.arange(-0.125, 0.126, 0.0625))


def _cell_grid(shape: tuple[int, int], cols: int, rows: int):
    """(row starts, column starts, pixels per cell (rows * cols,)) of a rows x cols grid."""
    H, W = shape
    y_edges = np.linspace(0, H, rows + 1).astype(int)
    x_edges = np.linspace(0, W, cols + 1).astype(int)
    size = np.outer(np.diff(y_edges), np.diff(x_edges)).ravel()
    return y_edges[:-1], x_edges[:-1], size


def _cell_scores(a: np.ndarray, b: np.ndarray, valid: np.ndarray, grid) -> np.ndarray:
    """(rows * cols,) zero-mean normalised cross-correlation of a and b over the valid (0/1
    float) pixels of each cell of `grid` (`_cell_grid`) (-1 where fewer than half a cell's
    pixels are valid or either side is flat)."""
    ys, xs, size = grid

    def sums(x: np.ndarray) -> np.ndarray:
        cell_sums = np.add.reduceat(np.add.reduceat(x, ys, axis=0), xs, axis=1)
        return cell_sums.ravel().astype(np.float64)

    av, bv = a * valid, b * valid
    n, sa, sb = sums(valid), sums(av), sums(bv)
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
    cell_grid = _cell_grid(patch.shape, *cells)

    def scores(ratio: float, pitch: float) -> np.ndarray:
        n = so3_exp(np.array([pitch, 0.0, 0.0])) @ np.array([0.0, 1.0, 0.0])
        H = K @ (R + ratio * np.outer(tn, n)) @ Kinv @ shift
        warped = cv2.warpPerspective(earlier, H, (w, h), flags=cv2.INTER_LINEAR
                                     | cv2.WARP_INVERSE_MAP)
        valid = cv2.warpPerspective(ones, H, (w, h), flags=cv2.INTER_NEAREST
                                    | cv2.WARP_INVERSE_MAP).astype(np.float32)
        return _cell_scores(patch, warped.astype(np.float32), valid, cell_grid)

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
    for fine, pitches in ((FINE, PITCHES), (FINER, FINER_PITCHES)):
        grid = [(ratio * f, pitch + a) for f in fine for a in pitches]
        s = np.array([scores(r, a)[use].mean() for r, a in grid])
        k = int(np.argmax(s))
        ratio, pitch = grid[k]
    if s[k] < min_score:
        return None
    return float(np.linalg.norm(t) / ratio)
