"""The street's props, placed along the road in road coordinates (s along the
centreline, l to its left, metres) by `Street`: buildings at varied set-backs and
heights (`buildings`), fences, open lots and trees between them, the street furniture
(`furniture`: street lights, signs, bins, bollards and other small objects), the
parked cars (`parked_cars`) and the car mesh (`car_mesh`) they and the moving cars
share. Each draws from the random stream world.build_world hands it, so the layout is
a pure function of the seed and the options. Meshes are built in the map frame M
(z up); a car's mesh in its own frame (x forward, y left, z up, origin on the ground).
"""
from __future__ import annotations

import numpy as np

from configs.synth import SynthConfig
from pipeline.data.synth import materials as mt
from pipeline.data.synth.materials import facade_layout
from pipeline.data.synth.meshes import MeshArrays, MeshBuilder, pose
from pipeline.data.synth.raycast import NearestPoints
from pipeline.data.synth.road import PAVEMENT_OUTER, ROAD_HALF, Road, Terrain, ground_poses

PARKING_L = 4.6          # parked cars' lateral offset (m)
BUILDING_CELL = 4.0      # walls are split into tiles this big: tighter boxes for the ray tracer


class Clearance:
    """Distance from map points to the nearest point of the centreline."""

    def __init__(self, road: Road):
        self._nearest = NearestPoints(road.xy)

    def distance(self, xy: np.ndarray) -> np.ndarray:
        return self._nearest.distance(xy)


def _footprint(T: np.ndarray, lx: float, ly: float, step: float = 1.0) -> np.ndarray:
    """Map (x, y) points along the outline of a lx x ly footprint centred in frame T."""
    nx, ny = max(2, int(np.ceil(lx / step)) + 1), max(2, int(np.ceil(ly / step)) + 1)
    xs, ys = np.linspace(-lx / 2, lx / 2, nx), np.linspace(-ly / 2, ly / 2, ny)
    pts = np.concatenate([np.column_stack([xs, np.full(nx, -ly / 2)]),
                          np.column_stack([xs, np.full(nx, ly / 2)]),
                          np.column_stack([np.full(ny, -lx / 2), ys]),
                          np.column_stack([np.full(ny, lx / 2), ys])])
    return pts @ T[:2, :2].T + T[:2, 3]


class Street:
    """Places objects in road coordinates (s, l) and checks their clearance."""

    def __init__(self, road: Road, terrain: Terrain, builder: MeshBuilder, ids):
        self.road, self.terrain, self.b, self.ids = road, terrain, builder, ids
        self.clear = Clearance(road)

    def frame(self, s: float, l: float, yaw: float = 0.0, sink: float = 0.0) -> np.ndarray:
        xy = self.road.to_map(np.array([s]), np.array([l]))[0]
        _, psi = self.road.frame(np.array([s]))
        z = float(self.terrain.height(xy[0], xy[1])) - sink
        return pose(xy[0], xy[1], z, float(psi[0]) + yaw)

    def fits(self, T: np.ndarray, lx: float, ly: float, lo: float, hi: float = np.inf) -> bool:
        d = self.clear.distance(_footprint(T, lx, ly))
        return bool(d.min() >= lo and d.max() <= hi)

    def base(self, T: np.ndarray, lx: float, ly: float) -> tuple[float, float]:
        """(lowest terrain under the footprint, terrain at its centre)."""
        pts = _footprint(T, lx, ly, step=max(lx, ly) / 2)
        h = self.terrain.height(pts[:, 0], pts[:, 1])
        centre = float(self.terrain.height(T[0, 3], T[1, 3]))
        return float(h.min()), centre


def buildings(st: Street, rng: np.random.Generator, cfg: SynthConfig) -> None:
    """Terraces of buildings on both sides, with alleys, open lots and a few blank warehouses,
    `building_setback_m` farther from the pavement than a street's."""
    back = cfg.world.building_setback_m
    for side in (1.0, -1.0):
        s = float(rng.uniform(0.0, 8.0))
        while s < st.road.length:
            r = rng.random()
            if r < 0.12:
                lot = float(rng.uniform(10.0, 25.0))
                _open_lot(st, rng, s, lot, side, back)
                s += lot
                continue
            obj = st.ids()
            bay, floor = (float(x) for x in facade_layout(obj))
            if r < 0.19:
                material = mt.PLAIN
                width = float(rng.uniform(30.0, 60.0))
                depth = float(rng.uniform(15.0, 25.0))
                height = float(rng.uniform(5.0, 9.0))
            else:
                low = rng.random() < cfg.world.low_texture
                material = mt.PLAIN if low else (mt.BRICK if rng.random() < 0.4 else mt.PLASTER)
                width = bay * int(rng.integers(3, 9))
                depth = bay * int(rng.integers(3, 6))
                height = floor * int(rng.integers(2, 7)) + 0.6
            setback = PAVEMENT_OUTER + 0.5 + float(rng.choice([0.0, 0.0, 0.0, 0.5, 2.0, 4.0])) + back
            T = st.frame(s + width / 2, side * (setback + depth / 2))
            if st.fits(T, width, depth, PAVEMENT_OUTER + 0.3):
                z_min, z_mid = st.base(T, width, depth)
                T[2, 3] = z_min - 0.4
                sunk = z_mid - T[2, 3]
                st.b.box(T, (width, depth, height + sunk), material, obj, top=mt.ROOF, v0=-sunk,
                         cell=BUILDING_CELL)
                gap = float(rng.choice([0.0, 0.0, 0.0, 0.0, 1.5, 3.0, 6.0]))
                if gap >= 3.0:
                    _fence(st, rng, s + width, gap, side, back)
                s += width + gap
            else:
                s += 5.0


def _fence(st: Street, rng: np.random.Generator, s0: float, length: float, side: float,
           back: float = 0.0) -> None:
    """A run of fence panels with posts, a hedge or a low wall along the front line."""
    l = side * (PAVEMENT_OUTER + 0.6 + back)
    kind = rng.random()
    obj = st.ids()
    if kind < 0.3:
        T = st.frame(s0 + length / 2, l, sink=0.3)
        if st.fits(T, length, 0.9, PAVEMENT_OUTER + 0.05):
            st.b.box(T, (length, 0.9, 1.3), mt.FOLIAGE, obj, top=mt.FOLIAGE, v0=-0.3)
        return
    material, height = (mt.WOOD, float(rng.uniform(1.2, 2.0))) if kind < 0.75 else (mt.CONCRETE, 1.0)
    n = max(1, int(round(length / 2.5)))
    panel = length / n
    for i in range(n):
        T = st.frame(s0 + (i + 0.5) * panel, l, sink=0.2)
        if not st.fits(T, panel, 0.06, PAVEMENT_OUTER + 0.05):
            continue
        st.b.box(T, (panel - 0.1, 0.06, height + 0.2), material, obj, top=material, v0=-0.2)
        P = st.frame(s0 + i * panel + 0.05, l, sink=0.2)
        st.b.box(P, (0.1, 0.1, height + 0.35), mt.METAL, obj, top=mt.METAL, v0=-0.2)


def _open_lot(st: Street, rng: np.random.Generator, s0: float, length: float, side: float,
              back: float = 0.0) -> None:
    """A gap in the terrace: a fence or hedge, trees behind it, maybe a shipping container."""
    _fence(st, rng, s0, length, side, back)
    for s in np.arange(s0 + 3.0, s0 + length - 2.0, float(rng.uniform(5.0, 8.0))):
        l = side * (float(rng.uniform(12.0, 16.0)) + back)
        _tree(st, rng, float(s), l, PAVEMENT_OUTER + 2.5)
    if rng.random() < 0.5 and length > 12.0:
        obj = st.ids()
        T = st.frame(s0 + length / 2, side * (19.0 + back), yaw=float(rng.uniform(-0.3, 0.3)),
                     sink=0.2)
        size = (float(rng.choice([6.1, 12.2])), 2.44, 2.6)
        if st.fits(T, size[0], size[1], PAVEMENT_OUTER + 1.0):
            st.b.box(T, size, mt.CLUTTER, obj, top=mt.CLUTTER, v0=-0.2)


def _tree(st: Street, rng: np.random.Generator, s: float, l: float, clearance: float) -> None:
    T = st.frame(s, l, sink=0.2)
    if not st.fits(T, 0.6, 0.6, clearance):
        return
    obj = st.ids()
    trunk_r = float(rng.uniform(0.12, 0.2))
    trunk_h = float(rng.uniform(2.3, 3.3))
    crown = float(rng.uniform(1.4, 2.4))
    st.b.cylinder(T, trunk_r, trunk_h + 0.2 + crown * 0.5, mt.BARK, obj, segments=8, caps=False)
    C = T.copy()
    C[2, 3] += 0.2 + trunk_h + crown * 0.8
    st.b.blob(C, crown, mt.FOLIAGE, obj, seed=int(rng.integers(0, 2**31)))


def furniture(st: Street, rng: np.random.Generator, cfg: SynthConfig,
               stop_lines: list[float]) -> None:
    """Street lights, trees, signs, bins, bollards, benches and cabinets on the pavements
    (none without `furniture`)."""
    if not cfg.world.furniture:
        return
    length = st.road.length
    pave = ROAD_HALF + 0.3
    for side in (1.0, -1.0):
        lamps = np.arange(float(rng.uniform(0, 30)), length, float(rng.uniform(28.0, 36.0)))
        for s in lamps:
            _lamp(st, float(s), side * 8.6, side)
        s = float(rng.uniform(0.0, 10.0))
        while s < length:
            if np.min(np.abs(lamps - s)) > 2.5 and rng.random() < cfg.world.trees:
                _tree(st, rng, s, side * 7.7, pave)
            s += float(rng.uniform(9.0, 14.0))
        s = float(rng.uniform(0.0, 15.0))
        while s < length:
            kind = rng.random()
            if np.min(np.abs(lamps - s)) > 1.5:
                _small_object(st, rng, s, side, kind)
            s += float(rng.uniform(8.0, 25.0))
    for s in stop_lines:
        obj = st.ids()
        T = st.frame(s + 0.5, -(ROAD_HALF + 0.6))
        st.b.cylinder(T, 0.07, 3.6, mt.METAL, obj, segments=8)
        H = T.copy()
        H[2, 3] += 3.6
        st.b.box(H, (0.3, 0.35, 1.0), mt.CLUTTER, obj, top=mt.CLUTTER)


def _lamp(st: Street, s: float, l: float, side: float) -> None:
    T = st.frame(s, l, sink=0.2)
    if not st.fits(T, 0.3, 0.3, ROAD_HALF + 0.3):
        return
    obj = st.ids()
    height = 7.5
    st.b.cylinder(T, 0.09, height + 0.2, mt.METAL, obj, segments=8)
    toward_road = st.frame(s, l, yaw=-side * np.pi / 2, sink=0.2)
    arm = toward_road @ pose(0.9, 0.0, height)
    st.b.box(arm, (1.8, 0.1, 0.1), mt.METAL, obj, top=mt.METAL, bottom=True)
    head = toward_road @ pose(1.8, 0.0, height - 0.12)
    st.b.box(head, (0.6, 0.3, 0.15), mt.LAMP, obj, top=mt.METAL, bottom=True)


def _small_object(st: Street, rng: np.random.Generator, s: float, side: float, kind: float) -> None:
    obj = st.ids()
    if kind < 0.25:      # a sign on a post, facing the traffic
        T = st.frame(s, side * 6.3, sink=0.2)
        if st.fits(T, 0.1, 0.1, ROAD_HALF + 0.3):
            st.b.cylinder(T, 0.04, 2.4, mt.METAL, obj, segments=6)
            P = T @ pose(0.0, 0.0, 2.0)
            st.b.box(P, (0.04, 0.6, 0.6), mt.SIGN, obj, top=mt.METAL)
    elif kind < 0.45:    # a row of bollards along the kerb
        for i in range(int(rng.integers(3, 7))):
            T = st.frame(s + 1.5 * i, side * 6.15, sink=0.2)
            if st.fits(T, 0.2, 0.2, ROAD_HALF + 0.2):
                st.b.cylinder(T, 0.08, 1.1, mt.METAL, obj, segments=8)
    elif kind < 0.65:    # a wheelie bin
        T = st.frame(s, side * 8.5, sink=0.2)
        if st.fits(T, 0.7, 0.7, ROAD_HALF + 0.3):
            st.b.cylinder(T, 0.3, 1.2, mt.CLUTTER, obj, segments=10)
    elif kind < 0.8:     # a bench
        T = st.frame(s, side * 8.6, sink=0.2)
        if st.fits(T, 1.6, 0.5, ROAD_HALF + 0.3):
            st.b.box(T, (1.6, 0.5, 0.65), mt.WOOD, obj, top=mt.WOOD, v0=-0.2)
    else:                # a street cabinet
        T = st.frame(s, side * 8.6, sink=0.2)
        if st.fits(T, 0.8, 0.4, ROAD_HALF + 0.3):
            st.b.box(T, (0.8, 0.4, 1.5), mt.CLUTTER, obj, top=mt.CLUTTER, v0=-0.2)


def parked_cars(st: Street, rng: np.random.Generator, cfg: SynthConfig,
                 keep_clear: list[tuple[float, float]]) -> None:
    """Cars in the parking strips, nose to tail, facing the traffic of their side."""
    for side in (1.0, -1.0):
        s = float(rng.uniform(2.0, 8.0))
        while s < st.road.length - 3.0:
            slot = float(rng.uniform(5.6, 6.6))
            clear = all(not (a <= s <= b) for a, b in keep_clear)
            if clear and rng.random() < cfg.world.parked_cars:
                obj = st.ids()
                l = side * (PARKING_L + float(rng.uniform(-0.15, 0.15)))
                T = ground_poses(st.road, st.terrain, np.array([s]), np.array([l]),
                                 yaw=float(rng.uniform(-0.04, 0.04)), reverse=side > 0)[0]
                mesh = car_mesh(rng, obj)
                st.b.add(mesh.transformed(T), mesh.triangles, mesh.uv, mesh.material, obj)
            s += slot


def car_mesh(rng: np.random.Generator, obj: int) -> MeshArrays:
    """A car (or a van) in its own frame: x forward, y left, z up, origin on the ground."""
    b = MeshBuilder()
    length = float(rng.uniform(3.9, 4.8))
    width = float(rng.uniform(1.7, 1.9))
    van = rng.random() < 0.15
    clearance = 0.28
    body = float(rng.uniform(0.62, 0.78)) + (0.35 if van else 0.0)
    b.box(pose(0, 0, clearance), (length, width, body), mt.CAR_PAINT, obj, top=mt.CAR_PAINT,
          bottom=True, v0=clearance)
    cab_len = length * (0.72 if van else 0.5)
    cab_h = 0.7 if van else float(rng.uniform(0.4, 0.52))
    b.box(pose(-0.12 * length, 0, clearance + body), (cab_len, width * 0.9, cab_h), mt.CAR_GLASS,
          obj, top=mt.CAR_PAINT, v0=clearance + body)
    r = 0.33
    axle = 0.5 * length - 0.85
    for x in (axle, -axle):
        for side in (1.0, -1.0):
            T = pose(x, side * (width / 2 - 0.2), r)
            # Turn the cylinder's z axis to point sideways (outwards).
            R = np.eye(4)
            R[:3, :3] = [[1, 0, 0], [0, 0, side], [0, -side, 0]]
            b.cylinder(T @ R, r, 0.25, mt.TYRE, obj, segments=12, cap_material=mt.RIM)
    return b.build()
