"""Triangle meshes with what shading needs: per-vertex surface coordinates and
per-triangle material and object ids.

Surface coordinates `uv` are metres in the object's own frame (along a face
and up it, or over a ground patch), so a texture evaluated at them sticks to
the object in every view and moves with it. Triangles wind counter-clockwise
seen from outside (normals point out).
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from pipeline.data.synth.noise import lattice_noise


@dataclass
class MeshArrays:
    """vertices (n, 3) float64; triangles (m, 3) int64; uv (n, 2) float32;
    material (m,) uint8; obj (m,) int32."""

    vertices: np.ndarray
    triangles: np.ndarray
    uv: np.ndarray
    material: np.ndarray
    obj: np.ndarray

    @staticmethod
    def empty() -> "MeshArrays":
        return MeshArrays(np.zeros((0, 3)), np.zeros((0, 3), np.int64), np.zeros((0, 2), np.float32),
                          np.zeros(0, np.uint8), np.zeros(0, np.int32))

    def transformed(self, T: np.ndarray) -> np.ndarray:
        """Vertices moved by the (4, 4) transform T."""
        return transform_points(T, self.vertices)


def transform_points(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """(n, 3) float64 points moved by the (4, 4) transform T.

    cv2.transform rather than `points @ R.T`: numpy's BLAS path for (n, 3) @ (3, 3)
    is tens of times slower on the machines we run on.
    """
    points = np.ascontiguousarray(points, dtype=np.float64)
    if len(points) == 0:
        return points.reshape(0, 3)
    return cv2.transform(points.reshape(-1, 1, 3), np.asarray(T, np.float64)[:3]).reshape(-1, 3)


def _apply(T: np.ndarray | None, v: np.ndarray) -> np.ndarray:
    return v if T is None else transform_points(T, v)


# Box faces: outward normal, "right" direction seen from outside, and up.
_SIDE_FACES = {"+x": ((1, 0, 0), (0, 1, 0)), "-x": ((-1, 0, 0), (0, -1, 0)),
               "+y": ((0, 1, 0), (-1, 0, 0)), "-y": ((0, -1, 0), (1, 0, 0))}


class MeshBuilder:
    """Accumulates parts; `build()` concatenates them into one MeshArrays."""

    def __init__(self):
        self._parts: list[MeshArrays] = []
        self._nv = 0

    def add(self, vertices, triangles, uv, material, obj: int) -> None:
        vertices = np.asarray(vertices, dtype=np.float64)
        triangles = np.asarray(triangles, dtype=np.int64)
        m = len(triangles)
        mat = np.broadcast_to(np.asarray(material, dtype=np.uint8), (m,))
        self._parts.append(MeshArrays(vertices, triangles + self._nv,
                                      np.asarray(uv, dtype=np.float32), mat.copy(),
                                      np.full(m, obj, dtype=np.int32)))
        self._nv += len(vertices)

    def build(self) -> MeshArrays:
        if not self._parts:
            return MeshArrays.empty()
        return MeshArrays(np.concatenate([p.vertices for p in self._parts]),
                          np.concatenate([p.triangles for p in self._parts]),
                          np.concatenate([p.uv for p in self._parts]),
                          np.concatenate([p.material for p in self._parts]),
                          np.concatenate([p.obj for p in self._parts]))

    # ------------------------------------------------------------------ primitives
    def quad(self, T, p0, eu, ev, lu: float, lv: float, uv0, material, obj: int,
             cell: float | None = None, flip: bool = False) -> None:
        """The rectangle p0 + a eu + b ev (a in [0, lu], b in [0, lv]) in frame T, normal
        eu x ev (reversed when `flip`), uv = uv0 + (a, b); split into cells of at most
        `cell` metres so that big walls do not give the ray tracer huge triangles."""
        nu = 1 if cell is None else max(1, int(np.ceil(lu / cell)))
        nv = 1 if cell is None else max(1, int(np.ceil(lv / cell)))
        a, b = np.meshgrid(np.linspace(0.0, lu, nu + 1), np.linspace(0.0, lv, nv + 1), indexing="ij")
        a, b = a.ravel(), b.ravel()
        verts = (np.asarray(p0, float)[None] + a[:, None] * np.asarray(eu, float)
                 + b[:, None] * np.asarray(ev, float))
        i, j = np.meshgrid(np.arange(nu), np.arange(nv), indexing="ij")
        k = (i * (nv + 1) + j).ravel()
        tris = np.concatenate([np.column_stack([k, k + nv + 1, k + nv + 2]),
                               np.column_stack([k, k + nv + 2, k + 1])])
        if flip:
            tris = tris[:, [0, 2, 1]]
        self.add(_apply(T, verts), tris, np.column_stack([a, b]) + np.asarray(uv0, float),
                 material, obj)

    def box(self, T, size, material, obj: int, top=None, bottom=False, v0: float = 0.0,
            sides=("+x", "-x", "+y", "-y"), cell: float | None = None) -> None:
        """Box x in [-lx/2, lx/2], y in [-ly/2, ly/2], z in [0, lz] of the local frame T.

        Side faces get uv = (metres along the face from its left edge seen from
        outside, z + v0); the top (material `top`, skipped when None) and the
        bottom (when `bottom`) get uv = (x + lx/2, y + ly/2). `cell`: see `quad`.
        """
        lx, ly, lz = size
        half = np.array([lx, ly, 0.0]) / 2
        up = np.array([0.0, 0.0, 1.0])
        for name in sides:
            n, r = (np.array(a, dtype=np.float64) for a in _SIDE_FACES[name])
            width = abs(r @ np.array([lx, ly, 0.0]))
            self.quad(T, n * half - r * width / 2, r, up, width, lz, (0.0, v0), material, obj,
                      cell)
        corner = np.array([-lx / 2, -ly / 2, 0.0])
        ex, ey = np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0])
        if top is not None:
            self.quad(T, corner + [0, 0, lz], ex, ey, lx, ly, (0.0, 0.0), top, obj, cell)
        if bottom:
            self.quad(T, corner, ex, ey, lx, ly, (0.0, 0.0), material, obj, cell, flip=True)

    def cylinder(self, T, radius: float, height: float, material, obj: int, segments: int = 10,
                 caps: bool = True, cap_material=None) -> None:
        """Cylinder about the local z axis, z in [0, height]; uv = (arc length, z)."""
        ang = np.linspace(0.0, 2 * np.pi, segments + 1)
        ring = np.column_stack([radius * np.cos(ang), radius * np.sin(ang)])
        verts = np.concatenate([np.column_stack([ring, np.zeros(segments + 1)]),
                                np.column_stack([ring, np.full(segments + 1, height)])])
        uv = np.concatenate([np.column_stack([ang * radius, np.zeros(segments + 1)]),
                             np.column_stack([ang * radius, np.full(segments + 1, height)])])
        k = np.arange(segments)
        top = k + segments + 1
        tris = np.concatenate([np.column_stack([k, k + 1, top + 1]),
                               np.column_stack([k, top + 1, top])])
        self.add(_apply(T, verts), tris, uv, material, obj)
        if caps:
            cm = material if cap_material is None else cap_material
            for z, flip in ((height, False), (0.0, True)):
                v = np.concatenate([[[0.0, 0.0, z]], np.column_stack([ring[:-1], np.full(segments, z)])])
                idx = np.column_stack([np.zeros(segments, int), 1 + k, 1 + (k + 1) % segments])
                if flip:
                    idx = idx[:, [0, 2, 1]]
                self.add(_apply(T, v), idx, v[:, :2], cm, obj)

    def blob(self, T, radius: float, material, obj: int, seed: int, rings: int = 7,
             segments: int = 12, roughness: float = 0.25) -> None:
        """A lumpy sphere (a tree crown) centred at the local origin; uv = (azimuth arc, z)."""
        lat = np.linspace(-np.pi / 2, np.pi / 2, rings + 2)[1:-1]
        lon = np.linspace(0.0, 2 * np.pi, segments + 1)
        LA, LO = np.meshgrid(lat, lon, indexing="ij")
        d = np.stack([np.cos(LA) * np.cos(LO), np.cos(LA) * np.sin(LO), np.sin(LA)], axis=-1)
        d = d.reshape(-1, 3)
        bump = lattice_noise(2.0 * d[:, 0] + 3.0 * d[:, 2], 2.0 * d[:, 1] - 1.5 * d[:, 2], seed)
        # The seam column (lon = 2 pi) repeats lon = 0 exactly, so the surface closes.
        bump = bump.reshape(rings, segments + 1)
        bump[:, -1] = bump[:, 0]
        r = radius * (1.0 + roughness * (bump.reshape(-1) - 0.5) * 2)
        verts = d * r[:, None]
        verts = np.concatenate([verts, [[0, 0, -radius * 0.9], [0, 0, radius * 0.95]]])
        uv = np.column_stack([LO.reshape(-1) * radius, LA.reshape(-1) * radius])
        uv = np.concatenate([uv, [[0, -radius * 1.5], [0, radius * 1.5]]])
        tris = []
        w = segments + 1
        for i in range(rings - 1):
            for j in range(segments):
                a, b, c, e = i * w + j, i * w + j + 1, (i + 1) * w + j + 1, (i + 1) * w + j
                tris += [[a, b, c], [a, c, e]]
        south, north = rings * w, rings * w + 1
        for j in range(segments):
            tris.append([south, j + 1, j])
            top = (rings - 1) * w
            tris.append([north, top + j, top + j + 1])
        self.add(_apply(T, verts), tris, uv, material, obj)


def pose(x: float, y: float, z: float, yaw: float = 0.0) -> np.ndarray:
    """(4, 4) upright frame at (x, y, z) turned by `yaw` about z."""
    T = np.eye(4)
    c, s = np.cos(yaw), np.sin(yaw)
    T[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    T[:3, 3] = [x, y, z]
    return T
