"""TSDF fusion of depth maps with open3d's tensor VoxelBlockGrid.

The legacy `ScalableTSDFVolume` returns nothing in open3d 0.20, so this uses the
tensor API: float32 TSDF, weight and colour attributes, depth in metres
(depth_scale 1). Runs on the CPU, on CUDA where open3d was built with it.

The .ply files are written atomically and published only when complete: open3d's
write_* raise nothing, and on a full disk may even return True over a truncated file,
so its result and the file's size (what its header says it holds, `ply_complete`) are
both checked. An empty map is written as a valid .ply of no points, which open3d's
writer refuses to do.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import open3d as o3d
import open3d.core as o3c

from afmap_core.atomic import atomic_path, check_written, write_text
from configs.mapping import TsdfConfig

#: The .ply of an empty map and of an empty mesh (open3d writes neither).
EMPTY_POINT_CLOUD_PLY = ("ply\nformat ascii 1.0\nelement vertex 0\nproperty float x\n"
                         "property float y\nproperty float z\nend_header\n")
EMPTY_MESH_PLY = EMPTY_POINT_CLOUD_PLY.replace(
    "end_header", "element face 0\nproperty list uchar int vertex_indices\nend_header")


#: Bytes of each PLY scalar type.
_PLY_SIZES = {"char": 1, "uchar": 1, "int8": 1, "uint8": 1, "short": 2, "ushort": 2,
              "int16": 2, "uint16": 2, "int": 4, "uint": 4, "int32": 4, "uint32": 4,
              "float": 4, "float32": 4, "double": 8, "float64": 8}


def ply_complete(path: str | Path) -> bool:
    """Whether a binary .ply is as long as its header says (lists taken as triangles, three
    items, as open3d writes faces); an ASCII .ply or an unknown header is taken as it is."""
    with open(path, "rb") as f:
        head = f.read(4096)
        size = f.seek(0, 2)
    end = head.find(b"end_header\n")
    if not head.startswith(b"ply") or end < 0:
        return False
    expected, row = end + len(b"end_header\n"), None
    lines = head[:end].decode("ascii", "replace").splitlines()
    if not any(ln.startswith("format binary") for ln in lines):
        return True
    count = 0
    try:
        for ln in lines + ["element end 0"]:
            words = ln.split()
            if words[:1] == ["element"]:
                expected += count * (row or 0)
                count, row = int(words[2]), 0
            elif words[:2] == ["property", "list"] and row is not None:
                row += _PLY_SIZES[words[2]] + 3 * _PLY_SIZES[words[3]]
            elif words[:1] == ["property"] and row is not None:
                row += _PLY_SIZES[words[1]]
    except (KeyError, IndexError, ValueError):  # a header we do not know: not ours to judge
        return True
    return size == expected


def _write_ply(write, path: Path, geometry) -> None:
    """`write(tmp, geometry)` (an open3d writer) into `path` atomically, published only when
    the writer said it succeeded and the file is complete (OutputError otherwise)."""
    with atomic_path(path) as tmp:
        check_written(write(str(tmp), geometry) and ply_complete(tmp), path, "open3d")


def _device(name: str) -> o3c.Device:
    if name == "auto":
        return o3c.Device("CUDA:0") if o3c.cuda.is_available() else o3c.Device("CPU:0")
    return o3c.Device(name)


#: A voxel's attributes and their float32 channels.
VOXEL_CHANNELS = {"tsdf": 1, "weight": 1, "color": 3}
#: The first capacity of a map on a GPU (blocks): the default before the CPU's map grew.
CUDA_BLOCK_COUNT = 60000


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
            attr_names=tuple(VOXEL_CHANNELS),
            attr_dtypes=(o3c.float32,) * len(VOXEL_CHANNELS),
            attr_channels=tuple(VOXEL_CHANNELS.values()),
            voxel_size=self.cfg.voxel_size,
            block_resolution=self.cfg.block_resolution,
            block_count=self._first_capacity(),
            device=self.device)
        self.frames = 0

    def _first_capacity(self) -> int:
        """cfg.block_count on the CPU, where open3d's hash map rehashes into a larger one when
        the frames need more blocks (tests/test_tsdf.py); at least CUDA_BLOCK_COUNT on a GPU,
        where a full map has been seen to drop blocks instead (isl-org/Open3D#3555) and
        growing it has not been tried here."""
        if self.device.get_type() == o3c.Device.DeviceType.CPU:
            return self.cfg.block_count
        return max(self.cfg.block_count, CUDA_BLOCK_COUNT)

    @property
    def blocks(self) -> int:
        """Voxel blocks in use (each block_resolution^3 voxels)."""
        return int(self.grid.hashmap().size())

    @property
    def capacity_mb(self) -> float:
        """What the hash map holds allocated (MiB): its capacity in blocks times a block's
        voxels (VOXEL_CHANNELS, float32). It starts at cfg.block_count and doubles when the
        frames need more blocks."""
        voxel_bytes = 4 * sum(VOXEL_CHANNELS.values())
        block_bytes = self.cfg.block_resolution ** 3 * voxel_bytes
        return self.grid.hashmap().capacity() * block_bytes / 2 ** 20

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

    def save_point_cloud(self, path: str | Path, write_empty: bool = True) -> int:
        """Write the zero-crossing points as .ply atomically; returns their number.

        An empty map is written as a .ply of no points, or, with write_empty False,
        not at all (the caller says why there is no map)."""
        pcd = self.point_cloud()
        n = int(pcd.point.positions.shape[0]) if "positions" in pcd.point else 0
        if n == 0:
            if write_empty:
                write_text(path, EMPTY_POINT_CLOUD_PLY)
            return 0
        _write_ply(o3d.t.io.write_point_cloud, path, pcd)
        return n

    def save_mesh(self, path: str | Path) -> int:
        """Write the marching-cubes mesh as .ply atomically; returns its triangles.

        open3d's marching cubes allocates working memory in proportion to the
        blocks in use (about 120 MB for a 300-frame synthetic sequence): call it
        with as little else alive as possible, it is the peak of a long run.
        """
        mesh = self.mesh()
        n = int(mesh.triangle.indices.shape[0]) if "indices" in mesh.triangle else 0
        if n == 0:
            write_text(path, EMPTY_MESH_PLY)
            return 0
        _write_ply(o3d.t.io.write_triangle_mesh, path, mesh)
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
