"""Image geometry that keeps intrinsics right, and LiDAR-to-camera projection.

Conventions (../shared/DESIGN.md): pixel centres at integer coordinates, K maps
camera coordinates (x right, y down, z forward, metres) to pixels.
"""
from __future__ import annotations

import cv2
import numpy as np


def scale_intrinsics(K: np.ndarray, sx: float, sy: float) -> np.ndarray:
    """K for an image resized by factors (sx, sy) (new size = old size * s).

    With pixel centres at integers, u' = sx * (u + 0.5) - 0.5.
    """
    K = np.asarray(K, dtype=np.float64).copy()
    K[0, 0] *= sx
    K[0, 1] *= sx
    K[0, 2] = sx * (K[0, 2] + 0.5) - 0.5
    K[1, 1] *= sy
    K[1, 2] = sy * (K[1, 2] + 0.5) - 0.5
    return K


def resize_image(image: np.ndarray, K: np.ndarray, size: tuple[int, int],
                 interpolation: int = cv2.INTER_AREA) -> tuple[np.ndarray, np.ndarray]:
    """Resize `image` (H, W[, C]) to `size` = (width, height); return (image, K')."""
    w, h = size
    H, W = image.shape[:2]
    out = cv2.resize(image, (w, h), interpolation=interpolation)
    return out, scale_intrinsics(K, w / W, h / H)


def resize_depth(depth: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Nearest-neighbour resize of a depth map (never blends across edges)."""
    return cv2.resize(depth, size, interpolation=cv2.INTER_NEAREST)


def crop_image(image: np.ndarray, K: np.ndarray, left: int, top: int, width: int,
               height: int) -> tuple[np.ndarray, np.ndarray]:
    """Crop `image` to the box (left, top, width, height); return (crop, K')."""
    H, W = image.shape[:2]
    if left < 0 or top < 0 or left + width > W or top + height > H:
        raise ValueError(f"crop box ({left}, {top}, {width}, {height}) is outside the "
                         f"{W}x{H} image")
    K = np.asarray(K, dtype=np.float64).copy()
    K[0, 2] -= left
    K[1, 2] -= top
    return image[top:top + height, left:left + width].copy(), K


def bottom_centre_crop_box(width: int, height: int, crop_w: int, crop_h: int
                           ) -> tuple[int, int, int, int]:
    """The (left, top, w, h) of a bottom-aligned, horizontally centred crop."""
    crop_w, crop_h = min(crop_w, width), min(crop_h, height)
    return (width - crop_w) // 2, height - crop_h, crop_w, crop_h


def transform_points(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply a 4x4 transform to (N, 3) points."""
    points = np.asarray(points, dtype=np.float64)
    return points @ T[:3, :3].T + T[:3, 3]


def project_points_to_depth(points_cam: np.ndarray, K: np.ndarray, size: tuple[int, int],
                            min_depth: float = 1e-3) -> np.ndarray:
    """Sparse depth map from (N, 3) points in the camera frame.

    size: (width, height). Points behind the camera (z <= min_depth) or outside
    the image are dropped; where several points land on one pixel the nearest
    wins. Returns (H, W) float32 metres, 0 where no point landed.
    """
    w, h = size
    pts = np.asarray(points_cam, dtype=np.float64)
    z = pts[:, 2]
    keep = z > min_depth
    pts, z = pts[keep], z[keep]
    uvw = pts @ np.asarray(K, dtype=np.float64).T
    u = np.round(uvw[:, 0] / z).astype(np.int64)
    v = np.round(uvw[:, 1] / z).astype(np.int64)
    inside = (u >= 0) & (u < w) & (v >= 0) & (v < h)
    u, v, z = u[inside], v[inside], z[inside]
    depth = np.zeros((h, w), dtype=np.float32)
    if z.size:
        # Write far to near so that the nearest point is written last and wins.
        order = np.argsort(-z, kind="stable")
        depth[v[order], u[order]] = z[order].astype(np.float32)
    return depth


def lidar_depth(scan: np.ndarray, T_cam_velo: np.ndarray, K: np.ndarray,
                size: tuple[int, int]) -> np.ndarray:
    """Sparse ground-truth depth (H, W) float32 for a camera from a (N, 4) velodyne scan."""
    return project_points_to_depth(transform_points(T_cam_velo, scan[:, :3]), K, size)
