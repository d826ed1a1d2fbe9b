"""TSDF fusion of depth maps with open3d's tensor VoxelBlockGrid.

The legacy `ScalableTSDFVolume` returns nothing in open3d 0.20, so this uses the
tensor API: float32 TSDF, weight and colour attributes, depth in metres
(depth_scale 1). Runs on the CPU, on CUDA where open3d was built with it.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import open3d as o3d
import open3d.core as o3c

from afmap_core.atomic import atomic_path
from configs.mapping import TsdfConfig


def _device(name: str) -> o3c.Device:
    if name == "auto":
        return o3c.Device("CUDA:0") if o3c.cuda.is_available() else o3c.Device("CPU:0")
    return o3c.Device(name)


class TsdfMap:
    """A growing TSDF map of a scene in the world frame.

    integrate(): depth (H, W) float32 metres (0 invalid), colour (H, W, 3) or
    (H, W) uint8, K (3, 3) intrinsics of that image, T_w_cam (4, 4) float64 pose
    of the camera, optional (H, W) bool mask of pixels to keep.
    """

    def __init__(self, cfg: TsdfConfig | None = None):
        self.cfg = cfg or TsdfConfig()
        self.device = _device(self.cfg.device)
        self.grid = o3d.t.geometry.VoxelBlockGrid(
            attr_names=("tsdf", "weight", "color"),
            attr_dtypes=(o3c.float32, o3c.float32, o3c.float32),
            attr_channels=((1), (1), (3)),
            voxel_size=self.cfg.voxel_size,
            block_resolution=self.cfg.block_resolution,
            block_count=self.cfg.block_count,
            device=self.device)
        self.frames = 0

    def integrate(self, depth: np.ndarray, colour: np.ndarray, K: np.ndarray,
                  T_w_cam: np.ndarray, mask: np.ndarray | None = None) -> None:
        cfg = self.cfg
        depth = np.asarray(depth, dtype=np.float32)
        keep = np.isfinite(depth) & (depth >= cfg.min_depth) & (depth <= cfg.max_depth)
        if mask is not None:
            keep &= np.asarray(mask, dtype=bool)
        depth = np.ascontiguousarray(np.where(keep, depth, 0.0).astype(np.float32))
        if not keep.any():
            self.frames += 1
            return
        colour = np.asarray(colour)
        if colour.ndim == 2:
            colour = np.repeat(colour[..., None], 3, axis=2)
        colour = np.ascontiguousarray(colour.astype(np.float32) / 255.0)
        d = o3d.t.geometry.Image(o3c.Tensor(depth, device=self.device))
        c = o3d.t.geometry.Image(o3c.Tensor(colour, device=self.device))
        Kt = o3c.Tensor(np.asarray(K, dtype=np.float64))
        E = o3c.Tensor(np.linalg.inv(np.asarray(T_w_cam, dtype=np.float64)))
        blocks = self.grid.compute_unique_block_coordinates(d, Kt, E, 1.0, cfg.max_depth,
                                                            cfg.trunc_voxels)
        self.grid.integrate(blocks, d, c, Kt, Kt, E, 1.0, cfg.max_depth, cfg.trunc_voxels)
        self.frames += 1

    def point_cloud(self) -> o3d.t.geometry.PointCloud:
        """Zero-crossing points with colours; empty if nothing was fused."""
        try:
            return self.grid.extract_point_cloud(self.cfg.weight_threshold)
        except RuntimeError:  # open3d raises on an empty extraction
            return o3d.t.geometry.PointCloud(self.device)

    def mesh(self) -> o3d.t.geometry.TriangleMesh:
        """Marching-cubes mesh with vertex colours; empty if nothing was fused."""
        try:
            return self.grid.extract_triangle_mesh(self.cfg.weight_threshold)
        except RuntimeError:
            return o3d.t.geometry.TriangleMesh(self.device)

    def save(self, point_cloud_path: str | Path, mesh_path: str | Path) -> tuple[int, int]:
        """Write map and mesh as .ply atomically; returns (points, triangles)."""
        return self.save_point_cloud(point_cloud_path), self.save_mesh(mesh_path)

    def save_point_cloud(self, path: str | Path) -> int:
        """Write the zero-crossing points as .ply atomically; returns their number."""
        pcd = self.point_cloud()
        n = int(pcd.point.positions.shape[0]) if "positions" in pcd.point else 0
        with atomic_path(path) as tmp:
            o3d.t.io.write_point_cloud(str(tmp), pcd)
        return n

    def save_mesh(self, path: str | Path) -> int:
        """Write the marching-cubes mesh as .ply atomically; returns its triangles.

        open3d's marching cubes allocates working memory in proportion to the
        blocks in use (about 120 MB for a 300-frame synthetic sequence): call it
        with as little else alive as possible, it is the peak of a long run.
        """
        mesh = self.mesh()
        n = int(mesh.triangle.indices.shape[0]) if "indices" in mesh.triangle else 0
        with atomic_path(path) as tmp:
            o3d.t.io.write_triangle_mesh(str(tmp), mesh)
        return n


def distance_to_surface(points: np.ndarray, surface: o3d.t.geometry.TriangleMesh | o3d.geometry.TriangleMesh
                        ) -> np.ndarray:
    """(N,) unsigned distance in metres from (N, 3) points to a triangle mesh."""
    if isinstance(surface, o3d.geometry.TriangleMesh):
        surface = o3d.t.geometry.TriangleMesh.from_legacy(surface)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(surface.to(o3c.Device("CPU:0")))
    q = o3c.Tensor(np.asarray(points, dtype=np.float32))
    return scene.compute_distance(q).numpy()
