"""TSDF fusion recovers a known surface from exact depth maps."""
from __future__ import annotations

import numpy as np
import open3d as o3d
import pytest

from configs.mapping import TsdfConfig
from pipeline.mapping.tsdf import TsdfMap, distance_to_surface


def _box_scene():
    # An open box (floor + three walls) around the origin, seen from inside.
    parts = []
    for size, shift in [((20, 0.01, 20), (-10, 2.0, -2)),     # floor 2 m below (y down)
                        ((20, 8, 0.01), (-10, -6, 15)),       # back wall at z = 15
                        ((0.01, 8, 20), (-6, -6, -2)),        # left wall at x = -6
                        ((0.01, 8, 20), (6, -6, -2))]:        # right wall at x = 6
        b = o3d.geometry.TriangleMesh.create_box(*size)
        b.translate(shift)
        parts.append(b)
    mesh = parts[0]
    for p in parts[1:]:
        mesh += p
    return o3d.t.geometry.TriangleMesh.from_legacy(mesh)


def _render(scene, K, T_w_cam, size):
    w, h = size
    rays = o3d.t.geometry.RaycastingScene.create_rays_pinhole(
        o3d.core.Tensor(K), o3d.core.Tensor(np.linalg.inv(T_w_cam)), w, h)
    rs = o3d.t.geometry.RaycastingScene()
    rs.add_triangles(scene)
    hit = rs.cast_rays(rays)["t_hit"].numpy()
    # t_hit is along unnormalised rays whose z component is 1 in the camera: it is depth.
    return np.where(np.isfinite(hit), hit, 0).astype(np.float32)


@pytest.mark.parametrize("voxel", [0.1])
def test_fusing_exact_depth_recovers_the_surface(voxel):
    scene = _box_scene()
    K = np.array([[150.0, 0, 159.5], [0, 150.0, 59.5], [0, 0, 1]])
    tsdf = TsdfMap(TsdfConfig(voxel_size=voxel, max_depth=30.0, weight_threshold=1.5))
    for i in range(6):
        T = np.eye(4)
        T[:3, 3] = [0.3 * np.sin(i), 0.0, 0.8 * i]
        depth = _render(scene, K, T, (320, 120))
        assert (depth > 0).mean() > 0.9
        tsdf.integrate(depth, np.full((120, 320), 128, np.uint8), K, T)
    mesh = tsdf.mesh()
    verts = mesh.vertex.positions.numpy()
    assert len(verts) > 1000
    dist = distance_to_surface(verts, scene)
    # Exact depth: vertices lie on the walls to a fraction of a voxel.
    assert np.median(dist) < 0.25 * voxel
    pcd = tsdf.point_cloud()
    assert pcd.point.positions.shape[0] > 1000


def test_masked_pixels_are_not_fused(tmp_path):
    scene = _box_scene()
    K = np.array([[150.0, 0, 159.5], [0, 150.0, 59.5], [0, 0, 1]])
    T = np.eye(4)
    depth = _render(scene, K, T, (320, 120))
    tsdf = TsdfMap(TsdfConfig(voxel_size=0.1, max_depth=30.0, weight_threshold=0.5))
    mask = np.zeros(depth.shape, bool)
    mask[:, :160] = True  # only the left half
    tsdf.integrate(depth, np.zeros((120, 320, 3), np.uint8), K, T, mask=mask)
    verts = tsdf.mesh().vertex.positions.numpy()
    assert len(verts) > 100
    assert np.percentile(verts[:, 0], 99) < 0.5  # nothing right of the centre line
    n_pts, n_tri = tsdf.save(tmp_path / "map.ply", tmp_path / "mesh.ply")
    assert n_pts > 0 and n_tri > 0
    back = o3d.t.io.read_triangle_mesh(str(tmp_path / "mesh.ply"))
    assert back.triangle.indices.shape[0] == n_tri


def test_empty_map_saves_empty_files(tmp_path):
    tsdf = TsdfMap(TsdfConfig())
    tsdf.integrate(np.zeros((10, 10), np.float32), np.zeros((10, 10), np.uint8), np.eye(3), np.eye(4))
    assert tsdf.save(tmp_path / "m.ply", tmp_path / "s.ply") == (0, 0)


def test_fusion_depth_range_keys_and_their_older_names():
    from afmap_core.errors import ConfigError
    from configs.loading import load
    from configs.run import RunConfig

    cfg = load(RunConfig, None, {"tsdf.depth_min": 2.0, "tsdf.depth_max": 20.0})
    assert (cfg.tsdf.min_depth, cfg.tsdf.max_depth) == (2.0, 20.0)
    with pytest.raises(ConfigError, match="depth_max is the old name of max_depth"):
        load(RunConfig, None, {"tsdf.depth_max": 20.0, "tsdf.max_depth": 20.0})
    with pytest.raises(ConfigError, match=r"max_depth \(1.0\) must exceed min_depth \(1.0\)"):
        load(RunConfig, None, {"tsdf.max_depth": 1.0})
    assert TsdfConfig(min_depth=0.5).min_depth == 0.5


def test_the_map_grows_past_its_first_capacity_with_the_same_voxels():
    # tsdf.block_count is the hash map's first capacity, not a bound: a map that needs more
    # blocks rehashes into a larger one (open3d doubles it), and extracts the same surface
    # points and colours as a map built large enough from the start (in another order).
    scene = _box_scene()
    K = np.array([[150.0, 0, 159.5], [0, 150.0, 59.5], [0, 0, 1]])
    maps = {n: TsdfMap(TsdfConfig(voxel_size=0.05, max_depth=30.0, block_count=n, device="CPU:0"))
            for n in (1000, 60000)}
    for i in range(6):
        T = np.eye(4)
        T[:3, 3] = [0.3 * np.sin(i), 0.0, 0.8 * i]
        depth = _render(scene, K, T, (320, 120))
        colour = np.dstack([np.full((120, 320), 40 * i, np.uint8)] * 3)
        for m in maps.values():
            m.integrate(depth, colour, K, T)
    small, large = maps[1000], maps[60000]
    assert small.blocks == large.blocks > 1000          # more blocks than it started with
    assert 1000 * 512 * 20 / 2 ** 20 < small.capacity_mb < large.capacity_mb
    clouds = {n: m.point_cloud().point for n, m in maps.items()}
    pts = {n: (c.positions.numpy(), c.colors.numpy()) for n, c in clouds.items()}
    a, b = (np.lexsort(pts[n][0].T) for n in (1000, 60000))
    np.testing.assert_array_equal(pts[1000][0][a], pts[60000][0][b])
    np.testing.assert_array_equal(pts[1000][1][a], pts[60000][1][b])
