"""Rendering the rig's sensors with open3d's tensor `RaycastingScene` (or embreex where
open3d is missing: pipeline.data.synth.raycast).

The static surfaces go into one scene, built once; the moving cars into a
second, small scene rebuilt per frame; for every ray the nearer hit wins.
All camera rays and the LiDAR's rays of a frame go through one `cast_rays`
call per scene, and the hits are shaded together.

Per frame the renderer gives:
- images: cams 0/1 (H, W) uint8 grey, cams 2/3 (H, W, 3) uint8 RGB;
- depth: (H, W) float32 metres per colour camera (ray hit distance with
  z-normalised rays, i.e. depth along the optical axis), 0 for sky and for
  what 16-bit x256 PNGs cannot hold (>= 256 m);
- dynamic: (H, W) bool per colour camera, pixels whose surface is a moving car;
- scan: (N, 4) float32 (x, y, z, reflectance) in the LiDAR frame, hits within
  [min_range, max_range] only, with Gaussian range noise.
"""
from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import cv2
import numpy as np

from afmap_core.threads import cpu_threads
from pipeline.data.synth import materials as mt
from pipeline.data.synth import raycast
from pipeline.data.synth.sensors import (camera_centre_in_cam0, camera_ray_directions, intrinsics,
                                         lidar_ray_directions)
from pipeline.data.synth.world import World

_F = np.float32
MAX_DEPTH_PNG = 255.99        # the largest depth a 16-bit x256 PNG holds (m)
FOG_DISTANCE = 700.0          # aerial perspective: half the light is haze at ~485 m
LIDAR_DIVERGENCE = 0.003      # rad; the LiDAR's footprint, for band-limiting reflectance
CHUNK = 1 << 16               # rays shaded together
NEAR = 0.05                   # m; the plane camera frusta are clipped at for culling

_SRGB_LUT = np.round(255.0 * (np.arange(4096) / 4095.0) ** (1 / 2.2)).astype(np.uint8)


def _rotate(points: np.ndarray, R: np.ndarray) -> np.ndarray:
    """(n, 3) float32 points rotated by R (cv2.transform: much faster than numpy matmul here)."""
    return cv2.transform(points.reshape(-1, 1, 3), R.astype(np.float32)).reshape(-1, 3)


_BOX_EDGES = [(a, b) for a in range(8) for b in range(a + 1, 8) if bin(a ^ b).count("1") == 1]


def _box_corners(vertices: np.ndarray) -> np.ndarray:
    """(8, 3) corners of the axis-aligned box around `vertices`; corner i takes max
    along axis j where bit j of i is set."""
    lo, hi = vertices.min(axis=0), vertices.max(axis=0)
    return np.array([[hi[j] if i >> j & 1 else lo[j] for j in range(3)] for i in range(8)])


def _clip_box_near(p: np.ndarray, near: float) -> np.ndarray:
    """The corners of a box (8, 3) (camera frame) in front of z = near, plus where its
    edges cross that plane: their projections bound the box's image."""
    z = p[:, 2]
    pts = [p[z >= near]]
    for a, b in _BOX_EDGES:
        if (z[a] - near) * (z[b] - near) < 0:
            t = (near - z[a]) / (z[b] - z[a])
            pts.append((p[a] + t * (p[b] - p[a]))[None])
    return np.concatenate(pts)


@dataclass
class _Trace:
    """The hits of one frame's rays: (R,) hit distance (inf: none), triangle index
    into the renderer's attribute tables, (R, 2) barycentrics, (R, 3) face normals
    (map frame), and whether the hit is a moving car."""

    frame: int
    rays: np.ndarray
    dir_len: np.ndarray
    spans: dict
    t: np.ndarray
    tri: np.ndarray
    bary: np.ndarray
    normal: np.ndarray
    dynamic: np.ndarray


@dataclass
class SensorFrame:
    """One frame's renders (see the module docstring for shapes and units)."""

    images: dict[int, np.ndarray]
    depth: dict[int, np.ndarray]
    dynamic: dict[int, np.ndarray]
    scan: np.ndarray | None


class Renderer:
    """Renders the frames of `world` for the sensors its config turns on.

    threads: shading threads (default: up to 2, within afmap_core.threads.cpu_threads());
    the output does not depend on it.
    Use as a context manager, or call `close()`, to stop the threads.
    """

    def __init__(self, world: World, threads: int | None = None):
        self.caster = raycast.backend()
        self.world = world
        cfg = world.config
        self.cameras = cfg.cameras
        self.size = cfg.size
        self.K = intrinsics(cfg.width, cfg.height)
        self.f = float(np.sqrt(self.K[0, 0] * self.K[1, 1]))
        self._cam_dirs = camera_ray_directions(self.K, cfg.width, cfg.height).astype(_F)
        self._cam_len = np.linalg.norm(self._cam_dirs, axis=1).astype(_F)
        self._lidar_dirs64 = (lidar_ray_directions(cfg.scanner.beams, cfg.scanner.columns)
                              if cfg.lidar else np.zeros((0, 3)))
        self._lidar_dirs = self._lidar_dirs64.astype(_F)
        self._T_cam0_velo = world.calibration.require_lidar()
        s = world.static
        self._scene = raycast.RayScene([(s.vertices.astype(np.float32),
                                         s.triangles.astype(np.uint32))], self.caster)
        # Attributes of static and moving-car triangles in one table; car triangles
        # follow the static ones, car vertices the static vertices.
        tris, uv, mat, obj = [s.triangles], [s.uv], [s.material], [s.obj]
        self._car_tri_base = []
        nv, nt = len(s.vertices), len(s.triangles)
        for car in world.cars:
            self._car_tri_base.append(nt)
            tris.append(car.mesh.triangles + nv)
            uv.append(car.mesh.uv)
            mat.append(car.mesh.material)
            obj.append(car.mesh.obj)
            nv += len(car.mesh.vertices)
            nt += len(car.mesh.triangles)
        tris = np.concatenate(tris)
        uv = np.concatenate(uv).astype(np.float64)
        self._car_boxes = [_box_corners(c.mesh.vertices) for c in world.cars]
        # Surface coordinates per triangle as an affine map of the barycentrics
        # (u = U0 + b1 U1 + b2 U2): six flat gathers per ray instead of corner lookups.
        c0, c1, c2 = uv[tris[:, 0]], uv[tris[:, 1]], uv[tris[:, 2]]
        self._uv_affine = tuple(np.ascontiguousarray(a, dtype=_F) for a in (
            c0[:, 0], c1[:, 0] - c0[:, 0], c2[:, 0] - c0[:, 0],
            c0[:, 1], c1[:, 1] - c0[:, 1], c2[:, 1] - c0[:, 1]))
        self._mat = np.concatenate(mat)
        self._obj = np.concatenate(obj)
        self._shader = mt.Shader(cfg.seed, int(self._obj.max()) + 1, world.crossings,
                                 world.stop_lines)
        self._sun = world.sun.astype(_F)
        threads = min(2, cpu_threads()) if threads is None else threads
        self._pool = ThreadPoolExecutor(threads) if threads > 1 else None
        self._ray_buffer = None

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None

    def __enter__(self) -> "Renderer":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ------------------------------------------------------------------ per frame
    def render(self, frame: int) -> SensorFrame:
        """Every enabled sensor at frame index `frame` (see the module docstring)."""
        return self._shade_frame(self._trace(frame))

    def _trace(self, frame: int) -> "_Trace":
        """Cast every ray of `frame` against the static scene and the moving cars."""
        rays, dir_len, spans = self._rays(frame)
        t, tri, bary, normal, dynamic = self._cast(rays, frame, spans)
        return _Trace(frame, rays, dir_len, spans, t, tri, bary, normal, dynamic)

    def _shade_frame(self, tr: "_Trace") -> SensorFrame:
        """Images, depth, masks and the scan from the hits of `_trace`."""
        cfg = self.world.config
        frame, rays, dir_len, spans = tr.frame, tr.rays, tr.dir_len, tr.spans
        t, tri, bary, normal, dynamic = tr.t, tr.tri, tr.bary, tr.normal, tr.dynamic
        hit = np.isfinite(t)
        lidar0 = spans["lidar"][0]
        srgb = np.empty((lidar0, 3), np.uint8)
        refl = np.empty(len(t) - lidar0, _F)
        gain = _F(0.82 * self.world.exposure[frame])
        # Shading is per ray: chunks keep the working set in cache and run on a
        # thread pool (numpy and OpenCV release the GIL); each chunk writes its own
        # slice, so the result does not depend on the number of threads.
        chunks = [(lo, min(lo + CHUNK, lidar0)) for lo in range(0, lidar0, CHUNK)]
        chunks += [(lo, min(lo + CHUNK, len(t))) for lo in range(lidar0, len(t), CHUNK)]

        def shade(chunk):
            lo, hi = chunk
            self._shade_chunk(lo, hi, lo < lidar0, rays, dir_len, t, tri, bary, normal, hit, gain,
                        srgb, refl, lidar0)

        if self._pool is None:
            for c in chunks:
                shade(c)
        else:
            list(self._pool.map(shade, chunks))

        out = SensorFrame({}, {}, {}, None)
        w, hgt = self.size
        for cam in self.cameras:
            a, b = spans[cam]
            img = srgb[a:b].reshape(hgt, w, 3)
            if cam in (0, 1):
                img = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)
            out.images[cam] = np.ascontiguousarray(img)
            if cam in (2, 3):
                if cfg.dense_depth:
                    d = t[a:b].copy()
                    d[~hit[a:b] | (d >= MAX_DEPTH_PNG)] = 0.0
                    out.depth[cam] = d.reshape(hgt, w)
                if cfg.dynamic_masks:
                    out.dynamic[cam] = (dynamic[a:b] & hit[a:b]).reshape(hgt, w)
        if cfg.lidar:
            out.scan = self._scan(frame, t[lidar0:], refl)
        return out

    def _shade_chunk(self, lo, hi, camera, rays, dir_len, t, tri, bary, normal, hit, gain, srgb, refl,
               lidar0) -> None:
        """Shade rays [lo, hi): display colours into `srgb` (camera rays) or LiDAR
        reflectance into `refl`. Misses are shaded as if they hit triangle 0 and then
        replaced by the sky: cheaper than gathering the hits out."""
        h = hit[lo:hi]
        tri = np.where(h, tri[lo:hi], 0)
        dl = dir_len[lo:hi]
        dist = np.where(h, t[lo:hi], _F(1.0)) * dl
        dirs = rays[lo:hi, 3:]
        nrm = normal[lo:hi]
        facing = np.einsum("ij,ij->i", nrm, dirs)
        towards = np.where(facing > 0, _F(-1.0), _F(1.0))   # turns normals to the viewer
        cos_inc = np.abs(facing) / dl
        if camera:
            fp = dist / _F(self.f) / np.sqrt(np.maximum(cos_inc, _F(0.05)))
        else:
            fp = dist * _F(LIDAR_DIVERGENCE)
        b1, b2 = bary[lo:hi, 0], bary[lo:hi, 1]
        U0, U1, U2, V0, V1, V2 = self._uv_affine
        u = U0.take(tri) + b1 * U1.take(tri) + b2 * U2.take(tri)
        v = V0.take(tri) + b1 * V1.take(tri) + b2 * V2.take(tri)
        mat = self._mat[tri]
        albedo = self._shader.albedo(mat, u, v, self._obj.take(tri), fp)
        if camera:
            ndl = np.maximum(towards * (nrm @ self._sun), _F(0.0))
            hemi = _F(0.6) + _F(0.4) * towards * nrm[:, 2]
            radiance = mt.light(albedo, ndl, hemi)
            fog = np.exp(-dist / _F(FOG_DISTANCE))[:, None]
            radiance = radiance * fog + mt.SKY_HORIZON * (_F(1.0) - fog)
            miss = np.flatnonzero(~h)
            radiance[miss] = mt.sky(dirs[miss])
            radiance *= gain
            np.clip(radiance, 0.0, 1.0, out=radiance)
            srgb[lo:hi] = self._to_srgb(radiance)
        else:
            lum = albedo @ np.array([0.3, 0.59, 0.11], _F)
            r = np.clip((_F(0.08) + _F(0.9) * lum) * mt.REFLECTIVITY[mat], 0.0, 1.0)
            refl[lo - lidar0:hi - lidar0] = r * (_F(0.35) + _F(0.65) * cos_inc)

    @staticmethod
    def _to_srgb(linear: np.ndarray) -> np.ndarray:
        """uint8 display values of linear [0, 1] radiance (gamma 2.2, via a lookup table)."""
        idx = (linear * _F(4095.0) + _F(0.5)).astype(np.uint16)
        return _SRGB_LUT[idx]

    def _rays(self, frame: int) -> tuple[np.ndarray, np.ndarray, dict]:
        """(R, 6) float32 map-frame rays (each camera's pixels row-major, then the LiDAR),
        their direction lengths (R,) and each sensor's [start, end) span.

        The ray array is one buffer reused from frame to frame (it is only read
        while that frame renders): filling fresh memory costs more than the fill.
        """
        T = self.world.T_M_cam0[frame]
        n_cam = len(self._cam_dirs)
        n = n_cam * len(self.cameras) + len(self._lidar_dirs)
        if self._ray_buffer is None:
            self._ray_buffer = np.empty((n, 6), _F)
            lens = [self._cam_len] * len(self.cameras) + [np.ones(len(self._lidar_dirs), _F)]
            self._dir_len = np.concatenate(lens)
        rays = self._ray_buffer
        spans, k = {}, 0
        if self.cameras:
            d = _rotate(self._cam_dirs, T[:3, :3])
            for cam in self.cameras:
                rays[k:k + n_cam, :3] = T[:3, :3] @ camera_centre_in_cam0(cam) + T[:3, 3]
                rays[k:k + n_cam, 3:] = d
                spans[cam] = (k, k + n_cam)
                k += n_cam
        spans["lidar"] = (k, n)
        if len(self._lidar_dirs):
            T_M_velo = T @ self._T_cam0_velo
            rays[k:, :3] = T_M_velo[:3, 3]
            rays[k:, 3:] = _rotate(self._lidar_dirs, T_M_velo[:3, :3])
        return rays, self._dir_len, spans

    def _cast(self, rays: np.ndarray, frame: int, spans: dict):
        res = self._scene.cast(rays)
        t = res["t_hit"]
        tri = res["primitive_ids"].astype(np.int64)
        bary = res["primitive_uvs"]
        normal = res["primitive_normals"]
        dynamic = np.zeros(len(rays), bool)
        cars = [i for i, c in enumerate(self.world.cars) if c.visible[frame]]
        if not cars:
            return t, tri, bary, normal, dynamic
        visible = [self.world.cars[i] for i in cars]
        scene = raycast.RayScene([(c.mesh.transformed(c.T_M_car[frame]).astype(np.float32),
                                   c.mesh.triangles.astype(np.uint32)) for c in visible], self.caster)
        sel = self._candidates(frame, cars, spans)
        if len(sel) == 0:
            return t, tri, bary, normal, dynamic
        dres = scene.cast(rays[sel])
        td = dres["t_hit"]
        closer = td < t[sel]
        near = sel[closer]
        if len(near):
            gid = dres["geometry_ids"][closer].astype(np.int64)
            bases = np.asarray([self._car_tri_base[i] for i in cars])
            t[near] = td[closer]
            tri[near] = bases[gid] + dres["primitive_ids"][closer]
            bary[near] = dres["primitive_uvs"][closer]
            normal[near] = dres["primitive_normals"][closer]
            dynamic[near] = True
        return t, tri, bary, normal, dynamic

    def _candidates(self, frame: int, cars: list[int], spans: dict) -> np.ndarray:
        """Indices of the rays that may hit a moving car: every LiDAR ray, and the camera
        pixels inside each car's projected bounding box (clipped at the image plane)."""
        w, h = self.size
        T_cam0_M = np.linalg.inv(self.world.T_M_cam0[frame])
        masks = {cam: np.zeros((h, w), bool) for cam in self.cameras}
        for i in cars:
            car = self.world.cars[i]
            T = T_cam0_M @ car.T_M_car[frame]
            corners = self._car_boxes[i] @ T[:3, :3].T + T[:3, 3]
            for cam in self.cameras:
                p = corners - camera_centre_in_cam0(cam)
                pts = _clip_box_near(p, NEAR)
                if len(pts) == 0:
                    continue
                q = pts @ self.K.T
                u, v = q[:, 0] / q[:, 2], q[:, 1] / q[:, 2]
                u0, u1 = max(int(np.floor(u.min())) - 1, 0), min(int(np.ceil(u.max())) + 2, w)
                v0, v1 = max(int(np.floor(v.min())) - 1, 0), min(int(np.ceil(v.max())) + 2, h)
                if u0 < u1 and v0 < v1:
                    masks[cam][v0:v1, u0:u1] = True
        picks = [spans[cam][0] + np.flatnonzero(masks[cam].ravel()) for cam in self.cameras]
        picks.append(np.arange(*spans["lidar"]))
        return np.concatenate(picks)

    def _scan(self, frame: int, t: np.ndarray, refl: np.ndarray) -> np.ndarray:
        sc = self.world.config.scanner
        rng = np.random.default_rng([self.world.config.seed, 0x11DA2, frame])
        noise = rng.normal(0.0, sc.range_noise, len(t)) if sc.range_noise > 0 else 0.0
        r = t.astype(np.float64) + noise
        keep = np.isfinite(t) & (r >= sc.min_range) & (r <= sc.max_range)
        pts = self._lidar_dirs64[keep] * r[keep, None]
        return np.column_stack([pts, refl[keep]]).astype(np.float32)


__all__ = ["Renderer", "SensorFrame", "MAX_DEPTH_PNG"]
