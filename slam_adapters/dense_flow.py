"""Dense points of a frame: optical flow to an earlier frame, triangulated with the motion.

orb-mono's depth scale (`depth_scale.points: dense`) compares the network's depth with the
map's over much of the image instead of at the tracked corners alone. Corners sit on depth
edges (trees, poles, facade outlines), where a network's depth map of a quarter of the
image's resolution takes in the background behind them (on KITTI 06 the shipped network is
1.45 times the stereo depth at orb-mono's landmarks and within 4-7 % of it over the image,
benchmarks/RESULTS_poses.md). Here every pixel of a grid that the flow follows and the motion
explains becomes a point:

1. DIS optical flow (OpenCV) from the frame to the earlier one and back, on images scaled
   by `scale`; a grid pixel (every `step_px` of the scaled image) is kept where the two
   agree within `max_fb_px` (occlusions, the sky, textureless walls fail);
2. its flow end lies within `max_epipolar_px` of the epipolar line of the motion (most
   independently moving objects, wrong flow);
3. its depth is the least-squares solution along the frame's ray, seen under a ray angle
   of at least `min_angle_deg` from both cameras (the focus of expansion and the far range
   say nothing of depth) and in front of both;
4. if fewer than `min_fraction` of the grid is left, there are no points at all: with
   little motion the static scene has no parallax left and what passes is mostly other cars,
   whose motion along the epipolar lines fakes parallax (synthetic traffic: keyframes that
   kept 1-3 % of the grid gave scales 2-4 times the truth, those with 8-22 % within 10 %).

Depth comes out in the unit of the motion's translation (the map's). Pixel positions are
the frame's full-resolution pixels (centres at integers), x right, y down.
"""
from __future__ import annotations

import cv2
import numpy as np

from configs.poses import DenseFlowConfig


def _grey(image: np.ndarray) -> np.ndarray:
    if image.ndim == 3:
        return cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
    return image


def _skew(t: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -t[2], t[1]], [t[2], 0.0, -t[0]], [-t[1], t[0], 0.0]])


def dense_points(image: np.ndarray, earlier: np.ndarray, K: np.ndarray, T_e_c: np.ndarray,
                 cfg: DenseFlowConfig) -> tuple[np.ndarray, np.ndarray]:
    """(xy (N, 2) float64 full-resolution pixels of `image`, depth (N,) in the unit of
    T_e_c's translation) of the grid pixels the flow and the motion agree on.

    image, earlier: (H, W) grey or (H, W, 3) RGB uint8 frames of one camera with
    intrinsics K (3, 3) at that size; T_e_c (4, 4): the earlier camera from this one.
    No translation, or less than cfg.min_fraction of the grid kept: empty arrays.
    """
    empty = (np.zeros((0, 2)), np.zeros(0))
    T_e_c = np.asarray(T_e_c, dtype=np.float64)
    R, t = T_e_c[:3, :3], T_e_c[:3, 3]
    if not np.isfinite(T_e_c).all() or np.linalg.norm(t) < 1e-9:
        return empty
    a, b = _grey(image), _grey(earlier)
    H, W = a.shape
    s = cfg.scale
    if s != 1.0:
        a = cv2.resize(a, None, fx=s, fy=s, interpolation=cv2.INTER_AREA)
        b = cv2.resize(b, None, fx=s, fy=s, interpolation=cv2.INTER_AREA)
    h, w = a.shape
    dis = cv2.DISOpticalFlow_create(cv2.DISOPTICAL_FLOW_PRESET_MEDIUM)
    fwd = dis.calc(a, b, None)
    bwd = dis.calc(b, a, None)
    m = cfg.step_px
    ys, xs = np.mgrid[m:h - m:m, m:w - m:m]
    xs, ys = xs.ravel().astype(np.float32), ys.ravel().astype(np.float32)
    f = fwd[ys.astype(int), xs.astype(int)]
    xe, ye = xs + f[:, 0], ys + f[:, 1]
    back = cv2.remap(bwd, xe.reshape(1, -1), ye.reshape(1, -1), cv2.INTER_LINEAR,
                     borderMode=cv2.BORDER_CONSTANT, borderValue=(np.nan, np.nan))[0]
    ok = (xe >= 0) & (xe <= w - 1) & (ye >= 0) & (ye <= h - 1)
    ok &= np.hypot(f[:, 0] + back[:, 0], f[:, 1] + back[:, 1]) < cfg.max_fb_px
    # Intrinsics of the scaled images (pixel centres kept at integers).
    Ks = np.asarray(K, dtype=np.float64).copy()
    Ks[:2, :2] *= s
    Ks[:2, 2] = (Ks[:2, 2] + 0.5) * s - 0.5
    Ki = np.linalg.inv(Ks)
    p = np.stack([xs, ys, np.ones_like(xs)]).astype(np.float64)  # (3, N)
    q = np.stack([xe, ye, np.ones_like(xe)]).astype(np.float64)
    # Distance of the flow's end from the epipolar line of its start.
    F = Ki.T @ _skew(t) @ R @ Ki
    line = F @ p
    ok &= np.abs((q * line).sum(0)) / np.maximum(np.hypot(line[0], line[1]), 1e-12) \
        < cfg.max_epipolar_px
    # Depth along the ray r: the earlier camera sees R r d + t along its ray n.
    r, n = Ki @ p, Ki @ q
    A = np.cross(n.T, (R @ r).T)
    B = np.cross(n.T, np.broadcast_to(t, (n.shape[1], 3)))
    d = -(A * B).sum(1) / np.maximum((A * A).sum(1), 1e-18)
    X = r * d  # (3, N) in this camera
    Xe = R @ X + t[:, None]
    centre = -R.T @ t  # the earlier camera's centre in this frame
    ray_e = X - centre[:, None]
    cos = (X * ray_e).sum(0) / np.maximum(np.linalg.norm(X, axis=0) * np.linalg.norm(ray_e, axis=0),
                                          1e-18)
    ok &= (d > 0) & (Xe[2] > 0) & (np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))) >= cfg.min_angle_deg)
    ok &= np.isfinite(d)
    if not ok.any() or ok.sum() < cfg.min_fraction * len(ok):
        return empty
    xy = np.stack([(xs[ok] + 0.5) / s - 0.5, (ys[ok] + 0.5) / s - 0.5], axis=1).astype(np.float64)
    xy[:, 0] = np.clip(xy[:, 0], 0, W - 1)
    xy[:, 1] = np.clip(xy[:, 1], 0, H - 1)
    return xy, d[ok]
